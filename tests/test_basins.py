"""Replay with measured basins: the offsets, the mirror, and which demo a query replays."""

import json
import shutil
from types import SimpleNamespace

import numpy as np
import pytest

from policy.basins import BasinConfig, candidates, mirrored, offsets, ranked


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


def test_candidates_rank_each_block_of_nearest_demos_and_cycle_past_the_last():
    rng = np.random.default_rng(3)
    targets = rng.uniform(-0.1, 0.1, (7, 2))
    offs = np.repeat(offsets(BasinConfig(rings_m=(0.01,), per_ring=(4,)))[None], 7, 0)  # (7, 5, 2)
    outcomes = rng.integers(0, 2, (7, 5)).astype(float)
    q = rng.uniform(-0.1, 0.1, (4, 2))
    cfg = BasinConfig(rings_m=(0.01,), per_ring=(4,), k=3)
    c = candidates(q, targets, offs, outcomes, cfg, n=9)
    assert c.shape == (4, 9)
    # the first block is ranked() itself
    assert np.array_equal(c[:, :3], ranked(q, targets, offs, outcomes, cfg, n=3)[0])
    near = np.argsort(((q[:, None] - targets[None]) ** 2).sum(-1), axis=1, kind="stable")
    for row, order in zip(c, near, strict=True):
        assert set(row[:3]) == set(order[:3]) and set(row[3:6]) == set(order[3:6])  # blocks of nearness
        assert set(row[6:7]) == set(order[6:7]) and sorted(row[:7]) == list(range(7))  # every demo once...
        assert row[7:].tolist() == row[:2].tolist()  # ...then the list again


@pytest.fixture(scope="module")
def six_basin(tmp_path_factory):
    """A basin policy trained on the first six shipped demos (its basins measured: 150 rollouts), once
    per module; each test takes its own copy (:func:`_basin_policy`)."""
    from data import dataset as D
    from policy.train import TrainConfig, Trainer

    made = tmp_path_factory.mktemp("six_basin")
    D.create(made / "six.h5", demos=D.read(D.DEFAULT_DATASET).demos[:6])
    tr = Trainer(made / "six.h5", TrainConfig(model="basin"), made / "run")
    tr.run()
    return made, tr.n_train


def _basin_policy(tmp_path, six_basin):
    """``tmp_path/six.h5`` and the basin policy trained on it in ``tmp_path/run`` (``.out``, ``.n_train``)."""
    made, n_train = six_basin
    shutil.copytree(made, tmp_path, dirs_exist_ok=True)
    return SimpleNamespace(out=tmp_path / "run", n_train=n_train)


def test_a_basin_policy_measures_its_demos_and_gives_a_target_its_candidates_in_rank_order(tmp_path, six_basin):
    from policy.basin_measure import measure
    from policy.policy import PolicyError, load

    tr = _basin_policy(tmp_path, six_basin)
    pol = load(tmp_path / "run" / "best.pt")
    assert pol.kind == "basin" and pol.memory is not None and pol.basins is not None
    m = tr.n_train
    per_demo, outcomes = pol.basins
    assert per_demo.shape == (2 * m, 25, 2) and outcomes.shape == (2 * m, 25)
    # the stored basins are the simulator's verdicts on the demos themselves, the mirrors' copied
    again = measure(pol, pol.memory[0][:m], pol.memory[1][:m], per_demo[0])
    np.testing.assert_array_equal(outcomes[:m], again)
    np.testing.assert_array_equal(outcomes[m:], again)
    # a target repeated: its rows are its distinct candidates, best first; another target's own
    t = np.array([[0.10, 0.22]] * 4 + [[-0.05, 0.25]])
    s = pol.sample(t)
    cand = candidates(t[:1], pol.memory[0], per_demo, outcomes, BasinConfig(), n=4)[0]
    np.testing.assert_allclose(s.forces[:4], np.clip(pol.memory[1][cand, :, :2], 0, pol.f_max_n))
    assert s.steps == 0 and len({f.tobytes() for f in s.forces[:4]}) == 4
    np.testing.assert_array_equal(pol.sample(t[4:]).forces, s.forces[4:])  # a row's choice ignores the others
    with pytest.raises(PolicyError, match="basins"):
        type(pol)("basin", None, pol.model_config, pol.norm, pol.sim_config, pol.memory)


