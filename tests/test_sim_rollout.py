"""Batched rollouts through mujoco.rollout give exactly the single-Env results."""

import numpy as np
import pytest

from sim import DEFAULT_TARGET, BatchRunner, Env, ObjectSpec, RampSchedule, SimError, make_trial, scripted_grasp


@pytest.fixture(scope="module")
def cases():
    grasp = scripted_grasp()
    curl = RampSchedule.of([(0.8, 0.0, 0.0), (1.5, 1.0, 0.0), (0.5, 1.0, 0.0)])
    swing = RampSchedule.of([(0.5, 0.0, 2.0), (1.0, 3.0, 0.5)])
    return [
        (grasp, DEFAULT_TARGET, ObjectSpec(), 1.0),  # encloses: exercises the batched cage test
        (grasp, (-0.139, 0.312), ObjectSpec(), 1.0),
        (curl, (-0.07, 0.271), ObjectSpec(), 1.0),  # a pinch
        (curl, (-0.10, 0.30), ObjectSpec("square", 0.04), 0.5),  # another object, faster
        (swing, (0.12, 0.25), ObjectSpec("star", 0.05), 1.5),  # slower
        (swing, (-0.2, 0.1), ObjectSpec(), 1.0),
    ]


def _single(cases, cfg=None):
    env = Env(cfg)
    out = []
    for fn, target, obj, scale in cases:
        env.reset(target=target, obj=obj)
        out.append(env.execute(fn, fn.duration, time_scale=scale))
    return out


@pytest.mark.parametrize("threads", [2, 1, 5])
def test_batched_equals_single_env(cases, threads, cfg):
    trials = [make_trial(fn, fn.duration, t, cfg, obj=o, time_scale=s) for fn, t, o, s in cases]
    batched = BatchRunner(cfg, n_threads=threads).run(trials)
    single = _single(cases)
    assert batched == single
    assert batched[0].enclosed and batched[0].caged  # the comparison covers a real grasp
    assert not batched[2].enclosed and batched[2].links_in_contact >= 2


def test_progress_counts_every_trial(cfg):
    fn = RampSchedule.of([(0.2, 1.0, 0.0)])
    trials = [make_trial(fn, fn.duration, (-0.2, 0.2 + 0.01 * i), cfg) for i in range(5)]
    seen = []
    BatchRunner(cfg).run(trials, progress=seen.append)
    assert sum(seen) == 5


def test_make_trial_validates_target(cfg):
    with pytest.raises(SimError, match="workspace"):
        make_trial(scripted_grasp(), 3.4, (0.0, 0.3), cfg)
    trial = make_trial(scripted_grasp(), 3.4, DEFAULT_TARGET, cfg)
    assert trial.controls.shape == (round((3.4 + cfg.hold_s) / cfg.timestep_s), 2)
    assert np.all(trial.controls >= 0)


def test_per_trial_obstacles_equal_an_env_with_them(cfg):
    """Trials may carry their own obstacles; each then runs in its own scene, as an Env with them would."""
    from sim.config import Obstacle

    grasp = scripted_grasp()
    near = Obstacle("cylinder", DEFAULT_TARGET[0] - 0.05, DEFAULT_TARGET[1] + 0.02, 0.03)
    far = Obstacle("box", 0.2, 0.1, 0.04, 0.3)
    trials = [make_trial(grasp, grasp.duration, DEFAULT_TARGET, cfg, obstacles=obs) for obs in ((near,), (far,), ())]
    batched = BatchRunner(cfg, n_threads=2).run(trials)
    for obs, got in zip(((near,), (far,), ()), batched, strict=True):
        env = Env(cfg, obs)
        env.reset(target=DEFAULT_TARGET)
        assert got == env.execute(grasp, grasp.duration)
    assert batched[0].links_in_contact != batched[2].links_in_contact  # the near post changes the wrap


@pytest.mark.parametrize("variant", [{"motor_tau_s": 0.2}, {"mount": "face"}])
def test_batched_equals_single_env_with_motor_lag_or_the_face_mount(cases, variant):
    """Actuator dynamics and the mount are in the model, so every path steps them alike."""
    from sim import SimConfig

    cfg = SimConfig(**variant)
    trials = [make_trial(fn, fn.duration, t, cfg, obj=o, time_scale=s) for fn, t, o, s in cases]
    assert BatchRunner(cfg, n_threads=2).run(trials) == _single(cases, cfg)
