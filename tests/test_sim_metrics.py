"""Grasp metrics: the pure geometry functions and the scripted grasp vs a pinch and a miss."""

import numpy as np
import pytest

from sim import DEFAULT_TARGET, Env, RampSchedule, scripted_grasp
from sim.metrics import MIN_COVERAGE_DEG, MIN_LINKS, coverage_deg, is_enclosed, winding_deg


def test_coverage_of_points_around_a_centre():
    c = np.zeros(2)
    ang = np.radians([0, 90, 180])
    pts = np.column_stack([np.cos(ang), np.sin(ang)])
    assert coverage_deg(pts, c) == pytest.approx(180.0)
    assert coverage_deg(pts[:1], c) == 0.0
    ring = np.radians(np.arange(0, 360, 30))
    assert coverage_deg(np.column_stack([np.cos(ring), np.sin(ring)]), c) == pytest.approx(330.0)


def test_winding_counts_full_turns_with_sign():
    a = np.linspace(0, 3 * np.pi, 50)
    pts = np.column_stack([np.cos(a), np.sin(a)])
    assert winding_deg(pts, np.zeros(2)) == pytest.approx(540.0)
    assert winding_deg(pts[::-1], np.zeros(2)) == pytest.approx(-540.0)
    line = np.column_stack([np.full(10, 1.0), np.linspace(-1, 1, 10)])
    assert abs(winding_deg(line, np.zeros(2))) < 91.0


def test_enclosed_rule():
    assert is_enclosed(MIN_LINKS, MIN_COVERAGE_DEG, 0.0)
    assert not is_enclosed(MIN_LINKS - 1, 300.0, 400.0)
    assert not is_enclosed(MIN_LINKS, MIN_COVERAGE_DEG - 1, 200.0)
    assert is_enclosed(MIN_LINKS, 100.0, -320.0)


@pytest.fixture(scope="module")
def scripted_result():
    env = Env()
    env.reset(target=DEFAULT_TARGET)
    sched = scripted_grasp()
    return env.execute(sched, sched.duration)


def test_scripted_grasp_encloses_and_cages(scripted_result):
    r = scripted_result
    assert r.stable and r.enclosed and r.caged
    assert r.links_in_contact >= MIN_LINKS and r.coverage_deg >= MIN_COVERAGE_DEG
    assert 0.0 <= r.max_slip_m < 0.04 and r.min_distance_m == 0.0


def test_scripted_grasp_mirrors_for_right_side_targets():
    env = Env()
    target = (-DEFAULT_TARGET[0], DEFAULT_TARGET[1])
    env.reset(target=target)
    sched = scripted_grasp(target)
    r = env.execute(sched, sched.duration, check_cage=False)
    assert r.enclosed and r.winding_deg > 0  # mirrored motion, mirrored winding sign


def test_pinch_is_not_enclosed():
    # A slow plain curl at a target near the excluded band squeezes it between 2-3 links only.
    env = Env()
    env.reset(target=(-0.07, 0.271))
    sched = RampSchedule.of([(0.8, 0.0, 0.0), (2.5, 1.0, 0.0), (1.0, 1.0, 0.0)])
    r = env.execute(sched, sched.duration)
    assert 2 <= r.links_in_contact < MIN_LINKS
    assert not r.enclosed and not r.caged


def test_miss_is_not_enclosed():
    # The scripted schedule for the left target, run at a mirrored target, swings away from it.
    env = Env()
    env.reset(target=(-DEFAULT_TARGET[0], DEFAULT_TARGET[1]))
    sched = scripted_grasp(DEFAULT_TARGET)
    r = env.execute(sched, sched.duration)
    assert r.links_in_contact == 0 and r.min_distance_m > 0.05
    assert not r.enclosed and not r.caged
