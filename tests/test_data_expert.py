"""The expert demonstrator on the real simulator: schedule family, U* representation, CEM, recording."""

import numpy as np
import pytest

from data.curves import fit, sample
from data.demo import record_demo
from data.expert import Expert, ExpertConfig, SolutionLibrary, score
from data.schedule_family import N_PARAMS, PHASE_MIN_S, TIGHTEN_PARAMS, decode, encode, hand_seeds, schedule_curve
from sim import DEFAULT_TARGET, Env, GraspResult


def test_encode_inverts_decode():
    rng = np.random.default_rng(0)
    for u in rng.uniform(0.02, 0.98, (50, N_PARAMS)):
        s = decode(u, True, 15.0)
        (t1, t2, t3, _), f = s.durations, np.asarray(s.forces)
        p1 = f[0, 1] if f[0, 1] > 0 else -f[0, 0]
        rho = f[2, 1] / f[1, 1] if f[1, 1] > 0 else u[6]
        phys = (p1, t1, f[1, 0], f[1, 1], t2, f[2, 0], rho, t3)
        np.testing.assert_allclose(encode(phys, 15.0), u, atol=1e-9)


def test_decode_ranges_and_mirror():
    rng = np.random.default_rng(1)
    for u in rng.uniform(0, 1, (200, N_PARAMS)):
        s = decode(u, True, 15.0)
        f = np.asarray(s.forces)
        assert f.min() >= 0 and f.max() <= 15.0 and min(s.durations) >= PHASE_MIN_S - 1e-12
        assert 0.8 < s.duration <= 0.3 + 1.0 + 1.2 + 1.2 + 1e-9
        mirrored = decode(u, False, 15.0)
        np.testing.assert_array_equal(np.asarray(mirrored.forces), f[:, ::-1])
    assert hand_seeds(15.0).shape == (6, N_PARAMS)


def test_expert_curve_survives_the_policy_representation():
    """U* lies in the spline space of I, so I(I^-1(U*)) reproduces it up to the clipping at 0 N
    (measured over 300 draws: median 0.003 N, worst 0.15 N; the raw ramps lose 0.04 N / 0.55 N)."""
    rng = np.random.default_rng(2)
    errs, raw = [], []
    for u in rng.uniform(0, 1, (40, N_PARAMS)):
        s = decode(u, True, 15.0)
        c = schedule_curve(s, 15.0)
        again = fit(None, sample(c, c.duration_s), c.duration_s, 15.0)
        t = np.linspace(0, c.duration_s, 997)
        errs.append(np.max(np.abs(again(t) - c(t))))
        raw.append(np.max(np.abs(fit(None, sample(s, s.duration), s.duration, 15.0)(t) - s(t))))
    assert max(errs) < 0.2 and np.median(errs) < 0.01
    assert np.median(errs) < 0.2 * np.median(raw)


def test_score_orders_outcomes():
    miss = GraspResult(False, False, 0, 0.0, 0.0, 0.05)
    pinch = GraspResult(False, False, 2, 100.0, 30.0, 0.0)
    wrap = GraspResult(True, False, 8, 230.0, -330.0, 0.0)
    blown = GraspResult(False, False, 0, 0.0, 0.0, np.inf, stable=False)
    assert score(blown) < score(miss) < score(pinch) < score(wrap)


def test_expert_grasps_the_default_target_deterministically():
    # 16 draws: the default (tightening) family's first 8 at this target enclose but are pulled out.
    ex = Expert(expert_cfg=ExpertConfig(iterations=1, population=16, seed=0))
    a = ex.solve(DEFAULT_TARGET)
    b = ex.solve(DEFAULT_TARGET)
    assert a.success and a.result.caged and a.result.links_in_contact >= 4
    np.testing.assert_array_equal(a.params, b.params)
    assert a.rollouts == b.rollouts and a.rollouts >= 8
    # The returned U* really grasps when executed by a plain Env.
    env = Env()
    env.reset(target=DEFAULT_TARGET)
    assert env.execute(a.curve, a.duration_s) == a.result


def test_expert_mirrors_to_the_right_side():
    ex = Expert(expert_cfg=ExpertConfig(iterations=1, population=8, seed=0))
    right = ex.solve((-DEFAULT_TARGET[0], DEFAULT_TARGET[1]))
    assert right.success
    f = right.curve(np.linspace(0, right.duration_s, 50))
    assert f[-1, 0] > f[-1, 1]  # hook wrap: the far tendon (left, for x > 0) ends the harder one


def test_record_demo_matches_execution():
    ex = Expert(expert_cfg=ExpertConfig(iterations=1, population=8))
    res = ex.solve(DEFAULT_TARGET)
    demo, result = record_demo(res.curve, res.duration_s, DEFAULT_TARGET, source="expert")
    assert result == res.result and demo.success and demo.source == "expert"
    assert demo.t[0] == 0 and demo.t[-1] == pytest.approx(res.duration_s)
    np.testing.assert_allclose(np.diff(demo.t)[:-1], 0.02)
    np.testing.assert_allclose(demo.forces, res.curve(demo.t))
    assert np.all(demo.qpos[0] == 0) and demo.states.shape[0] == demo.num_samples
    np.testing.assert_allclose(demo.resampled(15.0), sample(res.curve, res.duration_s), atol=0.05)


