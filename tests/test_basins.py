"""Replay with measured basins: the offsets, the mirror, and which demo a query replays."""

import numpy as np
import pytest

from policy.basins import BasinConfig, mirrored, offsets, ranked


def test_offsets_are_the_target_then_rings_of_their_radius():
    o = offsets(BasinConfig(rings_m=(0.01, 0.02), per_ring=(3, 4)))
    assert o.shape == (8, 2) and np.array_equal(o[0], [0.0, 0.0])
    np.testing.assert_allclose(np.hypot(*o[1:4].T), 0.01)
    np.testing.assert_allclose(np.hypot(*o[4:].T), 0.02)
    with pytest.raises(ValueError, match="pair up"):
        BasinConfig(rings_m=(0.01,), per_ring=(3, 4))


def test_a_query_replays_the_demo_whose_basin_covers_it_not_the_nearest():
    offs = np.array([[0.0, 0.0], [0.01, 0.0], [-0.01, 0.0]])  # (P, 2)
    targets = np.array([[0.10, 0.20], [0.125, 0.20]])
    # demo 0 grasps only at its own target and to its left; demo 1 also 1 cm to its left
    outcomes = np.array([[1.0, 0.0, 1.0], [1.0, 0.0, 1.0]])
    per_demo = np.repeat(offs[None], 2, 0)
    q = np.array([[0.111, 0.20]])  # nearer demo 0 (11 mm right of it), 14 mm left of demo 1
    idx, est = ranked(q, targets, per_demo, outcomes, BasinConfig(k=2, bandwidth_m=0.004), n=2)
    assert idx.tolist() == [[1, 0]] and est[0, 0] > est[0, 1]
    # k = 1 is nearest-demo replay
    assert ranked(q, targets, per_demo, outcomes, BasinConfig(k=1))[0].tolist() == [[0]]
    # unmeasured offsets carry no weight: with demo 1's own target and left unknown, demo 0 wins
    unknown = outcomes.copy()
    unknown[1, [0, 2]] = np.nan
    idx, est = ranked(q, targets, per_demo, unknown, BasinConfig(k=2, bandwidth_m=0.004))
    assert idx.tolist() == [[0]]


def test_the_mirror_demos_carry_the_mirror_basins():
    offs = np.array([[0.0, 0.0], [0.01, 0.005]])
    t, o, s = mirrored(np.array([[0.1, 0.2]]), offs, np.array([[1.0, 0.0]]))
    assert t.tolist() == [[0.1, 0.2], [-0.1, 0.2]]
    assert o[1].tolist() == [[-0.0, 0.0], [-0.01, 0.005]] and s.tolist() == [[1.0, 0.0], [1.0, 0.0]]


def test_the_experiment_measures_basins_once_and_writes_a_record(tmp_path, capsys):
    import json

    from data import dataset as D
    from experiments import replay_basins as R

    small = tmp_path / "two.h5"
    D.create(small, demos=D.read(D.DEFAULT_DATASET).demos[:3])  # 2 train demos and 1 valid, say
    args = ["--data", str(small), "--seeds", "0", "--n", "4", "--band", "0", "--k", "2", "--threads", "1",
            "-o", str(tmp_path / "out")]
    assert R.main(args) == 0
    rec = json.loads((tmp_path / "out" / "replay_basins.json").read_text())
    assert rec["record"]["kind"] == "replay_basins" and rec["offsets"] == 25
    assert rec["basin_rollouts"] <= rec["demos"] * 25 and rec["rows"][0]["n"] == 4
    assert {"nearest", "basin", "same_demo"} <= set(rec["rows"][0])
    mtime = (tmp_path / "out" / "basins.npz").stat().st_mtime_ns
    assert R.main(args) == 0  # the basins are read back, not measured again
    assert (tmp_path / "out" / "basins.npz").stat().st_mtime_ns == mtime
    assert R.main(["--data", str(small), "--k", "0", "-o", str(tmp_path / "bad")]) == 2
    assert "error:" in capsys.readouterr().err
