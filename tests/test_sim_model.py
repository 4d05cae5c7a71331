"""The compiled MuJoCo model: structure, stability up to F_max, rest shape and tip-first curling."""

import mujoco
import numpy as np
import pytest

from sim import SHAPES, Env, ObjectSpec, Obstacle, SimConfig
from sim.config import physics_preset
from sim.model import build_model, joint_params

STEADY_TOL_RAD = np.radians(0.5)
"""Held forces: MuJoCo's soft limits settle within half a degree of the bend limit."""
TRANSIENT_OVERSHOOT_RAD = np.radians(5.5)
"""Limit impacts while the arm curls or snaps through under F_max: measured peaks 3.4° (1 s ramp)
and 4.9° (cross-fade) past the 29° limit. MuJoCo's limit stiffness scales with the light distal
units' inertia, so impacts overshoot briefly (docs/design.md, "Known limitations")."""


def test_model_structure(cfg):
    m = build_model(cfg)
    assert (m.nq, m.nv, m.nu, m.ntendon, m.nmocap) == (24, 24, 2, 2, 1)
    assert m.opt.timestep == cfg.timestep_s
    np.testing.assert_allclose(m.actuator_ctrlrange, [[0, cfg.f_max_n]] * 2)
    jp = joint_params(cfg)
    assert np.all(np.diff(jp.stiffness) < 0) and np.all(np.diff(jp.damping) < 0)  # taper toward the tip
    assert jp.stiffness[0] == pytest.approx(cfg.k_base_nm)
    # Armature caps every joint's natural frequency at omega_cap.
    omega = np.sqrt(jp.stiffness / (jp.inertia + jp.armature))
    assert np.all(omega <= cfg.omega_cap_rad_s * (1 + 1e-9))
    assert np.all(jp.frictionloss > 0)


def _run(env: Env, ctrl: np.ndarray) -> np.ndarray:
    qs = np.empty((len(ctrl), env.n_units))
    for k, f in enumerate(ctrl):
        env.step(f)
        qs[k] = env.data.qpos[: env.n_units]
    return qs


def _diverged(env: Env) -> bool:
    return env.data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number > 0


@pytest.mark.parametrize("pattern", ["left", "right", "both", "alternate"])
def test_stable_and_within_limits_for_ramped_forces_up_to_fmax(env, cfg, pattern):
    n_ramp, n_hold = 500, 500  # 1 s ramps, then a 1 s hold at each level
    for level in (0.5, 5.0, cfg.f_max_n):
        env.reset()
        up, hold = np.linspace(0, level, n_ramp), np.full(n_hold, level)
        zero = np.zeros(n_ramp + n_hold)
        f = np.concatenate([up, hold])
        if pattern == "alternate":  # right up, then a 2 s cross-fade to left, then hold
            fade = np.linspace(0, level, 2 * n_ramp)
            cols = (np.concatenate([zero[:n_ramp], fade, hold]), np.concatenate([up, fade[::-1], zero[:n_hold]]))
        else:
            cols = {"left": (f, zero), "right": (zero, f), "both": (f, f)}[pattern]
        qs = _run(env, np.column_stack(cols))
        assert np.all(np.isfinite(qs)) and np.all(np.isfinite(env.data.qvel)) and not _diverged(env)
        assert np.abs(qs).max() <= cfg.joint_limit_rad + TRANSIENT_OVERSHOOT_RAD
        if pattern != "alternate":  # after a snap-through, self-contact can press a joint past the stop
            assert np.abs(qs[-100:]).max() <= cfg.joint_limit_rad + STEADY_TOL_RAD


@pytest.mark.parametrize("side", [0, 1])
def test_constant_fmax_step_stays_stable(env, cfg, side):
    f = np.zeros((1000, 2))
    f[:, side] = cfg.f_max_n  # a step to F_max, the harshest input
    qs = _run(env, f)
    assert np.all(np.isfinite(qs)) and not _diverged(env)
    assert np.abs(qs[-100:]).max() <= cfg.joint_limit_rad + STEADY_TOL_RAD


