"""Contact-timed execution: the wrap starts when the tendons sense the object, and the batched path
equals the single Env."""

import mujoco
import numpy as np
import pytest

from app import cli
from data.expert import Expert
from experiments.basin import BasinConfig, BasinError, load_plans, spread
from experiments.plans import SHIPPED_EXPERT_PLANS
from sim import contact_timed as ct
from sim.config import ObjectSpec
from sim.controls import force_controls
from sim.env import Env
from sim.errors import SimError
from sim.rollout import BatchRunner, Trial


@pytest.fixture(scope="module")
def planned():
    """One shipped band plan: (cfg, its target, its per-step controls, the twin's contact plan)."""
    plans, cfg = load_plans(SHIPPED_EXPERT_PLANS)
    plan = spread(plans, 1)[0]
    curve = Expert(cfg).curve(np.asarray(plan.params), plan.target)
    controls = force_controls(curve, curve.duration_s, 1.0, cfg)
    env = Env(cfg)
    env.reset(target=plan.target)
    return cfg, plan.target, controls, ct.calibrate(env, controls)


def _final(env):
    return env.get_state(mujoco.mjtState.mjSTATE_PHYSICS)


def test_at_its_own_target_the_executor_plays_exactly_the_open_loop_sequence(planned):
    cfg, target, controls, plan = planned
    assert 0 < plan.contact_step < len(controls), "the plan touches its object before it ends"
    assert plan.wait_steps == round(ct.ContactTiming().max_wait_s / cfg.timestep_s)
    env = Env(cfg)
    env.reset(target=target)
    env.run_controls(controls)
    open_loop = _final(env)
    result, sensed = ct.execute(env, controls, plan)
    assert sensed == plan.contact_step
    assert np.array_equal(_final(env), open_loop)
    assert result.enclosed


def test_contact_moves_the_wrap_and_no_contact_waits_then_plays_on(planned):
    cfg, target, controls, plan = planned
    env = Env(cfg)
    sensed = {}
    for name, dx in (("near", -0.015), ("far", 0.015)):  # along x: the swing meets the object earlier or later
        env.reset(target=(target[0] + dx, target[1]))
        _, sensed[name] = ct.execute(env, controls, plan)
        # every step before contact was the approach or its hold, every one after the rest of the sequence
        skipped = sensed[name] - plan.contact_step
        assert round(env.data.time / cfg.timestep_s) == len(controls) + skipped
    assert sensed["near"] != sensed["far"]
    # No object in reach: nothing is sensed, the approach is held for the whole wait, then the wrap plays.
    env.reset(target=target)
    env.data.mocap_pos[0] = ct.AWAY_M
    assert ct.run(env.model, env.data, controls, plan) == -1
    assert round(env.data.time / cfg.timestep_s) == len(controls) + plan.wait_steps


def test_contact_is_sensed_from_tendon_lengths_only():
    a = np.zeros((5, 2))
    b = a.copy()
    b[3, 1] = 0.0011
    assert ct.first_difference(a, b, 0.001) == 3
    assert ct.first_difference(a, b, 0.002) == -1
    held = ct.held(np.arange(10.0).reshape(5, 2), 2, 3)
    assert held.shape == (6, 2) and np.array_equal(held[2:], np.repeat([[4.0, 5.0]], 4, axis=0))


@pytest.mark.parametrize("threads", [1, 2])
def test_batched_equals_single_env_contact_timed(planned, threads):
    cfg, target, controls, plan = planned
    cases = [((target[0] + dx, target[1] + dz), obj) for dx, dz, obj in
             ((0.0, 0.0, ObjectSpec()), (0.012, -0.008, ObjectSpec()), (-0.01, 0.01, ObjectSpec("cylinder", 0.02)),
              (0.0, 0.0, ObjectSpec("square", 0.03)))]
    trials = [Trial(pos, controls, obj, contact=plan) for pos, obj in cases]
    batched = BatchRunner(cfg, n_threads=threads).run(trials, check_cage=False)
    env = Env(cfg)
    for (pos, obj), got in zip(cases, batched, strict=True):
        env.reset(target=pos, obj=obj)
        want, _ = ct.execute(env, controls, plan)
        assert got == want


def test_a_contact_threshold_out_of_range_is_refused(capsys, tmp_path):
    with pytest.raises(SimError, match="threshold"):
        ct.ContactTiming(threshold_m=0.0)
    with pytest.raises(BasinError, match="executor"):
        BasinConfig(executor="closed")
    assert cli.main(["basin", "--executor", "contact", "--contact-threshold-mm", "0", "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "contact-threshold-mm" in err[0]
    assert not (tmp_path / "o").exists()
