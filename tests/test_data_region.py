"""Target regions and the binomial interval."""

import numpy as np
import pytest

from data.region import TRAINING_BAND, WHOLE, RegionError, region
from data.stats import wilson_interval
from sim import Workspace


def test_training_region_share_is_computed_and_below_8_percent():
    share = TRAINING_BAND.share()
    assert 0.04 < share < 0.08
    # Independent Monte Carlo estimate of the same share.
    pts = Workspace().sample_uniform(100_000, np.random.default_rng(0))
    mc = TRAINING_BAND.contains(pts[:, 0], pts[:, 1]).mean()
    assert abs(mc - share) < 0.004
    assert WHOLE.share() == pytest.approx(1.0)


def test_samples_lie_inside_are_seeded_and_spread():
    a = TRAINING_BAND.sample(30, seed=0)
    assert a.shape == (30, 2) and TRAINING_BAND.contains(a[:, 0], a[:, 1]).all()
    np.testing.assert_array_equal(a, TRAINING_BAND.sample(30, seed=0))
    assert not np.array_equal(a, TRAINING_BAND.sample(30, seed=1))
    assert (a[:, 0] < 0).sum() >= 10 and (a[:, 0] > 0).sum() >= 10  # both sides of the base
    u = WHOLE.sample(500, seed=0, spread=False)
    assert WHOLE.workspace.contains(u[:, 0], u[:, 1]).all()


def test_region_lookup():
    assert region("train") is TRAINING_BAND and region("all") is WHOLE
    with pytest.raises(RegionError, match="choose one of train, all"):
        region("green")
    with pytest.raises(RegionError):
        TRAINING_BAND.sample(0)


def test_wilson_interval():
    lo, hi = wilson_interval(5, 10)
    assert lo == pytest.approx(0.2366, abs=1e-4) and hi == pytest.approx(0.7634, abs=1e-4)
    lo, hi = wilson_interval(0, 10)
    assert lo == 0 and hi == pytest.approx(0.2775, abs=1e-4)
    assert wilson_interval(200, 200)[1] == 1.0 and wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError):
        wilson_interval(3, 2)
