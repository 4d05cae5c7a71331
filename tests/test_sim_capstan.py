"""Cable (capstan) friction: the documented tension decay along the arm, and every path that steps
the physics (Env, the batched runner, the caging pulls) giving the same results with it on."""

from dataclasses import replace

import numpy as np
import pytest

from app import cli
from sim import (
    DEFAULT_TARGET,
    BatchRunner,
    Env,
    ObjectSpec,
    RampSchedule,
    SimConfig,
    SimError,
    capstan,
    make_trial,
    scripted_grasp,
)
from sim.capstan import tension_ratio

MU = 0.4


def test_the_tension_decays_along_a_bent_arm_by_the_capstan_law():
    """Static pose, every joint at 0.1 rad: unit i feels F·e^(−μ·0.1·i) of the frictionless torque."""
    env = Env(replace(SimConfig(), tendon_friction=MU))
    env.reset()
    env.data.qpos[:24] = 0.1
    env.data.ctrl[:2] = (5.0, 0.0)
    capstan.step(env.model, env.data, env.capstan)
    felt = env.data.qfrc_actuator[:24] + env.data.qfrc_applied[:24]
    ratio = felt / env.data.qfrc_actuator[:24]
    np.testing.assert_allclose(ratio, np.exp(-MU * 0.1 * np.arange(24)), rtol=1e-12)
    assert ratio[0] == 1.0 and ratio[-1] == pytest.approx(0.399, abs=1e-3)  # e^(−0.4·2.3) at the tip
    np.testing.assert_allclose(tension_ratio(np.array([0.2, -0.3, 0.5]), 0.5), np.exp([0.0, -0.1, -0.25]))


def test_without_friction_a_step_is_plain_mujoco():
    assert Env().capstan is None
    with pytest.raises(SimError, match="tendon_friction"):
        SimConfig(tendon_friction=1.5)


def test_friction_keeps_the_tip_packed_less_tightly():
    """The decayed distal tension curls the tip less under the same pull: the point of the model."""
    bends = []
    for mu in (0.0, MU):
        env = Env(replace(SimConfig(), tendon_friction=mu))
        env.reset()
        env.step((1.0, 0.0), n=1500)
        bends.append(np.abs(env.data.qpos[12:24]).sum())
    assert bends[1] < 0.9 * bends[0]


@pytest.fixture(scope="module")
def cases():
    grasp = scripted_grasp()
    swing = RampSchedule.of([(0.5, 0.0, 2.0), (1.0, 3.0, 0.5)])
    return [
        (grasp, DEFAULT_TARGET, ObjectSpec(), 1.0),  # encloses at μ = 0.2: exercises the caging pulls
        (swing, (0.12, 0.25), ObjectSpec("star", 0.05), 1.5),
        (grasp, (-0.139, 0.312), ObjectSpec("square", 0.04), 0.5),
    ]


@pytest.mark.parametrize("threads", [1, 2])
def test_batched_equals_single_env_with_friction_on(cases, threads):
    cfg = replace(SimConfig(), tendon_friction=0.2)
    trials = [make_trial(fn, fn.duration, t, cfg, obj=o, time_scale=s) for fn, t, o, s in cases]
    batched = BatchRunner(cfg, n_threads=threads).run(trials)
    env = Env(cfg)
    single = []
    for fn, target, obj, scale in cases:
        env.reset(target=target, obj=obj)
        single.append(env.execute(fn, fn.duration, time_scale=scale))
    assert batched == single
    assert batched[0].enclosed and batched[0].caged
    # and the friction changed the physics: the frictionless arm ends elsewhere
    plain = BatchRunner(SimConfig(), n_threads=threads).run(
        [make_trial(fn, fn.duration, t, SimConfig(), obj=o, time_scale=s) for fn, t, o, s in cases])
    assert plain != batched


def test_a_friction_out_of_range_is_one_line_and_exit_2(capsys, tmp_path):
    assert cli.main(["coverage", "--tendon-friction", "2", "-o", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--tendon-friction" in err[0]
    assert not (tmp_path / "c").exists()
