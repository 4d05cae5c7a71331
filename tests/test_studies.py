"""The robustness studies, the hardware export (CSV/JSON + ONNX), the report and the Ray backend."""

import csv
import json
import os
import secrets
import shutil
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from app import cli
from data import dataset as D
from data.expert import ExpertConfig
from data.region import TRAINING_BAND
from experiments.conditions import METHODS, StudyConfig, obstacle_for, obstacle_touches_arm
from experiments.coverage import expert_coverage
from experiments.plans import nearest_baseline
from experiments.running import run_study
from policy.policy import load
from policy.train import TrainConfig, Trainer
from sim import ObjectSpec, SimConfig
from sim.config import Obstacle

N = 3  # targets per condition: small, the studies' defaults are 200


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("studies")


@pytest.fixture(scope="module")
def nearest_ckpt(work) -> Path:
    Trainer(D.DEFAULT_DATASET, TrainConfig(model="nearest"), work / "nearest").run()
    return work / "nearest" / "best.pt"


@pytest.fixture(scope="module")
def flow_ckpt(work) -> Path:
    cfg = TrainConfig(model="light", patch=8, iters=10, batch=16, val_every=10, lr=1e-3)
    Trainer(D.DEFAULT_DATASET, cfg, work / "flow").run()
    return work / "flow" / "best.pt"


@pytest.fixture(scope="module")
def expert_file(work) -> Path:
    """The expert's plans for the N study targets of the training region (a small search budget)."""
    ecfg = ExpertConfig(iterations=1, population=8, elites=2, restarts=0)
    expert_coverage(work / "expert", N, 0, expert_cfg=ecfg, region=TRAINING_BAND)
    return work / "expert" / "coverage.json"


def _study(name, ckpt, expert_file, out, *extra) -> dict:
    argv = ["study", name, "--policy", str(ckpt), "--n", str(N), "--expert", str(expert_file), "-o", str(out),
            "--json", *extra]
    assert cli.main(argv) == 0
    return json.loads((Path(out) / "study.json").read_text())


def _by_target(rows, method):
    return {tuple(r["target"]): r["success"] for r in rows if r["method"] == method and "success" in r}


def test_size_study_tables_match_the_trials_and_the_expert_file(nearest_ckpt, expert_file, work):
    r = _study("size", nearest_ckpt, expert_file, work / "size")
    assert [row["condition"] for row in r["rows"]] == ["20 mm", "30 mm", "40 mm", "50 mm", "60 mm"]
    for row in r["rows"]:
        for m in METHODS:
            recs = [t for t in r["trials"] if t["condition"] == row["condition"] and t["method"] == m]
            assert row[m]["n"] == len(recs) == N
            assert row[m]["successes"] == sum(t["success"] for t in recs)
    # At the nominal 30 mm the expert's plan is what the coverage run executed: the same verdicts.
    cov = {tuple(t["target"]): t["success"] for t in json.loads(expert_file.read_text())["trials"]}
    nominal = [t for t in r["trials"] if t["condition"] == "30 mm"]
    assert _by_target(nominal, "expert") == cov
    assert (work / "size" / "study.png").read_bytes()[:4] == b"\x89PNG"
    md = (work / "size" / "study.md").read_text()
    assert "| 60 mm |" in md and "expert (nominal plan)" in md and "rollouts in" in md


def test_nominal_conditions_agree_across_studies(nearest_ckpt, expert_file, work):
    """time scale 1 and friction 1× are the nominal task: the same per-trial verdicts as 30 mm."""
    size = json.loads((work / "size" / "study.json").read_text()) if (work / "size").exists() else \
        _study("size", nearest_ckpt, expert_file, work / "size")
    ts = _study("timescale", nearest_ckpt, expert_file, work / "timescale")
    fr = _study("friction", nearest_ckpt, expert_file, work / "friction")
    assert [row["value"] for row in ts["rows"]] == [0.2, 0.33, 0.5, 1.0, 1.5, 2.0]
    assert [row["value"] for row in fr["rows"]] == [0.5, 0.75, 1.0, 1.25, 1.5]
    for m in METHODS:
        ref = _by_target([t for t in size["trials"] if t["condition"] == "30 mm"], m)
        assert _by_target([t for t in ts["trials"] if t["condition"] == "1·T"], m) == ref
        assert _by_target([t for t in fr["trials"] if t["condition"].endswith("(1×)")], m) == ref
    # The executed duration follows the scale.
    fast = [t for t in ts["trials"] if t["condition"] == "0.2·T"]
    slow = [t for t in ts["trials"] if t["condition"] == "2·T"]
    assert all(np.isclose(b["duration_s"], 10 * a["duration_s"]) for a, b in zip(fast, slow, strict=True))