def test_library_offers_nearest_mirrored_solutions():
    lib = SolutionLibrary()
    assert lib.nearest((0.1, 0.2)).shape == (0, N_PARAMS)
    lib.add((-0.2, 0.2), np.full(N_PARAMS, 0.1))
    lib.add((0.15, 0.3), np.full(N_PARAMS, 0.2))
    near = lib.nearest((0.2, 0.21), k=1)
    np.testing.assert_array_equal(near, np.full((1, N_PARAMS), 0.1))  # |x| makes (−0.2, 0.2) the closest
    assert lib.nearest((0.2, 0.21), k=5).shape == (2, N_PARAMS)


def test_bad_expert_config_is_refused():
    with pytest.raises(ValueError, match="elites"):
        ExpertConfig(population=4, elites=8)


def test_a_failed_search_gets_a_fresh_restart():
    """Behind the base plane nothing encloses with a tiny budget: the restart runs and is counted."""
    target = (-0.17, -0.05)
    once = Expert(expert_cfg=ExpertConfig(iterations=1, population=4, elites=2, restarts=0)).solve(target)
    twice = Expert(expert_cfg=ExpertConfig(iterations=1, population=4, elites=2, restarts=1)).solve(target)
    assert not once.success and len(once.best_scores) == 1
    assert len(twice.best_scores) == 2 and twice.rollouts >= once.rollouts + 4


def test_robust_neighbours_are_in_the_workspace_and_off_by_default():
    from data.expert import Expert, ExpertConfig

    assert Expert()._neighbours((-0.16, 0.265)) == []
    ex = Expert(expert_cfg=ExpertConfig(robust_m=0.006))
    pts = ex._neighbours((-0.16, 0.265))
    assert len(pts) == 4
    assert all(abs(np.hypot(x + 0.16, z - 0.265) - 0.006) < 1e-9 for x, z in pts)
    # Next to the excluded band the neighbour across it is dropped.
    assert len(ex._neighbours((-0.0535, 0.31))) == 3


def test_a_tightened_schedule_ends_on_the_wrapping_tendon_and_survives_the_curve_operators():
    rng = np.random.default_rng(3)
    for u in rng.uniform(0.02, 0.98, (30, N_PARAMS + TIGHTEN_PARAMS)):
        s = decode(u, True, 15.0)
        f = np.asarray(s.forces)
        assert len(s.durations) == 5 and s.durations[3] == pytest.approx(PHASE_MIN_S + 0.8 * u[9])
        wrap = 0 if f[2, 0] >= f[2, 1] else 1  # the tendon pulling harder at the end of the wrap
        assert f[3, wrap] == pytest.approx(15.0 * u[8] ** 2) and f[3, 1 - wrap] == 0.0
        np.testing.assert_array_equal(f[4], f[3])  # settle holds the tightened forces
        np.testing.assert_array_equal(decode(u[:N_PARAMS], True, 15.0).forces, f[[0, 1, 2, 2]])
        phys = (*encode_phys(s, u), f[3, wrap], s.durations[3])
        np.testing.assert_allclose(encode(phys, 15.0), u, atol=1e-9)
        c = schedule_curve(s, 15.0)
        again = fit(None, sample(c, c.duration_s), c.duration_s, 15.0)
        t = np.linspace(0, c.duration_s, 997)
        assert np.max(np.abs(again(t) - c(t))) < 0.2
    assert hand_seeds(15.0, N_PARAMS + TIGHTEN_PARAMS).shape == (6, N_PARAMS + TIGHTEN_PARAMS)
    with pytest.raises(ValueError, match="8 or 10"):
        decode(np.zeros(9), True, 15.0)


def encode_phys(s, u):
    """The 8 physical base parameters of a decoded schedule (as test_encode_inverts_decode reads them)."""
    (t1, t2, t3, *_), f = s.durations, np.asarray(s.forces)
    p1 = f[0, 1] if f[0, 1] > 0 else -f[0, 0]
    rho = f[2, 1] / f[1, 1] if f[1, 1] > 0 else u[6]
    return (p1, t1, f[1, 0], f[1, 1], t2, f[2, 0], rho, t3)


def test_the_slow_family_stretches_phases_and_limits_tendon_rates():
    from data.schedule_family import FAMILIES, SETTLE_S

    slow = FAMILIES["slow"]
    rng = np.random.default_rng(0)
    for u in rng.uniform(0, 1, (50, N_PARAMS + TIGHTEN_PARAMS)):
        fast_s, slow_s = decode(u, True, 15.0), decode(u, True, 15.0, slow)
        np.testing.assert_array_equal(fast_s.forces, slow_s.forces)  # the same set points, paced slower
        for d_fast, d_slow in zip(fast_s.durations[:-1], slow_s.durations[:-1], strict=True):
            assert d_slow >= slow.stretch * d_fast - 1e-12
        assert slow_s.durations[-1] == SETTLE_S
        f = np.vstack([[0.0, 0.0], slow_s.forces])
        rates = np.abs(np.diff(f, axis=0)).max(axis=1) / np.array(slow_s.durations)
        assert rates.max() <= slow.max_rate_n_s * (1 + 1e-9)
    with pytest.raises(ValueError, match="unknown schedule family"):
        ExpertConfig(family="medium")