def test_a_killed_basin_measurement_goes_on_from_its_last_slice(tmp_path, six_basin, monkeypatch):
    from policy import basin_measure as B
    from policy.policy import load

    monkeypatch.setattr(B, "SLICE_DEMOS", 2)  # several slices from a few demos
    whole = load(_basin_policy(tmp_path / "a", six_basin).out / "best.pt").basins
    from data import dataset as D
    from policy.train import TrainConfig, Trainer

    small = tmp_path / "a" / "six.h5"
    asked = []
    tr = Trainer(small, TrainConfig(model="basin"), tmp_path / "b")
    tr.run(cancel=lambda: asked.append(1) or len(asked) > 1)  # stops after the first slice
    assert not (tmp_path / "b" / "best.pt").exists()
    done = np.load(tmp_path / "b" / "basins.npz")["done"]
    assert done.sum() == 2 and not done.all()
    played = []
    tr = Trainer(small, TrainConfig(model="basin"), tmp_path / "b")
    tr.run(progress=lambda p: played.append(p.step))
    assert played[0] == 2 * 25 - int(np.isnan(whole[1][:2]).sum())  # the first slice counted, not played again
    np.testing.assert_array_equal(load(tmp_path / "b" / "best.pt").basins[1], whole[1])
    assert len(D.read(small)) == 6


def test_a_basin_warm_start_keeps_what_it_learnt_and_measures_only_the_new_demos(tmp_path, six_basin):
    from data import dataset as D
    from policy.basin_measure import measure
    from policy.basins import add_tries, mirror_rows
    from policy.policy import load
    from policy.split import TrainError
    from policy.train import TrainConfig, Trainer

    tr = _basin_policy(tmp_path, six_basin)
    first = load(tmp_path / "run" / "best.pt")
    mt = first.memory[0]
    m = tr.n_train
    # one learnt try, as improve adds it: demo 0 missed 3 cm to the right of its own target
    taught = add_tries(mt, *first.basins, np.array([0]), mt[:1] + [0.03, 0.0], np.array([0.0]),
                       mirror_rows(len(mt), True))
    parent = type(first)("basin", None, first.model_config, first.norm, first.sim_config, first.memory,
                         {**first.meta, "basin_tries": 1}, taught)
    eight = tmp_path / "eight.h5"
    D.create(eight, demos=D.read(D.DEFAULT_DATASET).demos[:8])
    played = []
    grown = Trainer(eight, TrainConfig(model="basin"), tmp_path / "grown", init=parent)
    grown.run(progress=lambda p: played.append(p.step))
    pol = load(tmp_path / "grown" / "best.pt")
    n_new = 8 - m  # every demo of the dataset the parent lacks, its held-out one too
    assert grown.n_train == 8 and pol.meta["basin_tries"] == 1 and pol.meta["added_demos"] == n_new
    again = measure(pol, pol.memory[0][m:8], pol.memory[1][m:8], offsets())  # (n_new, 25)
    assert played[-1] == int((~np.isnan(again)).sum())  # only the new demos were played
    offs, outs = pol.basins  # rows: the parent's demos, the new, the parent's mirrors, the new mirrors
    assert len(outs) == 16
    for old, row in [(j, j) for j in range(m)] + [(m + j, 8 + j) for j in range(m)]:
        keep = ~np.isnan(taught[1][old])
        np.testing.assert_array_equal(outs[row][: keep.sum()], taught[1][old][keep])  # the try is still there
        np.testing.assert_array_equal(offs[row][: keep.sum()], taught[0][old][keep])
    np.testing.assert_array_equal(outs[m:8, :25], again)
    np.testing.assert_array_equal(outs[8 + m :, :25], again)  # their mirror images take the mirror basins
    np.testing.assert_array_equal(pol.memory[1][:m], first.memory[1][:m])
    with pytest.raises(TrainError, match="mirroring"):
        Trainer(eight, TrainConfig(model="basin", mirror=False), tmp_path / "other", init=parent)


