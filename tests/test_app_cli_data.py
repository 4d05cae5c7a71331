"""The data subcommands of the CLI: dataset info/validate/export-csv/merge/delete, demos generate, coverage."""

import json
import subprocess
import sys

import h5py
import numpy as np
import pytest

from app import cli
from data import dataset as D
from data.demo import record_demo
from sim import RampSchedule, SimConfig
from tests.hostile import craft


@pytest.fixture(scope="module")
def h5(tmp_path_factory):
    s = RampSchedule.of([(0.5, 2.0, 1.0)])
    demos = [record_demo(s, s.duration, t)[0] for t in [(-0.144, 0.317), (0.2, 0.25)]]
    p = tmp_path_factory.mktemp("ds") / "two.h5"
    D.create(p, demos=demos)
    return p


def _json(capsys) -> dict:
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def _run(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "app.cli", *argv], capture_output=True, text=True, timeout=300, check=False)


def test_default_dataset_info_json(capsys):
    assert cli.main(["dataset", "info", "--json"]) == 0
    info = _json(capsys)
    assert info["default"] is True and info["num_demos"] == 30 and len(info["targets"]) == 30
    assert 0 < info["training_region_share"] < 0.08
    assert info["demos_in_training_region"] == 30 and info["success_rate"] == 1.0
    assert info["masks"]["train"] + info["masks"]["valid"] == 30 and info["masks"]["valid"] >= 1
    assert all(d["source"] == "expert" for d in info["demos"])


def test_info_table_for_a_person(h5, capsys):
    assert cli.main(["dataset", "info", str(h5)]) == 0
    out = capsys.readouterr().out
    assert "demos: 2" in out and "demo_1" in out and "0.2000" in out and "% of R_val" in out


def test_validate_export_merge_delete(h5, tmp_path, capsys):
    assert cli.main(["dataset", "validate", str(h5), "--json"]) == 0
    assert _json(capsys) == {"path": str(h5), "valid": True, "num_demos": 2}
    assert cli.main(["dataset", "export-csv", str(h5), "-o", str(tmp_path / "csv"), "--json"]) == 0
    assert len(_json(capsys)["files"]) == 3
    merged = tmp_path / "m.h5"
    assert cli.main(["dataset", "merge", str(h5), str(h5), "-o", str(merged), "--json"]) == 0
    assert _json(capsys)["num_demos"] == 4
    assert cli.main(["dataset", "delete", str(merged), "demo_0", "demo_3", "--json"]) == 0
    assert _json(capsys)["num_demos"] == 2 and D.read(merged).names == ["demo_1", "demo_2"]


@pytest.mark.parametrize(
    "argv, words",
    [
        (["dataset", "validate", "/nonexistent.h5"], "no such dataset file"),
        (["dataset", "info", "/etc/hostname"], "not an HDF5 file"),
        (["dataset", "delete", "{h5}", "demo_9"], "no such demo demo_9"),
        (["dataset", "merge", "{h5}", "-o", "{h5}"], "must be new"),
        (["dataset", "nope"], "invalid choice"),
        (["demos", "generate", "--region", "green", "-o", "x.h5"], "invalid choice"),
        (["demos", "generate", "--n", "0", "-o", "{tmp}/x.h5"], "--n: must be in 1.."),
        (["coverage", "--population", "1", "-o", "{tmp}/c"], "--population: must be in 2.."),
    ],
)
def test_bad_input_is_one_line_exit_2(h5, tmp_path, argv, words):
    argv = [a.format(h5=h5, tmp=tmp_path) for a in argv]
    proc = _run(*argv)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and words in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr


def test_validate_names_the_bad_demo(h5, tmp_path):
    bad = tmp_path / "bad.h5"
    bad.write_bytes(h5.read_bytes())
    with h5py.File(bad, "a") as f:
        f["data/demo_1"].attrs["target"] = [0.0, 0.0]
    proc = _run("dataset", "validate", str(bad))
    assert proc.returncode == 2 and "demo_1 attribute target" in proc.stderr


def test_validate_refuses_an_external_link_in_one_line(tmp_path):
    member = craft(D.DEFAULT_DATASET, tmp_path / "linked.h5", "external link")
    proc = _run("dataset", "validate", str(tmp_path / "linked.h5"))
    assert proc.returncode == 2 and member in proc.stderr and "external link" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def _generate(out, n: int, *extra: str) -> D.Dataset:
    assert cli.main(["demos", "generate", "--n", str(n), "--seed", "0", "-o", str(out), "--json", *extra]) == 0
    return D.read(out)