def test_zero_force_keeps_rest_shape(env):
    qs = _run(env, np.zeros((1000, 2)))
    assert np.abs(qs).max() < 1e-9
    assert env.observe().tip_xz == pytest.approx([0.0, 0.4641], abs=1e-3)


@pytest.mark.parametrize("side", [0, 1])
def test_one_tendon_curls_toward_its_side_tip_first(env, side):
    f = np.zeros((600, 2))
    f[:, side] = 0.3  # gentle pull: the soft distal joints bend first
    qs = _run(env, f)
    sign = -1.0 if side == 0 else 1.0  # left tendon on −x: negative hinge angles curl toward −x
    final = qs[-1] * sign
    assert np.all(final > -1e-6) and final.sum() > np.radians(90)
    assert final[-6:].mean() > 5 * final[:6].mean()  # distal joints bend far more than proximal ones
    # Tip first in time too: the tip joint reaches 10° before the mid joint does.
    t_tip = np.argmax(qs[:, -1] * sign > np.radians(10))
    t_mid = np.argmax(qs[:, 12] * sign > np.radians(10))
    assert qs[:, -1].any() and (t_mid == 0 or t_tip < t_mid)
    assert np.sign(env.observe().tip_xz[0]) == sign


@pytest.mark.parametrize("shape", SHAPES)
def test_every_shape_builds_and_touches_arm(shape, cfg):
    m = build_model(cfg, ObjectSpec(shape, 0.05))
    obj = m.body("object").id
    geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == obj and m.geom_contype[g]]
    assert geoms and m.body_mocapid[obj] == 0
    env = Env(cfg)
    env.reset(target=(-0.10, 0.30), obj=ObjectSpec(shape, 0.05))
    assert env.model.ngeom == m.ngeom and env.model.nmesh == m.nmesh


def test_obstacles_collide_with_arm(cfg):
    env = Env(cfg, obstacles=(Obstacle("box", -0.06, 0.30, 0.04),))
    env.reset(target=(-0.2, 0.2))
    for _ in range(1500):
        env.step([2.0, 0.0])
    m, d = env.model, env.data
    obst = m.geom("obst0").id
    assert any(obst in (c.geom1, c.geom2) for c in d.contact[: d.ncon])


def test_friction_sets_joint_friction_and_contact(cfg):
    lo = SimConfig(friction=0.05)
    assert joint_params(lo).frictionloss[0] == pytest.approx(joint_params(cfg).frictionloss[0] / 2)
    assert build_model(lo).geom_friction[build_model(lo).geom("g0").id][0] == pytest.approx(0.05)


def test_an_unmeasured_mujoco_release_is_named_in_a_warning():
    from sim.model import MEASURED_MUJOCO, _warn_if_unmeasured

    with pytest.warns(RuntimeWarning, match="MuJoCo 9.9.9 is installed"):
        _warn_if_unmeasured.__wrapped__("9.9.9")
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _warn_if_unmeasured.__wrapped__(MEASURED_MUJOCO)


def _held_pose(env: Env, forces: tuple[float, float], steps: int = 1500) -> tuple[np.ndarray, set[str]]:
    """Hold ``forces`` [N] from rest; the joint angles then and the geoms touching the mount."""
    env.reset()
    env.step(forces, n=steps)
    m, d = env.model, env.data
    mount = m.geom("mount").id
    touching = {m.geom(c.geom1 + c.geom2 - mount).name for c in d.contact[: d.ncon] if mount in (c.geom1, c.geom2)}
    return env.data.qpos[: env.n_units].copy(), touching


@pytest.mark.parametrize("side", [0, 1])
def test_the_block_mount_stops_the_base_hinge_at_a_few_degrees(side):
    # The model every number before 2026-12-18 was measured with: its first unit's corner meets the
    # block after ~3.3°, whatever the tension, and that is the only contact.
    env = Env(SimConfig(mount="block"))
    env.reset(target=(0.24, -0.09))
    for f in (2.0, 15.0):
        q, touching = _held_pose(env, (f, 0.0) if side == 0 else (0.0, f))
        assert np.radians(2.5) < abs(q[0]) < np.radians(4.5)
        assert touching == {"g0"}