def test_improve_teaches_a_basin_policy_every_try_and_adds_no_demo(tmp_path, six_basin):
    from data import dataset as D
    from experiments.improve import ImproveConfig, improve, round_targets
    from policy.policy import load

    tr = _basin_policy(tmp_path, six_basin)
    small, parent = tmp_path / "six.h5", tmp_path / "run" / "best.pt"
    cfg = ImproveConfig(rounds=1, targets=3, verify=4, region="train", eval_n=2)
    s = improve(parent, small, tmp_path / "imp", cfg, log=lambda _m: None)
    row = s["rounds"][0]
    assert row["kept"] == 0 and len(D.read(tmp_path / "imp" / "round_0" / "demos.h5")) == len(D.read(small))
    before, after = load(parent), load(tmp_path / "imp" / row["policy"])
    assert after.kind == "basin" and after.meta["basin_tries"] == 12
    measured = lambda p: int((~np.isnan(p.basins[1])).sum())  # noqa: E731
    assert measured(after) == measured(before) + 2 * 12  # each try, and its mirror image
    tries = json.loads((tmp_path / "imp" / "round_0" / "kept.json").read_text())["tries"]
    queries = np.repeat(round_targets(cfg, 0), 4, axis=0)
    m = tr.n_train
    for j, q, hit in zip(tries["demos"], queries, tries["hits"], strict=True):
        offs, outs = after.basins[0][j], after.basins[1][j]
        at = np.isclose(offs, q - after.memory[0][j]).all(-1) & ~np.isnan(outs)
        assert at.any() and hit in outs[at]  # the demo's basin holds the try...
        mirror = (j + m) % (2 * m)
        at = np.isclose(after.basins[0][mirror], (q - after.memory[0][j]) * [-1, 1]).all(-1)
        assert hit in after.basins[1][mirror][at]  # ...and its mirror demo the mirror try
    # the memory replayed is the parent's: learning changed which demo is chosen, not the demos
    np.testing.assert_array_equal(after.memory[1], before.memory[1])


def test_a_flow_beside_a_basin_policy_draws_the_candidates_past_its_best_demos(tmp_path, six_basin):
    from experiments.improve import ImproveConfig, improve
    from policy.policy import PolicyError, load

    _basin_policy(tmp_path, six_basin)
    basin, flow = load(tmp_path / "run" / "best.pt"), load("policy/assets/default.pt")
    two = type(basin)("basin", None, {**basin.model_config, "flow_from": 2}, basin.norm, basin.sim_config,
                      basin.memory, basin.meta, basin.basins).with_flow(flow)
    t = np.array([[0.10, 0.22]] * 5 + [[-0.05, 0.25]] * 3)  # (8, 2): ranks 0..4, then 0..2
    s = two.sample(t, steps=4, seed=7)
    drawn = two.flow_rows(t)
    assert drawn.tolist() == [False, False, True, True, True, False, False, True]
    np.testing.assert_array_equal(s.forces[~drawn], basin.sample(t[~drawn]).forces)  # its best demos first
    np.testing.assert_array_equal(s.forces[drawn], flow.sample(t[drawn], steps=4, seed=7).forces)  # then draws
    assert (two.replay_indices(t)[drawn] == -1).all() and (two.replay_indices(t)[~drawn] >= 0).all()
    assert two.num_params() == flow.num_params()
    again = load(two.save(tmp_path / "two.pt"))  # one file holds both
    np.testing.assert_array_equal(again.sample(t, steps=4, seed=7).forces, s.forces)
    with pytest.raises(PolicyError, match="only a basin policy"):
        flow.with_flow(flow)
    # a round of its own tries learns the demos' tries only, and the next policy keeps the flow
    cfg = ImproveConfig(rounds=1, targets=2, verify=3, region="train", eval_n=0)
    row = improve(tmp_path / "two.pt", tmp_path / "six.h5", tmp_path / "imp", cfg, log=lambda _m: None)["rounds"][0]
    after = load(tmp_path / "imp" / row["policy"])
    assert after.meta["basin_tries"] == 2 * 2 and after.fallback is not None  # 2 of each target's 3 were demos


