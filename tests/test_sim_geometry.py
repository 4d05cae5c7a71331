"""Spiral geometry: the default design's numbers and the hole rule."""

import math

import numpy as np
import pytest

from sim import SimError, SpiralParams, unit_geometry
from sim.geometry import taper_angle, width


def test_default_design_matches_official_tool():
    p = SpiralParams()
    g = unit_geometry(p)
    assert p.n_units == 24 and len(g.length) == 24
    assert g.total_length == pytest.approx(0.464, abs=0.002)
    assert g.width_dist[-1] == pytest.approx(0.0100, abs=2e-4)  # tip
    assert g.width_prox[0] == pytest.approx(0.0922, abs=5e-4)  # base
    assert g.length[-1] == pytest.approx(0.00549, abs=5e-5)
    assert math.degrees(taper_angle(p)) == pytest.approx(10.0, abs=0.1)


def test_units_are_self_similar_base_to_tip():
    p = SpiralParams()
    g = unit_geometry(p)
    np.testing.assert_allclose(g.length[:-1] / g.length[1:], p.gamma, rtol=1e-12)
    np.testing.assert_allclose(g.width_prox[:-1] / g.width_prox[1:], p.gamma, rtol=1e-12)
    np.testing.assert_allclose(g.joint_s[1:], np.cumsum(g.length)[:-1])


def test_holes_sit_inside_units_on_tilted_faces():
    p = SpiralParams()
    g = unit_geometry(p)
    assert np.all(g.hole_prox < g.width_prox / 2) and np.all(g.hole_dist < g.width_dist / 2)
    assert np.all(g.inset_prox + g.inset_dist < g.length)  # the two holes of a unit never cross
    # Where not capped, the inset is offset·tan(α): the span closes near the Δθ stop.
    free = g.inset_prox < 0.45 * g.length - 1e-12
    assert free.any()
    np.testing.assert_allclose(g.inset_prox[free], g.hole_prox[free] * math.tan(p.face_angle_rad), rtol=0.05)
    assert g.hole_prox[0] == pytest.approx(0.9 * g.width_prox[0] / 2, rel=0.05)


def test_width_formula():
    p = SpiralParams()
    assert float(width(p, 0.0)) == pytest.approx(p.a_m * (math.exp(2 * math.pi * p.b) - 1))


@pytest.mark.parametrize(
    "kwargs, words",
    [({"n_units": 1}, "n_units"), ({"a_m": -1.0}, "a_m"), ({"b": 5.0}, "b must be"), ({"dtheta_rad": 2.0}, "dtheta")],
)
def test_bad_spiral_parameters_raise(kwargs, words):
    with pytest.raises(SimError, match=words):
        SpiralParams(**kwargs)
