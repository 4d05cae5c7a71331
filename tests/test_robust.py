"""Robust grasps first: a grasp played again with the object moved and the tendons wobbling, and
``improve --robust`` keeping the candidates that survive the most."""

import json

import numpy as np
import pytest

from data import dataset
from data.region import TRAINING_BAND
from experiments.improve import ImproveConfig, improve
from experiments.improve_report import markdown
from policy.policy import Samples, load
from policy.robust import NOISE_DRAWS, PERTURBATIONS, SHIFT_M, own_basin, perturbed, survival, survived
from sim.rollout import make_trial


@pytest.fixture(scope="module")
def shipped():
    from app.cli_args import policy_arg

    return load(policy_arg("flow"))


def test_the_perturbations_move_the_object_10mm_and_wobble_the_forces(shipped):
    targets = TRAINING_BAND.sample(2, seed=3, spread=False)  # (2, 2)
    s = shipped.sample(targets, seed=0)
    t0 = (float(targets[0][0]), float(targets[0][1]))
    trials = perturbed(shipped, t0, s, 0, (1, 2))
    base = make_trial(s.curve(0, shipped.sim_config.f_max_n), float(s.durations[0]), t0, shipped.sim_config)
    moved = [t for t in trials if t.target != base.target]
    noisy = [t for t in trials if t.target == base.target]
    assert len(noisy) == NOISE_DRAWS and 1 <= len(moved) <= PERTURBATIONS - NOISE_DRAWS
    for t in moved:
        assert np.hypot(t.target[0] - t0[0], t.target[1] - t0[1]) == pytest.approx(SHIFT_M)
        np.testing.assert_array_equal(t.controls, base.controls)  # the same forces, the object elsewhere
    for t in noisy:
        d = t.controls - base.controls
        assert 0.05 < float(np.sqrt(np.mean(d**2))) < 1.0  # sd 0.3 N on each tendon, clipped at 0
        assert t.controls.min() >= 0 and t.controls.max() <= shipped.sim_config.f_max_n
    again = perturbed(shipped, t0, s, 0, (1, 2))
    other = perturbed(shipped, t0, s, 0, (1, 3))
    np.testing.assert_array_equal(again[-1].controls, trials[-1].controls)  # a key gives the same noise
    assert not np.array_equal(other[-1].controls, trials[-1].controls)


def test_survival_counts_what_still_encloses(shipped):
    band = TRAINING_BAND.sample(1, seed=5, spread=False)
    limp = Samples(np.zeros((1, 80, 2)), np.array([3.0]), 0, 0)  # no tension: the arm never wraps anything
    assert survival(shipped, band, limp, [(0,)]).tolist() == [0.0]
    b = own_basin(shipped, n=4, seed=0, region=TRAINING_BAND)
    assert 1 <= b["grasps"] <= 4  # the shipped policy grasps most band targets with one sample
    assert 0.0 < b["share"] <= 1.0 and b["ci95"][0] <= b["share"] <= b["ci95"][1]
    assert b["grasps"] * (NOISE_DRAWS + 1) <= b["rollouts"] - 4 <= b["grasps"] * PERTURBATIONS


def test_improve_robust_keeps_the_candidate_that_survives_the_most(tmp_path):
    from app.cli_args import policy_arg

    cfg = ImproveConfig(rounds=1, targets=3, verify=4, region="train", iters=2, eval_n=0, robust=True, basin_n=3)
    s = improve(policy_arg("flow"), dataset.DEFAULT_DATASET, tmp_path, cfg, log=lambda _m: None)
    kept = json.loads((tmp_path / "round_0" / "kept.json").read_text())
    assert kept["kept"] and kept["robust_rollouts"] > 0
    shares = [row for row in kept["robust_shares"] if row]
    assert len(shares) == len(kept["kept"])  # keep 1: one grasp at each target a candidate grasped
    for g, row in zip(kept["kept"], shares, strict=True):
        assert g["robust_share"] == max(row) == row[0]
    row = s["rounds"][0]
    assert row["robust_rollouts"] == kept["robust_rollouts"]
    assert row["basin"]["n"] == 3 and s["start_basin"]["n"] == 3
    assert "own grasps surviving, of 3" in markdown(s).splitlines()[0]
    # Weighting the original demos: training draws them W times as often as the policy's own grasps.
    from policy.train import TrainConfig, Trainer, TrainError

    data = tmp_path / "round_0" / "demos.h5"
    t = Trainer(data, TrainConfig(iters=0, patch=4, demo_weight=5.0), tmp_path / "w")
    ours = np.array([d.source == "policy" for d in dataset.read(data).demos if d.name not in t.ds.masks.get("valid", ())])
    w = t.weights.numpy()
    assert len(w) == len(t.train_set) == 2 * t.n_train  # the demos and their mirror images
    assert set(w[: t.n_train][ours]) <= {1.0} and set(w[: t.n_train][~ours]) == {5.0}
    np.testing.assert_array_equal(w[: t.n_train], w[t.n_train :])
    assert Trainer(data, TrainConfig(iters=0, patch=4), tmp_path / "u").weights is None  # the uniform draw, as before
    with pytest.raises(TrainError, match="demo_weight"):
        TrainConfig(demo_weight=0)


def test_survived_runs_in_slices_with_the_same_counts(shipped, monkeypatch):
    import policy.robust as R

    band = TRAINING_BAND.sample(3, seed=7, spread=False)
    s = shipped.sample(band, seed=1)
    keys = [(9, i) for i in range(3)]
    whole = survived(shipped, band, s, keys)
    monkeypatch.setattr(R, "CHUNK_TRIALS", 1)  # one grasp per slice
    sliced = survived(shipped, band, s, keys)
    np.testing.assert_array_equal(whole[0], sliced[0])
    np.testing.assert_array_equal(whole[1], sliced[1])