def test_the_cli_trains_a_basin_policy_and_samples_its_ranked_candidates(tmp_path):
    import subprocess
    import sys

    from data import dataset as D

    small = tmp_path / "six.h5"
    D.create(small, demos=D.read(D.DEFAULT_DATASET).demos[:6])

    def cli(*argv):
        return subprocess.run([sys.executable, "-m", "app.cli", *argv], check=False, capture_output=True, text=True,
                              timeout=600)

    r = cli("train", "--data", str(small), "--model", "basin", "-o", str(tmp_path / "run"))
    assert r.returncode == 0, r.stderr
    assert "basins" in r.stderr and (tmp_path / "run" / "basins.npz").is_file()
    r = cli("sample", "--policy", str(tmp_path / "run" / "best.pt"), "--target", "0.1", "0.22", "--n", "3", "--json")
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)
    assert len({json.dumps(f) for f in got["forces"]}) == 3  # three different demos, best first
    r = cli("train", "--data", str(small), "--model", "basin", "--lr-schedule", "nope", "-o", str(tmp_path / "bad"))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1


def test_make_basin_policy_in_small_ships_the_last_round_with_its_rates(tmp_path):
    from data import dataset as D
    from experiments import ship_basin
    from experiments.improve import ImproveConfig
    from policy.policy import load

    small = tmp_path / "six.h5"
    D.create(small, demos=D.read(D.DEFAULT_DATASET).demos[:6])
    out = tmp_path / "assets" / "basin.pt"
    argv = ["--data", str(small), "--work", str(tmp_path / "work"), "--out", str(out)]
    stages = (ImproveConfig(rounds=1, targets=2, verify=3, region="train", eval_n=0),
              ImproveConfig(rounds=1, targets=2, verify=2, region="train", eval_n=0, seed=1),
              ImproveConfig(rounds=1, targets=2, verify=2, region="train", eval_n=0, seed=2, adopt=True))
    # then, as it clicks: an adopting stage, and one that learns its tries on the dataset that one grew
    clicks = (ImproveConfig(rounds=1, targets=2, verify=2, region="train", eval_n=0, seed=3, adopt=True),
              ImproveConfig(rounds=1, targets=2, verify=2, region="train", eval_n=0, seed=4))
    ship_basin.main(argv, stages, {"band": (2, "train", 1)}, clicks)
    rec = json.loads(out.with_suffix(".json").read_text())
    assert rec["recipe"]["model"] == "basin" and rec["trained_on"] == "six.h5"
    assert rec["measured"]["band"]["n"] == 2
    third = json.loads((tmp_path / "work" / "improve3" / "round_0" / "kept.json").read_text())
    missed = 2 - third["open_loop_grasped"]  # the adopting stage plays the second candidate only there
    fourth = json.loads((tmp_path / "work" / "improve4" / "round_0" / "kept.json").read_text())
    missed4 = 2 - fourth["open_loop_grasped"]
    assert [(r["stage"], r["rollouts"]) for r in rec["improve"]] == [(1, 6), (2, 4), (3, 2 + missed), (4, 2 + missed4),
                                                                     (5, 4)]
    assert len(rec["recipe"]["click_stages"]) == 2
    assert load(tmp_path / "work" / "improve3" / "round_0" / "train" / "last.pt").fallback is not None  # flow first
    for k in (4, 5):  # the click stages search as the policy clicks
        assert load(tmp_path / "work" / f"improve{k}" / "round_0" / "train" / "last.pt").model_config["flow_from"] == 12
    summaries = [json.loads((tmp_path / "work" / f"improve{k}" / "improve.json").read_text()) for k in (3, 4, 5)]
    assert [x["start_data"] for x in summaries] == ["six.h5", "six.h5", "demos.h5"]  # the fifth: the fourth's data
    pol = load(out)
    # each stage went on from the last: every try learnt (a click's 2 candidates are demos, none a draw)
    assert pol.kind == "basin" and pol.meta["basin_tries"] == 10 + 2 + missed + 2 + missed4 + 4
    assert pol.fallback is not None and pol.fallback.kind == "flow" and rec["recipe"]["flow"] == "default.pt"
    # it searched with the flow past its 16 best demos; shipped, a click's draws start earlier
    searched = load(tmp_path / "work" / "improve3" / "round_0" / "train" / "last.pt")
    assert BasinConfig.from_dict(searched.model_config).flow_from == 16
    assert pol.model_config["flow_from"] == rec["recipe"]["flow_from"] == ship_basin.CLICK_FLOW_FROM < 16
    last = load(tmp_path / "work" / "improve5" / "round_0" / "train" / "last.pt")
    np.testing.assert_array_equal(pol.memory[1], last.memory[1])  # the last stage's demos, as it clicks
    cache = tmp_path / "work" / "base" / "basins.npz"
    mtime = cache.stat().st_mtime_ns
    ship_basin.main(argv, stages, {"band": (2, "train", 1)}, clicks)  # resumed: every phase read back
    assert cache.stat().st_mtime_ns == mtime  # no basin measured again
    assert load(out).basins[1].tobytes() == pol.basins[1].tobytes()