def test_shape_study_runs_every_prism(nearest_ckpt, expert_file, work):
    r = _study("shape", nearest_ckpt, expert_file, work / "shape")
    assert [row["condition"] for row in r["rows"]] == ["cylinder", "triangle", "square", "hexagon", "star"]
    assert all(t["stable"] for t in r["trials"])
    assert sum(row["policy"]["n"] for row in r["rows"]) == 5 * N


def test_obstacle_placement_and_arm_check():
    cfg = StudyConfig()
    obj = ObjectSpec()
    tgt = (-0.16, 0.265)
    gap, size = 0.02, cfg.obstacle_size_m
    off = obj.size_m / 2 + gap + size / 2
    behind = obstacle_for(tgt, "behind", gap, size, obj)
    left, right = obstacle_for(tgt, "left", gap, size, obj), obstacle_for(tgt, "right", gap, size, obj)
    assert obstacle_for(tgt, "none", gap, size, obj) is None
    for ob in (behind, left, right):
        assert np.hypot(ob.x_m - tgt[0], ob.z_m - tgt[1]) == pytest.approx(off)
    assert np.hypot(behind.x_m, behind.z_m) == pytest.approx(np.hypot(*tgt) + off)
    assert left.x_m < tgt[0] < right.x_m
    sim = SimConfig()
    assert obstacle_touches_arm(sim, Obstacle("cylinder", 0.0, 0.2, 0.03), tgt)  # on the straight arm
    assert not obstacle_touches_arm(sim, behind, tgt)


def test_obstacle_study_counts_skipped_targets(nearest_ckpt, expert_file, work):
    r = _study("obstacles", nearest_ckpt, expert_file, work / "obstacles")
    assert [row["condition"] for row in r["rows"]] == ["none"] + [
        f"{p}, {g} mm gap" for g in (20, 50) for p in ("behind", "left", "right")]
    for row in r["rows"]:
        recs = [t for t in r["trials"] if t["condition"] == row["condition"]]
        skipped = {tuple(t["target"]) for t in recs if "skipped" in t}
        assert row["skipped_targets"] == len(skipped)
        assert row["policy"]["n"] == N - len(skipped)
        assert all(t["obstacle"] is not None for t in recs if "skipped" not in t and row["condition"] != "none")


def test_distribution_study_is_seeded(flow_ckpt, work):
    pol = load(flow_ckpt)
    near, _ = nearest_baseline(pol)
    cfg = StudyConfig(dist_samples=6)
    a = run_study("distribution", pol, near, work / "dist_a", cfg, log=lambda _m: None)
    b = run_study("distribution", pol, near, work / "dist_b", cfg, log=lambda _m: None)
    row = a["rows"][0]
    assert row["policy"]["n"] == 6 == len(a["trials"])
    assert row["policy"]["successes"] == sum(t["success"] for t in a["trials"])
    assert len(a["band"]["left"]["mean"]) == 80 and a["force_std_n"] >= 0
    assert a["band"] == b["band"] and [t["success"] for t in a["trials"]] == [t["success"] for t in b["trials"]]
    assert (work / "dist_a" / "study.png").read_bytes()[:4] == b"\x89PNG"