@pytest.mark.parametrize("side", [0, 1])
def test_the_face_mount_lets_the_base_hinge_reach_its_limit(side):
    cfg = SimConfig(mount="face")
    env = Env(cfg)
    env.reset(target=(0.24, -0.09) if side == 0 else (-0.24, -0.09))  # the object out of the curl's way
    q, _ = _held_pose(env, (cfg.f_max_n, 0.0) if side == 0 else (0.0, cfg.f_max_n))
    assert abs(q[0]) == pytest.approx(cfg.joint_limit_rad, abs=STEADY_TOL_RAD)
    assert np.sign(q[0]) == (-1 if side == 0 else 1)


def test_the_face_mount_leaves_the_free_pose_as_without_a_mount():
    # Below the forces that coil the arm onto its own base, nothing touches the face mount: the pose
    # is the one of the same arm whose mount collides with nothing.
    cfg = SimConfig(mount="face")
    free = Env(cfg)
    mount = free.model.geom("mount").id
    free.model.geom_contype[mount] = free.model.geom_conaffinity[mount] = 0
    env = Env(cfg)
    for e in (env, free):
        e.reset(target=(0.24, -0.09))
    for f in (1.0, 2.0, 4.0):
        q, touching = _held_pose(env, (f, 0.0))
        q_free, _ = _held_pose(free, (f, 0.0))
        assert not touching
        np.testing.assert_allclose(q, q_free, atol=1e-9)
    assert abs(q[0]) > np.radians(15)  # 4 N turns the base far past the block's 3.3°


def test_a_stored_config_without_a_mount_is_the_block():
    d = SimConfig(mount="face").to_dict()
    assert SimConfig.from_dict(d).mount == "face"
    del d["mount"]
    assert SimConfig.from_dict(d).mount == "block"
    with pytest.raises(Exception, match="mount must be one of block, face"):
        SimConfig(mount="plate")  # type: ignore[arg-type]


def test_a_lagged_motor_follows_its_command_with_the_time_constant():
    cfg = SimConfig(motor_tau_s=0.2)
    env = Env(cfg)
    env.reset()
    env.step((6.0, 0.0), n=100)  # 0.2 s: one time constant
    np.testing.assert_allclose(env.data.act[:2], [6.0 * (1 - np.exp(-1.0)), 0.0], rtol=1e-9)
    # The tension that acted in the last step is the activation before it (forces, then integration).
    np.testing.assert_allclose(env.data.actuator_force[0], 6.0 * (1 - np.exp(-0.99)), rtol=1e-9)
    env.step((6.0, 0.0), n=1000)
    assert env.data.act[0] == pytest.approx(6.0, rel=1e-4)
    ideal = Env(SimConfig())
    ideal.reset()
    ideal.step((6.0, 0.0), n=1)
    assert ideal.model.na == 0 and ideal.data.actuator_force[0] == pytest.approx(6.0)
    with pytest.raises(Exception, match="not supported"):
        SimConfig(motor_tau_s=0.2, tendon_friction=0.4)


def test_the_hardware_fit_physics_is_the_published_damping_on_a_base_that_turns():
    # ζ = 0.13 from the ring-down tests of a printed arm: released from a held curl, the arm swings
    # further past its rest pose than with the nominal ζ = 0.5.
    def overshoot_deg(cfg: SimConfig) -> float:
        env = Env(cfg)
        env.reset(target=(0.24, -0.09))
        env.step((1.0, 0.0), n=1500)
        swing = []
        for _ in range(1000):
            env.step((0.0, 0.0))
            swing.append(env.data.qpos[: env.n_units].sum())
        return float(np.degrees(max(swing)))

    fit = physics_preset("hardware-fit")
    assert (fit.damping_ratio, fit.mount, fit.k_taper_exp) == (0.13, "face", SimConfig().k_taper_exp)
    assert physics_preset("nominal") == SimConfig()
    assert overshoot_deg(fit) > overshoot_deg(SimConfig(mount="face")) + 8.0
    with pytest.raises(Exception, match="unknown physics 'soft'; choose one of nominal, hardware-fit"):
        physics_preset("soft")