def test_preset_check_with_the_default_basin_in_use_grows_it_by_the_training_demos_it_lacks(tmp_path):
    import subprocess
    import sys

    from data import dataset as D
    from policy.basin_grow import missing
    from policy.policy import load

    shipped = load("policy/assets/basin.pt")
    # It holds every training demo of the shipped 30 (its 3 held-out demos stay out, as in a fresh run).
    assert missing(shipped, D.DEFAULT_DATASET) == 0
    r = subprocess.run([sys.executable, "-m", "app.cli", "preset-check", "--new-demos", "0",
                        "--n-band", "1", "--n-rval", "1", "--best-of", "1", "-o", str(tmp_path / "pc"), "--json"],
                       check=False, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    rec = json.loads((tmp_path / "pc" / "preset_check.json").read_text())
    assert rec["in_use"] == "default" and rec["reference"]["id"] == "default" and rec["demos_measured"] == 0
    assert rec["estimated_train_s"] is None and not rec["rollouts"]  # nothing to measure: no rollout, no training
    (last,) = (tmp_path / "pc").rglob("last.pt")  # the quick preset's run: the job's only checkpoint folder
    grown = load(last)
    assert grown.kind == "basin" and grown.meta["added_demos"] == 0 and grown.fallback is not None  # its flow kept
    assert grown.model_config == shipped.model_config  # and where its draws start (a sampling setting)
    np.testing.assert_array_equal(grown.memory[1], shipped.memory[1])
    np.testing.assert_array_equal(grown.basins[1], shipped.basins[1])  # what it learnt is kept
    assert "No training" in (tmp_path / "pc" / "preset_check.md").read_text()


def test_basin_agreement_counts_pairs_of_one_demos_replays_by_their_distance(tmp_path, capsys):
    from experiments import basin_agreement as A
    from policy.policy import load

    offs = np.array([[0.0, 0.0], [0.0005, 0.0], [0.004, 0.0], [0.0, 0.0]])  # (P, 2) [m]; the last unmeasured
    outs = np.array([1.0, 1.0, 0.0, np.nan])
    both, one = A.pair_counts(offs, outs, np.array([0.0, 0.001, 0.005]))
    assert both.tolist() == [1, 0] and one.tolist() == [0, 2]  # 0.5 mm: both grasp; 3.5 and 4 mm: one does
    assert A.main(["--policy", "policy/assets/basin.pt", "-o", str(tmp_path)]) == 0
    rec = json.loads((tmp_path / "basin_agreement.json").read_text())
    assert rec["record"]["kind"] == "basin_agreement"
    assert rec["demos"] * 2 == len(load("policy/assets/basin.pt").memory[0])  # its demos, not their mirror rows
    near = rec["rows"][0]
    assert near["from_mm"] == 0 and near["other_grasps"] == 2 * near["pairs_both"] / (2 * near["pairs_both"]
                                                                                       + near["pairs_one"])
    assert A.main(["--policy", "policy/assets/default.pt", "-o", str(tmp_path / "flow")]) == 2
    assert "basin policy" in capsys.readouterr().err


def _each_new_demo_is_the_first_of_its_grasps_that_replays(kept: list, new: list, policy) -> None:
    """A kept target's grasps come best first (its ``alternates`` after it), all verified and distinct;
    its demo, if it has one, is the first of them whose stored form grasps."""
    from experiments.recording import _replayed
    from policy.verify import grasp_rank
    from sim.env import Env
    from sim.metrics import GraspResult

    env, by_target = Env(policy.sim_config), {d.target: d for d in new}
    for g in kept:
        options = [g, *g["alternates"]]
        ranks = [grasp_rank(GraspResult(**o["result"])) for o in options]
        assert len(options) <= 3 and all(r[0] for r in ranks) and ranks == sorted(ranks, reverse=True)
        assert len({o["candidate"] for o in options}) == len(options)
        replays = [_replayed(env, {**o, "target": g["target"]}, policy.sim_config.f_max_n) for o in options]
        first = next((d for d in replays if d is not None), None)
        demo = by_target.get(tuple(g["target"]))
        assert (first is None) == (demo is None)
        if demo is not None:
            np.testing.assert_allclose(demo.forces, first.forces, atol=1e-6)  # the file holds float32


def test_an_adopting_round_keeps_the_grasps_found_where_the_open_loop_choice_missed_as_new_demos(tmp_path, six_basin):
    from data import dataset as D
    from data.demo import record_demo
    from experiments.improve import ImproveConfig, ImproveError, improve, round_targets
    from policy.policy import load
    from sim import SimConfig

    tr = _basin_policy(tmp_path, six_basin)
    basin, flow = load(tmp_path / "run" / "best.pt"), load("policy/assets/default.pt")
    basin.with_flow(flow).save(tmp_path / "two.pt")  # candidates 16 and 17 are the flow's draws
    # Each missed target keeps its 3 best grasps: the first whose stored form replays becomes the demo.
    cfg = ImproveConfig(rounds=1, targets=4, verify=18, region="train", eval_n=0, adopt=True, seed=3, adopt_tries=3)
    phases: dict[str, tuple[int, int]] = {}
    s = improve(tmp_path / "two.pt", tmp_path / "six.h5", tmp_path / "imp", cfg, log=lambda _m: None,
                progress=lambda ph, done, total: phases.__setitem__(ph, (done, total)))
    row, kept = s["rounds"][0], json.loads((tmp_path / "imp" / "round_0" / "kept.json").read_text())
    done, total = phases["round 0: the adopted demos' basins"]  # its slowest phase reports progress too
    assert done == total == row["basin_rollouts"] > 0
    assert phases["round 0: recording the kept grasps"] == (row["kept"] + row["not_replayable"],) * 2
    missed = 4 - kept["open_loop_grasped"]
    assert row["rollouts"] == 4 + 17 * missed == len(kept["tries"]["hits"])  # the rest only where it missed
    assert 1 <= row["kept"] == len(kept["kept"]) <= missed and kept["grasped_targets"] == 4 - missed + row["kept"]
    firsts = {tuple(t) for t, h in zip(kept["tries"]["targets"][:4], kept["tries"]["hits"][:4], strict=True) if not h}
    assert {tuple(t) for t in kept["tries"]["targets"][:4]} == {tuple(t) for t in round_targets(cfg, 0)}
    ds = D.validate(tmp_path / "imp" / "round_0" / "demos.h5")
    new = [d for d in ds.demos if d.source == "policy"]
    assert len(new) == row["kept"] and {d.target for d in new} <= firsts  # only at the open-loop misses
    for d in new:
        assert record_demo(d.curve(SimConfig().f_max_n), d.duration_s, d.target)[1].enclosed
    assert any(g["alternates"] for g in kept["kept"])  # seeded: a missed target that 2 candidates grasp
    _each_new_demo_is_the_first_of_its_grasps_that_replays(kept["kept"], new, basin)
    grown = load(tmp_path / "imp" / row["policy"])
    m = tr.n_train
    n_add = grown.meta["added_demos"]  # the new demos (and a demo the random held-out tenth no longer holds out)
    assert len(grown.memory[0]) == 2 * (m + n_add) and n_add >= len(new) and grown.fallback is not None
    assert grown.meta["basin_tries"] > 0  # the tries are kept too
    rows = {tuple(t): j for j, t in enumerate(grown.memory[0][m : m + n_add], start=m)}
    assert all(grown.basins[1][rows[d.target]][0] == 1.0 for d in new)  # each new demo grasps at its own target
    with pytest.raises(ImproveError, match="adopt grows a basin policy"):
        improve("policy/assets/default.pt", tmp_path / "six.h5", tmp_path / "no", cfg, log=lambda _m: None)
    with pytest.raises(ImproveError, match="verify >= 2"):
        ImproveConfig(verify=1, keep=1, adopt=True)
    with pytest.raises(ImproveError, match="it needs adopt"):
        ImproveConfig(adopt_tries=2)
