"""Env: reset/step/observe, exact state round trips, tendon displacement, and bad-input errors."""

import math

import numpy as np
import pytest

from sim import Env, ObjectSpec, SimConfig, SimError
from sim.displacement import (
    LengthServo,
    replay_displacement,
    rest_tendon_lengths,
    tendon_displacement,
    write_displacement_csv,
)
from sim.schedule import RampSchedule


def test_observe_fields(env):
    obs = env.reset()
    assert obs.qpos.shape == (24,) and obs.tendon_length.shape == (2,)
    assert obs.contact_links == () and obs.time_s == 0.0
    assert obs.tip_xz == pytest.approx([0.0, 0.464], abs=2e-3)
    # The two tendons are mirror images at rest.
    assert obs.tendon_length[0] == pytest.approx(obs.tendon_length[1], rel=1e-12)


def test_state_round_trip_is_exact_and_continues_identically(env):
    env.reset()
    for _ in range(300):
        env.step([3.0, 1.0])
    saved = env.get_state()
    run_a = [env.step([1.0, 4.0]).qpos for _ in range(200)]
    env.set_state(saved)
    np.testing.assert_array_equal(env.get_state(), saved)
    run_b = [env.step([1.0, 4.0]).qpos for _ in range(200)]
    np.testing.assert_array_equal(np.array(run_a), np.array(run_b))


def test_set_state_rejects_bad_shapes_and_nan(env):
    with pytest.raises(SimError, match="shape"):
        env.set_state(np.zeros(3))
    bad = env.get_state()
    bad[5] = math.nan
    with pytest.raises(SimError, match="NaN"):
        env.set_state(bad)


def test_reset_seed_noise_is_reproducible():
    env = Env(SimConfig(init_noise_rad=0.01))
    a = env.reset(target=(-0.2, 0.2), seed=3).qpos
    b = env.reset(seed=3).qpos
    c = env.reset(seed=4).qpos
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0


@pytest.mark.parametrize(
    "target", [(0.0, 0.30), (0.5, 0.5), (-0.1, -0.2), (-0.05, 0.10), (math.nan, 0.3), (0.2, math.inf)]
)
def test_target_outside_workspace_is_refused(env, target):
    with pytest.raises(SimError, match="workspace|finite"):
        env.reset(target=target)


def test_bad_objects_are_refused():
    with pytest.raises(SimError, match="allowed: cylinder, triangle"):
        ObjectSpec("blob", 0.03)
    with pytest.raises(SimError, match="> 0"):
        ObjectSpec("cylinder", 0.0)
    with pytest.raises(SimError, match="> 0"):
        ObjectSpec("square", -0.01)
    with pytest.raises(SimError, match=r"0.01..0.08"):
        ObjectSpec("cylinder", 0.2)
    with pytest.raises(SimError, match="not a number"):
        ObjectSpec.parse("cylinder:big")
    assert ObjectSpec.parse("star:0.05") == ObjectSpec("star", 0.05)


@pytest.mark.parametrize("forces, words", [([-1.0, 0.0], "0..15"), ([0.0, 16.0], "0..15"), ([math.nan, 1.0], "NaN")])
def test_bad_forces_are_refused(env, forces, words):
    before = env.get_state()
    with pytest.raises(SimError, match=words):
        env.step(forces)
    np.testing.assert_array_equal(env.get_state(), before)  # nothing was applied


def test_bad_force_function_is_refused(env):
    with pytest.raises(SimError, match="0..15"):
        env.execute(lambda t: np.full((len(t), 2), 20.0), 1.0)
    with pytest.raises(SimError, match="NaN"):
        env.execute(lambda t: np.full((len(t), 2), math.nan), 1.0)
    with pytest.raises(SimError, match="duration"):
        env.execute(lambda t: np.zeros((len(t), 2)), -1.0)
    with pytest.raises(SimError, match="time_scale"):
        env.execute(lambda t: np.zeros((len(t), 2)), 1.0, time_scale=0.0)


def test_bad_config_lists_allowed_range():
    with pytest.raises(SimError, match=r"f_max_n must be in \[0.1, 200.0\]"):
        SimConfig(f_max_n=-3.0)
    with pytest.raises(SimError, match="friction"):
        SimConfig(friction=math.nan)
    assert SimConfig.from_dict(SimConfig().to_dict()) == SimConfig()


def test_tendon_displacement_zero_at_rest_and_signed(env, tmp_path):
    sched = RampSchedule.of([(1.0, 2.0, 0.0), (0.5, 2.0, 0.0)])  # pull the left tendon only
    t, dl, traj = tendon_displacement(env, sched, sched.duration)
    assert t[0] == 0.0 and np.all(np.diff(t) > 0)
    np.testing.assert_array_equal(dl[0], [0.0, 0.0])
    assert dl[-1, 0] < -0.01  # the pulled tendon is hauled in by centimetres
    assert dl[-1, 1] > 0.0  # the other side of the curl lengthens
    # Δl is exactly l(q(t)) − l(q0).
    np.testing.assert_allclose(dl[1:], traj.tendon_length - rest_tendon_lengths(env)[None, :], atol=0)
    path = write_displacement_csv(tmp_path / "dl.csv", t, dl)
    lines = path.read_text().splitlines()
    assert lines[0] == "t,dl_left,dl_right" and len(lines) == len(t) + 1
    np.testing.assert_allclose(np.loadtxt(path, delimiter=",", skiprows=1), np.column_stack([t, dl]), rtol=1e-8)


def test_winches_holding_the_recorded_lengths_follow_them_within_a_millimetre(env):
    # A slow pull on one tendon, replayed as cable lengths: the servo's tension only pulls, stays
    # within F_max, and holds each cable within about a millimetre of its recorded length.
    sched = RampSchedule.of([(1.5, 3.0, 0.0), (0.5, 3.0, 0.0)])
    env.reset(target=(0.24, -0.09))
    t, dl, traj = tendon_displacement(env, sched, sched.duration)
    env.reset()
    res, tension = replay_displacement(env, t, dl, LengthServo())
    assert tension.shape == (len(t) - 1, 2) and tension.min() >= 0.0 and tension.max() <= env.cfg.f_max_n
    reached = env.observe().tendon_length - rest_tendon_lengths(env)
    assert np.abs(reached - dl[-1]).max() < 2e-3 and dl[-1, 0] < -0.01
    # The pulled cable's winch ends near the recorded force; where the slack cable pays out, its
    # winch does not pull.
    end = tension[-250:]
    assert np.abs(end[:, 0] - traj.forces[-1, 0]).max() < 0.5 and end[:, 1].max() < 0.1
    assert not res.enclosed  # nothing to wrap at that target
    with pytest.raises(SimError, match="increasing times"):
        replay_displacement(env, t[::-1], dl)
    with pytest.raises(SimError, match="gains out of range"):
        LengthServo(kp_n_m=0.0)


def test_time_scale_stretches_the_run(env):
    sched = RampSchedule.of([(1.0, 1.0, 0.0)])
    t1, _, _ = tendon_displacement(env, sched, 1.0, time_scale=1.0)
    t2, _, _ = tendon_displacement(env, sched, 1.0, time_scale=2.0)
    hold = env.cfg.hold_s
    assert t1[-1] == pytest.approx(1.0 + hold) and t2[-1] == pytest.approx(2.0 + hold)