def test_demos_generate_is_deterministic_and_in_region(tmp_path, capsys):
    # The default robust scoring with half the CEM budget: the same code path, in half the time.
    a = _generate(tmp_path / "a.h5", 1, "--iters", "2")
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    b = _generate(tmp_path / "b.h5", 1, "--iters", "2")
    from data.region import TRAINING_BAND

    assert res["num_demos"] == 1 and len(a) == len(b) == 1
    for x, y in zip(a.demos, b.demos, strict=True):
        assert x.source == "expert" and x.success and TRAINING_BAND.contains(*x.target)
        assert x.target == y.target
        np.testing.assert_array_equal(x.forces, y.forces)
        np.testing.assert_array_equal(x.states, y.states)
    assert a.masks["train"] == ("demo_0",)


@pytest.mark.slow
def test_demos_generate_reproduces_the_shipped_dataset(tmp_path):
    """The README's command regenerates the shipped default dataset (about 70 min): exactly on the CPU
    kind that made it (the golden reference's), elsewhere the same draw of targets for nearly every
    demo (a search that rounds differently may skip or keep another target) and all of them grasps."""
    from tests.golden import machine
    from tests.test_golden import MAX_FLIP_SHARE, REF

    made = _generate(tmp_path / "demos.h5", 30, "--tighten")
    shipped = D.read(D.DEFAULT_DATASET)
    if machine() != REF["machine"]:
        same = len({d.target for d in made.demos} & {d.target for d in shipped.demos})
        assert len(made) == len(shipped) and same >= (1 - MAX_FLIP_SHARE) * len(shipped)
        assert all(d.success for d in made.demos)
        return
    assert made.names == shipped.names and made.masks == shipped.masks
    for x, y in zip(made.demos, shipped.demos, strict=True):
        assert x.target == y.target and x.duration_s == y.duration_s
        np.testing.assert_array_equal(x.forces, y.forces)
        np.testing.assert_array_equal(x.states, y.states)


def test_coverage_small(tmp_path, capsys):
    out = tmp_path / "cov"
    assert cli.main(["coverage", "--n", "3", "--seed", "0", "--iters", "1", "--population", "6", "-o", str(out), "--json"]) == 0
    s = _json(capsys)
    assert s["n"] == 3 and 0 <= s["ci95"][0] <= s["success_rate"] <= s["ci95"][1] <= 1
    trials = json.loads((out / "coverage.json").read_text())["trials"]
    assert len(trials) == 3 and sum(t["success"] for t in trials) / 3 == pytest.approx(s["success_rate"])
    assert (out / "coverage.png").read_bytes()[:4] == b"\x89PNG" and "training region" in (out / "coverage.md").read_text()
    # The expert's family: with the tightening phase by default (10 parameters), --no-tighten the 8.
    assert all(len(t["params"]) == 10 for t in trials)
    assert json.loads((out / "coverage.json").read_text())["expert_config"]["tighten"] is True
    assert cli.main(["coverage", "--n", "1", "--seed", "0", "--iters", "1", "--population", "6", "--no-tighten",
                     "-o", str(tmp_path / "plain"), "--json"]) == 0
    plain = json.loads((tmp_path / "plain" / "coverage.json").read_text())
    assert plain["expert_config"]["tighten"] is False and len(plain["trials"][0]["params"]) == 8


def test_physics_options_that_cannot_go_together_are_one_line_and_exit_2(tmp_path):
    proc = _run("coverage", "--n", "1", "--motor-tau", "0.2", "--tendon-friction", "0.4", "-o", str(tmp_path / "c"))
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    assert "motor_tau_s" in proc.stderr and not (tmp_path / "c").exists()
    proc = _run("demos", "generate", "--n", "1", "--mount", "plate", "-o", str(tmp_path / "d.h5"))
    assert proc.returncode == 2 and "--mount" in proc.stderr


def test_a_named_physics_is_applied_first_and_single_options_on_top():
    from app.cli_args import physics_cfg

    a = cli.build_parser().parse_args(["coverage", "--physics", "hardware-fit", "--mount", "block",
                                       "--stiffness-taper", "1", "-o", "x"])
    cfg = physics_cfg(a, SimConfig())
    assert (cfg.k_taper_exp, cfg.damping_ratio, cfg.mount) == (1.0, 0.13, "block")
    assert physics_cfg(cli.build_parser().parse_args(["coverage", "-o", "x"]), SimConfig()) == SimConfig()
