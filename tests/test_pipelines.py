"""The research pipelines as library functions and subcommands: resumable steps, records, bad input."""

import json
from pathlib import Path

import pytest

from app import cli
from data import dataset
from experiments import records
from experiments.steps import Steps


def test_a_step_runs_once_and_its_result_survives_the_process(tmp_path):
    calls = []

    def work(x):
        calls.append(x)
        return {"x": x, "twice": 2 * x}

    assert Steps(tmp_path).run("double_3", work, 3) == {"x": 3, "twice": 6}
    again = Steps(tmp_path, log=lambda _m: None)  # a new run of the pipeline: the step is not repeated
    assert again.done("double_3") and again.run("double_3", work, 99) == {"x": 3, "twice": 6}
    assert calls == [3] and not list((tmp_path / "steps").glob("*.partial"))
    again.forget("double_3")
    assert again.run("double_3", work, 4)["twice"] == 8 and calls == [3, 4]
    with pytest.raises(ValueError, match="step name"):
        again.run("../escape", work, 1)


def test_a_step_that_fails_leaves_nothing_behind(tmp_path):
    def boom():
        raise RuntimeError("killed")

    with pytest.raises(RuntimeError):
        Steps(tmp_path).run("boom", boom)
    assert not Steps(tmp_path).done("boom") and not list((tmp_path / "steps").iterdir())


def test_grow_runs_through_the_cli_resumes_and_writes_a_record(tmp_path, capsys):
    out = tmp_path / "grow"
    argv = ["grow", "--rounds", "0", "--iters", "2", "--n-eval", "2", "--n-verify-eval", "1", "--verify", "2",
            "-o", str(out), "--json"]
    assert cli.main(argv) == 0
    rec = records.load(out / "grow.json")
    assert rec["record"]["kind"] == "grow" and rec["record"]["inputs"][0]["file"] == "default_demos.h5"
    row = rec["rows"][0]
    assert row["demos"] == 30 and row["training"]["step"] == 2 and row["open_loop"]["n"] == 2
    assert row["verify2"]["n"] == 1
    capsys.readouterr()
    (out / "steps" / "eval_30_verify2.json").unlink()  # as if killed before the last step finished
    mtime = (out / "train30" / "last.pt").stat().st_mtime_ns
    assert cli.main(argv) == 0
    again = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert again["rows"][0]["open_loop"] == row["open_loop"] and again["rows"][0]["verify2"]["n"] == 1
    assert (out / "train30" / "last.pt").stat().st_mtime_ns == mtime  # training was not repeated


def test_verify_rates_gives_every_n_from_one_draw_and_tops_it_up(tmp_path):
    out = tmp_path / "vr"
    assert cli.main(["verify-rates", "--policy", "flow", "--n-rval", "2", "--n-band", "1", "--max-n", "8",
                     "-o", str(out), "--json"]) == 0
    rec = records.load(out / "verify_rates.json")
    rates = rec["rates"]["all"]
    assert [rates[k]["n"] for k in ("1", "2", "4", "8")] == [2, 2, 2, 2]
    ups = [rates[k]["success_rate"] for k in ("1", "2", "4", "8")]
    assert ups == sorted(ups)  # the best of more candidates never grasps less often
    assert (out / "verify_rates.png").is_file() and rec["record"]["inputs"][0]["file"] == "default.pt"
    assert cli.main(["verify-rates", "--policy", "flow", "--n-rval", "2", "--n-band", "1", "--max-n", "16",
                     "--top-up-from", "8", "-o", str(out), "--json"]) == 0
    topped = records.load(out / "verify_rates.json")["rates"]["all"]
    assert topped["8"] == rates["8"]  # the first 8 candidates are the same draw
    assert any("of8plus8" in p.name for p in (out / "steps").iterdir())


def test_post_behind_replays_demos_with_the_post(tmp_path):
    src = dataset.read(dataset.DEFAULT_DATASET)
    small = tmp_path / "three.h5"
    dataset.append(small, src.demos[:3], src.cfg)
    out = tmp_path / "pb"
    assert cli.main(["post-behind", "--data", str(small), "--gaps-mm", "20", "-o", str(out), "--json"]) == 0
    rec = records.load(out / "post_behind.json")
    row = rec["rows"][0]
    assert row["n"] == 3 and 0 <= row["post 20 mm"] <= row["n"] and 0 <= row["post_first"] <= 3
    assert rec["record"]["inputs"][0]["file"] == "three.h5"


@pytest.mark.parametrize("argv, words", [
    (["verify-rates", "--max-n", "7"], "--max-n"),
    (["verify-rates", "--max-n", "8", "--top-up-from", "8"], "top_up_from 8 must be"),
    (["verify-rates", "--max-n", "16", "--top-up-from", "8"], "ranked, not drawn"),  # the default is a basin replay
    (["grow", "--rounds", "9"], "--rounds"),
    (["behind-base", "--coverage", "nowhere.json"], "nowhere.json"),
    (["hand-model", "--data", "nowhere.h5"], "nowhere.h5"),
    (["hand-model", "--speed", "3"], "--speed"),
])
def test_pipelines_refuse_bad_input_in_one_line(tmp_path, capsys, argv, words):
    assert cli.main([*argv, "-o", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err


def test_a_checkpoint_from_another_machine_finds_its_shipped_dataset_by_name(tmp_path):
    from experiments.plans import own_dataset
    from policy.policy import load

    shipped = dataset.DEFAULT_DATASET.parent.parent.parent / "policy" / "assets" / "default.pt"
    pol = load(shipped)
    # The shipped weights name the data they were trained on in their record, and it is shipped too.
    assert own_dataset(pol, shipped) == dataset.DEFAULT_DATASET.parent / "improved_demos.h5"
    # ...and the studies' nearest-demo baseline replays it.
    from experiments.plans import nearest_baseline

    assert Path(nearest_baseline(pol, None, shipped)[1]).name == "improved_demos.h5"
    pol.meta["dataset"] = "/elsewhere/checkout/data/assets/grown_demos.h5"  # as written on the machine that trained it
    assert own_dataset(pol) == dataset.DEFAULT_DATASET.parent / "grown_demos.h5"
    pol.meta["dataset"] = "/elsewhere/mine.h5"
    assert own_dataset(pol) is None
    # A record's name is only ever looked up among the shipped datasets, never followed as a path.
    (tmp_path / "p.json").write_text('{"trained_on": "../../../etc/default_demos.h5"}')
    assert own_dataset(pol, tmp_path / "p.pt") == dataset.DEFAULT_DATASET
    (tmp_path / "p.json").write_text('{"trained_on": "nowhere.h5"}')
    assert own_dataset(pol, tmp_path / "p.pt") is None