def test_study_bad_input_is_one_line_exit_2(nearest_ckpt, expert_file, tmp_path, capsys):
    base = ["study", "size", "--policy", str(nearest_ckpt), "-o", str(tmp_path / "x")]
    assert cli.main([*base, "--n", "0"]) == 2
    assert cli.main([*base, "--expert", str(tmp_path / "missing.json")]) == 2
    # Plans for other targets are refused, not silently mixed.
    assert cli.main([*base, "--n", "5", "--expert", str(expert_file)]) == 2
    assert cli.main([*base, "--address", "127.0.0.1:1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 4 and all(line.startswith("spiroflow study: error:") for line in err)
    assert not (tmp_path / "x" / "study.json").exists()


def _read_csv(path: Path) -> tuple[list[str], np.ndarray]:
    with path.open() as f:
        rows = list(csv.reader(f))
    return rows[0], np.array(rows[1:], dtype=float)


def test_export_writes_motor_profiles(nearest_ckpt, tmp_path, capsys):
    pol = load(nearest_ckpt)
    demo = D.read(D.DEFAULT_DATASET).demos[0]
    out = tmp_path / "exp"
    argv = ["export", "--policy", str(nearest_ckpt), "--target", *map(str, demo.target), "--time-scale", "1.5",
            "--rate", "100", "-o", str(out), "--json"]
    assert cli.main(argv) == 0
    s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    head_f, f = _read_csv(out / "forces.csv")
    head_d, d = _read_csv(out / "displacement.csv")
    assert head_f == ["t", "F_left", "F_right"] and head_d == ["t", "dl_left", "dl_right"]
    np.testing.assert_allclose(np.diff(d[:, 0]), 0.01, atol=1e-9)
    T = pol.sample(np.array([demo.target])).durations[0]
    assert s["executed_s"] == pytest.approx(1.5 * T)
    assert d[-1, 0] == pytest.approx(1.5 * T + pol.sim_config.hold_s, abs=0.011)
    assert np.all(d[0, 1:] == 0) and np.all((f[:, 1:] >= 0) & (f[:, 1:] <= pol.sim_config.f_max_n))
    # The tendon pulled harder at the end is the one hauled in further (Δl more negative).
    hard = int(np.argmax(f[-1, 1:]))
    assert d[-1, 1 + hard] < d[-1, 2 - hard]
    full = json.loads((out / "export.json").read_text())
    assert np.asarray(full["knots"]["forces"]).shape == (80, 2)
    assert (out / "export.png").read_bytes()[:4] == b"\x89PNG"
    # Bad input: one line, exit 2, for a non-flow ONNX export, a target outside R_val and a bad scale.
    assert cli.main(["export", "--policy", str(nearest_ckpt), "--target", "-0.16", "0.265", "--onnx", "-o",
                     str(tmp_path / "o")]) == 2
    assert cli.main(["export", "--policy", str(nearest_ckpt), "--target", "0.5", "0.5", "-o", str(tmp_path / "o")]) == 2
    assert cli.main(["export", "--policy", str(nearest_ckpt), "--target", "-0.16", "0.265", "--time-scale", "0",
                     "-o", str(tmp_path / "o")]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 3


def test_onnx_export_parity_and_sampler(flow_ckpt, tmp_path, capsys):
    pytest.importorskip("onnxruntime")
    from experiments.export import OnnxSampler, sampler_parity

    out = tmp_path / "onnx"
    argv = ["export", "--policy", str(flow_ckpt), "--target", "-0.16", "0.265", "--steps", "4", "--onnx",
            "-o", str(out), "--json"]
    assert cli.main(argv) == 0
    s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert s["onnx"]["velocity_max_abs_err"] < 1e-4 and s["onnx"]["forces_max_abs_err_n"] < 1e-3
    pol = load(flow_ckpt)
    targets = TRAINING_BAND.sample(5, seed=1)
    par = sampler_parity(pol, out, targets, steps=30, seed=7)
    assert par["forces_max_abs_err_n"] < 1e-3 and par["durations_max_abs_err_s"] < 1e-4
    # The sampler needs only the export folder (not the checkpoint).
    moved = tmp_path / "robot"
    shutil.copytree(out, moved)
    forces, durations = OnnxSampler(moved).sample(targets, steps=4, seed=0)
    assert forces.shape == (5, 80, 2) and durations.shape == (5,)
    assert np.all((forces >= 0) & (forces <= pol.sim_config.f_max_n)) and np.all(durations > 0)


def test_report_gathers_every_study(nearest_ckpt, expert_file, work, tmp_path, capsys):
    if not (work / "size" / "study.json").exists():
        _study("size", nearest_ckpt, expert_file, work / "size")
    out = tmp_path / "report"
    assert cli.main(["report", str(work), "-o", str(out), "--json"]) == 0
    r = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    found = {x["study"] for x in r["results"]}
    assert "size" in found
    text = (out / "report.md").read_text()
    for name in found:
        assert f"Study `{name}`" in text
    imgs = [line.split("(")[1].rstrip(")") for line in text.splitlines() if line.startswith("![")]
    assert imgs and all((out / p).is_file() for p in imgs)
    html = (out / "report.html").read_text()
    assert "<table>" in html and "<img" in html
    assert cli.main(["report", str(tmp_path / "empty_missing"), "-o", str(tmp_path / "r2")]) == 2


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_ray_backend_gives_the_local_results(nearest_ckpt, expert_file, work, tmp_path):
    """A real Ray head started here; a study through --backend ray equals the local one, trial by trial."""
    if shutil.which("ray", path=str(Path(sys.executable).parent)) is None:
        if os.environ.get("CI"):
            pytest.fail("CI installs the ray extra; the ray CLI is missing")
        pytest.skip("ray is not installed (pip install 'spiroflow[ray]')")
    ray_cli = str(Path(sys.executable).parent / "ray")
    port = _free_port()
    # Ray's session sockets live under --temp-dir: keep the path short (AF_UNIX paths end at 107 bytes).
    tmp = Path(tempfile.mkdtemp(prefix="ray", dir="/tmp"))
    # The cluster's own token and an empty home: nothing left in the user's ~/.ray is used or written.
    (tmp / "home").mkdir()
    (tmp / "token").write_text(secrets.token_hex(32))
    base = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    env = {**base, "HOME": str(tmp / "home"), "RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN_PATH": str(tmp / "token"),
           "RAY_worker_niceness": "0"}  # Ray runs workers at niceness 15 by default; that starves a 2-core box
    start = [ray_cli, "start", "--head", f"--port={port}", "--num-cpus=2", "--include-dashboard=false",
             "--disable-usage-stats", "--node-ip-address=127.0.0.1", f"--temp-dir={tmp / 't'}"]
    p = subprocess.run(start, check=False, capture_output=True, text=True, timeout=180, env=env)
    assert p.returncode == 0, p.stderr[-2000:]
    try:
        # The child process connects to the head at its address, as on a cluster.
        argv = [sys.executable, "-m", "app.cli", "study", "friction", "--policy", str(nearest_ckpt), "--n", str(N),
                "--expert", str(expert_file), "--backend", "ray", "--address", f"127.0.0.1:{port}", "--json"]
        p = subprocess.run([*argv, "-o", str(tmp_path / "ray_friction")], check=False, capture_output=True,
                           text=True, timeout=600, env=env)
        assert p.returncode == 0, p.stderr[-2000:]
        # Without the token, or with a wrong one: one line and exit 2, not Ray's own failure.
        no_token = {k: v for k, v in env.items() if k != "RAY_AUTH_TOKEN_PATH"}
        for bad_env, words in ((no_token, "no auth token"), ({**env, "RAY_AUTH_TOKEN": "0" * 64}, "refused")):
            p = subprocess.run([*argv, "-o", str(tmp_path / "refused")], check=False, capture_output=True,
                               text=True, timeout=300, env=bad_env)
            assert p.returncode == 2, p.stderr[-2000:]
            lines = p.stderr.strip().splitlines()
            assert len(lines) == 1 and words in lines[0] and "RAY_AUTH_TOKEN" in lines[0], p.stderr[-2000:]
        assert not (tmp / "home" / ".ray" / "auth_token").exists()
        # improve's candidates run through Ray too, and keep the same grasps as the local threads.
        imp = [sys.executable, "-m", "app.cli", "improve", "--policy", "flow", "--rounds", "1", "--targets", "2",
               "--verify", "2", "--region", "train", "--iters", "1", "--eval-n", "0"]
        for name, extra in (("ray", ["--backend", "ray", "--address", f"127.0.0.1:{port}"]), ("local", [])):
            p = subprocess.run([*imp, *extra, "-o", str(tmp_path / f"improve_{name}")], check=False,
                               capture_output=True, text=True, timeout=600, env=env)
            assert p.returncode == 0, p.stderr[-2000:]
    finally:
        subprocess.run([ray_cli, "stop", "--force"], check=False, capture_output=True, timeout=120, env=env)
        shutil.rmtree(tmp, ignore_errors=True)
    remote = json.loads((tmp_path / "ray_friction" / "study.json").read_text())
    local_path = work / "friction" / "study.json"
    local = json.loads(local_path.read_text()) if local_path.exists() else \
        _study("friction", nearest_ckpt, expert_file, work / "friction")
    kept = [json.loads((tmp_path / f"improve_{n}" / "round_0" / "kept.json").read_text()) for n in ("ray", "local")]
    for k in kept:
        k.pop("wall_s")
    assert kept[0] == kept[1] and kept[0]["rollouts"] == 4
    assert remote["config"]["backend"] == "ray"
    assert remote["trials"] == local["trials"]
    assert [row[m] for row in remote["rows"] for m in METHODS] == [row[m] for row in local["rows"] for m in METHODS]
