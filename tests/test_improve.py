"""Learning from the policy's own verified grasps: one tiny round through the library and the CLI,
its demos, a resume after a kill, and bad input."""

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from data import dataset
from data.demo import record_demo
from experiments.improve import ImproveConfig, ImproveError, improve, round_targets
from policy.policy import load
from sim import SimConfig

SHIPPED = dataset.DEFAULT_DATASET


def _sha(p) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def _cli(*argv, **kw):
    return subprocess.Popen([sys.executable, "-m", "app.cli", "improve", *argv], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


@pytest.fixture(scope="module")
def one_round(tmp_path_factory):
    """One round of the shipped policy at 3 band targets, 4 candidates each, 2 fine-tune steps."""
    from app.cli_args import policy_arg

    out = tmp_path_factory.mktemp("improve")
    before = _sha(SHIPPED)
    cfg = ImproveConfig(rounds=1, targets=3, verify=4, region="train", iters=2, eval_n=2, curve=True)
    s = improve(policy_arg("flow"), SHIPPED, out, cfg, log=lambda _m: None)
    assert _sha(SHIPPED) == before  # the input dataset is never written
    return out, s


def test_a_round_keeps_verified_grasps_as_policy_demos_that_replay_to_their_verdict(one_round):
    out, s = one_round
    row = s["rounds"][0]
    ds = dataset.validate(out / "round_0" / "demos.h5")
    new = [d for d in ds.demos if d.source == "policy"]
    assert row["kept"] == len(new) >= 1 and len(ds) == 30 + len(new) and row["rollouts"] == 12
    targets = {tuple(t) for t in round_targets(ImproveConfig(rounds=1, targets=3, verify=4, region="train"), 0)}
    for d in new:
        assert d.provenance == {"improve_round": 0, "parent": "default.pt"} and d.success
        assert d.target in targets
        replay, res = record_demo(d.curve(SimConfig().f_max_n), d.duration_s, d.target, source="policy")
        assert res.enclosed  # recorded as a saved demo is, it grasps again
        np.testing.assert_allclose(replay.forces, d.forces, atol=0.02)  # I refitted to 50 Hz samples: mN apart
    pol = load(out / row["policy"])
    assert pol.meta["step"] == 2 and row["one_sample"]["n"] == 2
    # The curve starts at the starting policy, measured on the same targets, and is drawn.
    assert s["start_one_sample"]["n"] == 2 and (out / "start_eval.json").is_file()
    from experiments.improve_report import markdown, plot

    assert plot({"one round": s}, out / "curve.png").read_bytes()[:4] == b"\x89PNG"
    assert markdown(s).splitlines()[2].startswith("| start (default.pt) |") and len(markdown(s).splitlines()) == 4
    # --curve: the other evaluation seed and the band, at the start and after the round.
    for c in (s["start_curve"], row["curve"]):
        assert c["other_seed"]["seed"] == 1 and c["other_seed"]["n"] == 2 and c["band"]["n"] == 2
    assert "the same, seed 1" in markdown(s).splitlines()[0] and markdown(s).count("|") == 4 * 9
    assert json.loads((out / "improve.json").read_text())["rounds"][0]["kept"] == row["kept"]


def test_the_cli_resumes_a_killed_round_without_adding_its_grasps_twice(tmp_path):
    out = tmp_path / "run"
    args = ["--policy", "flow", "--rounds", "1", "--targets", "3", "--verify", "4", "--region", "train",
            "--iters", "400", "--eval-n", "0", "-o", str(out)]
    p = _cli(*args, start_new_session=True)
    deadline = time.monotonic() + 240
    while not (out / "round_0" / "train").is_dir() and time.monotonic() < deadline:
        time.sleep(0.1)
    time.sleep(1.0)
    os.killpg(p.pid, signal.SIGKILL)  # mid-training (400 steps): kept.json and demos.h5 are there, no policy yet
    p.wait()
    kept = json.loads((out / "round_0" / "kept.json").read_text())
    assert not (out / "improve.json").exists() and (out / "round_0" / "demos.h5").is_file()
    args[args.index("400")] = "4"  # the rest of the run, on a budget already passed: it only finishes
    done = _cli(*args, "--json")
    stdout, stderr = done.communicate(timeout=300)
    assert done.returncode == 0, stderr
    s = json.loads(stdout.strip().splitlines()[-1])
    row = s["rounds"][0]
    assert row["kept"] + row["not_replayable"] == len(kept["kept"])
    assert len(dataset.read(out / "round_0" / "demos.h5")) == 30 + row["kept"]


@pytest.mark.parametrize("argv, says", [
    (["--policy", "nope.pt"], "no such checkpoint"),
    (["--policy", "flow", "--targets", "0"], "--targets"),
    (["--policy", "flow", "--verify", "4", "--keep", "5"], "keep (5) cannot exceed verify (4)"),
    (["--policy", "flow", "--robust", "--basin", "-1"], "--basin"),
    (["--policy", "flow", "--confirm-seed", "1"], "--confirm-seed"),
    (["--policy", "flow", "--adopt"], "adopt grows a basin policy's memory"),
    (["--policy", "default", "--adopt", "--verify", "1"], "verify >= 2"),
    (["--policy", "default", "--adopt-tries", "4"], "it needs adopt"),
    (["--policy", "flow", "--flow", "flow"], "--flow goes beside a basin policy"),
    (["--policy", "default", "--flow", "default"], "--flow names a flow policy"),
    (["--policy", "default", "--flow", "nope.pt"], "no such checkpoint"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, argv, says):
    p = _cli(*argv, "-o", str(tmp_path / "o"))
    _, err = p.communicate(timeout=120)
    assert p.returncode == 2 and says in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o" / "round_0").exists()


def test_a_flow_given_to_improve_replaces_the_basin_policys_own_and_is_made_once(tmp_path):
    import torch

    from experiments.ship_basin import flow_beside

    flow = tmp_path / "other.pt"
    other = load("policy/assets/default.pt")
    assert other.net is not None
    with torch.no_grad():
        next(other.net.parameters()).add_(1.0)  # a flow that differs from the one the default carries
    other.save(flow)
    start = flow_beside(Path("policy/assets/basin.pt"), flow, tmp_path / "start")
    got = load(start)
    assert got.kind == "basin" and got.fallback is not None and got.fallback.net is not None
    assert got.memory is not None and len(got.memory[0]) == len(load("policy/assets/basin.pt").memory[0])
    for mine, theirs in zip(got.fallback.net.parameters(), other.net.parameters(), strict=True):
        assert torch.equal(mine, theirs)
    made = start.stat().st_mtime_ns
    assert flow_beside(Path("policy/assets/basin.pt"), flow, tmp_path / "start") == start  # a resumed run finds it
    assert start.stat().st_mtime_ns == made


def test_an_output_that_cannot_be_written_is_refused(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    p = _cli("--policy", "flow", "-o", str(blocker / "out"))
    _, err = p.communicate(timeout=120)
    assert p.returncode == 2 and "cannot write there" in err and len(err.strip().splitlines()) == 1


def test_settings_out_of_range_are_refused():
    with pytest.raises(ImproveError, match="targets must be an integer"):
        ImproveConfig(targets=0)
    with pytest.raises(ImproveError, match="unknown region"):
        ImproveConfig(region="moon")
    with pytest.raises(ImproveError, match="0 and 1 are the evaluation seeds"):
        ImproveConfig(confirm_seed=0)


def test_a_finished_run_resumed_with_a_confirmation_seed_measures_only_that(one_round, tmp_path):
    """--confirm-seed on a finished run: the start and every round measured once more, at seed-2
    targets, and nothing else run again; the confirmation compares target by target like the rest."""
    from app.cli_args import policy_arg
    from experiments import improve_compare
    from experiments.improve_report import markdown

    out, s = one_round
    before = {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in out.rglob("*") if p.is_file()}
    cfg = ImproveConfig(rounds=1, targets=3, verify=4, region="train", iters=2, eval_n=2, curve=True, confirm_seed=2)
    again = improve(policy_arg("flow"), SHIPPED, out, cfg, log=lambda _m: None)
    new = sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file() and p not in before)
    assert new == ["round_0/eval_seed2.json", "start_eval_seed2.json"]
    # nothing ran again: every file as it was (the trainer, finding its run finished, writes the
    # same config.json again), but the summary
    assert [p.name for p, (_, b) in before.items() if p.read_bytes() != b] == ["improve.json"]
    assert sorted(p.name for p, (t, _) in before.items() if p.stat().st_mtime_ns != t) == ["config.json", "improve.json"]
    for c, was in ((again["start_curve"], s["start_curve"]), (again["rounds"][0]["curve"], s["rounds"][0]["curve"])):
        assert c["confirm"]["seed"] == 2 and c["confirm"]["n"] == 2
        assert c["other_seed"] == was["other_seed"] and c["band"] == was["band"]
    assert "seed 2 (confirmation)" in markdown(again).splitlines()[0]
    rec = tmp_path / "cmp.json"
    assert improve_compare.main(["--ref", f"s={out}:start/seed2", f"r={out}:0/seed2", "-o", str(rec)]) == 0
    assert json.loads(rec.read_text())["comparisons"][0]["rate"]["n"] == 2
    # spiroflow eval's record, named by its path, compares with the round's own measurement of the
    # same policy at the same targets, and agrees target by target
    from app import cli

    pol = out / again["rounds"][0]["policy"]
    assert cli.main(["eval", "--policy", str(pol), "--n", "2", "--seed", "2", "-o", str(tmp_path / "ev")]) == 0
    assert improve_compare.main(["--pair", f"e={tmp_path / 'ev' / 'eval.json'}", f"r={out}:0/seed2", "-o", str(rec)]) == 0
    row = json.loads(rec.read_text())["comparisons"][0]
    assert row["rate"] == row["ref_rate"] and row["won"] == row["lost"] == 0
