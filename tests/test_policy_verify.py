"""Grasps verified in simulation (best of N) and datasets grown where a policy fails."""

import hashlib
import json
import subprocess
import sys
from dataclasses import replace

import h5py
import numpy as np
import pytest

from data import dataset as D
from data.expert import ExpertConfig
from data.generate import GenerateError, extend_demos, spread_order
from policy.evaluate import evaluate
from policy.policy import PolicyError, Samples
from policy.verify import best_index, grasp_rank, verify
from sim import Env
from sim.metrics import GraspResult
from tests import golden as G

BAND_TARGET = (-0.144, 0.317)
TINY_EXPERT = ExpertConfig(iterations=1, population=8, seed=0, stop_when_caged=False, restarts=0)


@pytest.fixture(scope="module")
def nearest(tmp_path_factory):
    return G.nearest_policy(tmp_path_factory.mktemp("nearest"))


def _result(**kw) -> GraspResult:
    base = dict(enclosed=False, caged=False, links_in_contact=0, coverage_deg=0.0, winding_deg=0.0,
                min_distance_m=0.1, max_slip_m=None, stable=True)
    return GraspResult(**{**base, **kw})


def test_rank_puts_enclosed_first_then_links_then_coverage():
    rs = [_result(links_in_contact=9, coverage_deg=300.0), _result(enclosed=True, links_in_contact=3),
          _result(enclosed=True, links_in_contact=5, coverage_deg=10.0),
          _result(enclosed=True, links_in_contact=5, coverage_deg=20.0)]
    assert best_index(rs) == 3
    assert grasp_rank(rs[1]) > grasp_rank(rs[0])
    assert best_index([_result(), _result()]) == 0  # the first of equals


def test_verify_picks_the_grasping_candidate_and_matches_env(nearest):
    """Two candidates at one target: nothing (zero forces) and the nearest demo's sequence; the
    batch must choose the demo, and each candidate's verdict must equal a plain Env run."""
    demo = nearest.sample(np.array([BAND_TARGET]))
    cand = Samples(np.stack([np.zeros_like(demo.forces[0]), demo.forces[0]]),
                   np.array([demo.durations[0], demo.durations[0]]), 0, 0)
    v = verify(nearest, np.array([BAND_TARGET]), 2, samples=cand)
    env = Env(nearest.sim_config)
    one_by_one = []
    for i in range(2):
        env.reset(target=BAND_TARGET)
        one_by_one.append(env.execute(cand.curve(i, nearest.f_max_n), float(cand.durations[i]), check_cage=False))
    assert v.candidates[0] == one_by_one
    assert one_by_one[1].enclosed and not one_by_one[0].enclosed
    assert v.chosen.tolist() == [1] and v.grasped.tolist() == [1] and v.results[0] == one_by_one[1]
    np.testing.assert_array_equal(v.samples.forces[0], demo.forces[0])


def test_verify_refuses_a_bad_count(nearest):
    for bad in (0, 101, 2.5, True):
        with pytest.raises(PolicyError, match="verify must be an integer in 1..100"):
            verify(nearest, np.array([BAND_TARGET]), bad)


def test_evaluate_with_verify_one_is_the_single_sample_protocol(nearest):
    plain = evaluate(nearest, 6, seed=3)
    again = evaluate(nearest, 6, seed=3, verify_n=1)
    assert plain["trials"] == again["trials"] and plain["verify"] == 1
    # Deterministic replay gives N identical candidates: verification cannot change the outcome.
    checked = evaluate(nearest, 6, seed=3, verify_n=3)
    assert [t["success"] for t in checked["trials"]] == [t["success"] for t in plain["trials"]]
    assert all(t["verify_grasped"] in (0, 3) for t in checked["trials"])


def test_spread_order_fills_gaps_first():
    pts = np.array([[0.0, 0.30], [0.001, 0.30], [0.1, 0.2], [-0.1, 0.2], [0.2, 0.1]])
    order = spread_order(pts, 3, avoid=np.array([[0.0, 0.30]]))
    assert order[0] == 4  # farthest from the known target
    assert set(order[1:]) & {2, 3} and not {0, 1} & set(order[:2])
    # The mirrored pair is one place: after one of them the other is not picked next.
    assert not {2, 3} <= set(order[:2])


def _sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_extend_appends_expert_demos_and_resumes(tmp_path):
    src = tmp_path / "src.h5"
    D.delete(D.DEFAULT_DATASET, [f"demo_{i}" for i in range(3, 30)], out=src)
    before = _sha(src)
    targets = np.array([BAND_TARGET, (-BAND_TARGET[0], BAND_TARGET[1])])
    out = tmp_path / "grown.h5"

    class Stop(Exception):
        pass

    def stop_after_first(res):
        raise Stop

    with pytest.raises(Stop):
        extend_demos(src, out, targets, 2, expert_cfg=TINY_EXPERT, on_target=stop_after_first)
    partial = out.with_name(out.name + ".partial")
    assert not out.exists() and partial.exists() and len(D.validate(partial)) == 4
    s = extend_demos(src, out, targets, 2, expert_cfg=TINY_EXPERT)
    assert s.resumed == 1 and len(s.names) == 2 and not partial.exists()
    grown = D.validate(out)
    assert len(grown) == 5 and _sha(src) == before
    new = grown.demos[3:]
    assert [d.source for d in new] == ["expert", "expert"] and all(d.success for d in new)
    np.testing.assert_allclose([d.target for d in new], targets)
    assert set(grown.masks["valid"]) >= set(D.read(src).masks["valid"])


def test_extend_refuses_to_write_over_its_source(tmp_path):
    src = tmp_path / "src.h5"
    src.write_bytes(D.DEFAULT_DATASET.read_bytes())
    with pytest.raises(GenerateError, match="new file"):
        extend_demos(src, src, np.array([BAND_TARGET]), 1)


def _run(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "app.cli", *argv], capture_output=True, text=True, timeout=300,
                          check=False)


@pytest.fixture(scope="module")
def ckpt(nearest, tmp_path_factory):
    return nearest.save(tmp_path_factory.mktemp("ck") / "nearest.pt")


def test_cli_bad_input_is_one_line_and_writes_nothing(ckpt, tmp_path):
    damaged = tmp_path / "damaged.h5"
    damaged.write_bytes(D.DEFAULT_DATASET.read_bytes())
    with h5py.File(damaged, "a") as f:
        f["data/demo_1"].attrs["target"] = [0.0, 0.0]
    not_ckpt = tmp_path / "junk.pt"
    not_ckpt.write_bytes(b"junk")
    out = tmp_path / "out.h5"
    other = G.nearest_policy(tmp_path / "other")
    other.sim_config = replace(other.sim_config, f_max_n=20.0)  # its actions would mean other forces
    other_ckpt = other.save(tmp_path / "other.pt")
    cases = [
        (["demos", "extend", "--policy", str(other_ckpt), "--n", "1", "-o", str(out)], "another simulator configuration"),
        (["demos", "extend", "--policy", str(ckpt), "--data", str(damaged), "--n", "1", "-o", str(out)], "demo_1"),
        (["demos", "extend", "--policy", str(not_ckpt), "--n", "1", "-o", str(out)], "not a readable policy"),
        (["demos", "extend", "--policy", str(tmp_path / "none.pt"), "--n", "1", "-o", str(out)], "no such checkpoint"),
        (["eval", "--policy", str(ckpt), "--verify", "0"], "--verify: must be in 1..100"),
        (["sample", "--policy", str(ckpt), "--target", "-0.144", "0.317", "--verify", "101"], "must be in 1..100"),
        (["export", "--policy", str(ckpt), "--target", "-0.144", "0.317", "--verify", "x", "-o", str(tmp_path / "e")],
         "--verify"),
    ]
    for argv, words in cases:
        proc = _run(*argv)
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1 and words in lines[0], (argv, proc.stderr)
    assert not out.exists() and not out.with_name(out.name + ".partial").exists()
    assert not (tmp_path / "e").exists()


def test_cli_sample_and_eval_report_verification(ckpt):
    proc = _run("sample", "--policy", str(ckpt), "--target", "-0.144", "0.317", "--n", "2", "--verify", "2", "--json")
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert proc.returncode == 0 and res["verify"] == 2 and res["grasped"] == 2 and res["candidates_grasped"] == 4
    proc = _run("eval", "--policy", str(ckpt), "--n", "3", "--verify", "2", "--region", "train", "--json")
    s = json.loads(proc.stdout.strip().splitlines()[-1])
    assert proc.returncode == 0 and s["verify"] == 2 and s["candidates_grasped"]["n"] == 6


SHIPPED_TARGETS = [(0.1941, 0.0016), (-0.1733, 0.0015), (0.0646, 0.3172)]
"""Where the shipped policies grasp often: the flow's samples 16, 15 and 16 of the 16 below with the
20 000-step checkpoint (12–14 with the one before it); the default's 16 candidates (its 12 best
demos and 4 draws of the flow) 16, 15 and 15. So the check has a wide margin on any CPU."""


@pytest.mark.parametrize("name,kind,data", [("default", "basin", "improved_demos.h5"), ("flow", "flow", "grown_demos.h5")])
def test_the_shipped_policies_load_safely_and_grasp_at_fixed_targets(name, kind, data):
    import torch

    from app.cli_args import shipped_policy_path
    from policy.policy import load

    path = shipped_policy_path(name)
    ck = torch.load(path, map_location="cpu", weights_only=True)  # plain tensors and numbers only
    assert ck["format"] == "spiroflow-policy"
    pol = load(path)
    record = json.loads(path.with_suffix(".json").read_text())
    assert pol.kind == kind and record["measured"]["r_val_verify"]["verify"] == 32 and record["recipe"]["data"] == data
    v = verify(pol, np.array(SHIPPED_TARGETS), 16, seed=0)
    assert all(r.enclosed for r in v.results), v.grasped
    assert v.grasped.min() >= 4  # many of 16, not a lucky one


@pytest.mark.parametrize("name", ["default", "flow"])
def test_policy_default_and_flow_name_the_shipped_policies_on_the_command_line(name):
    proc = _run("sample", "--policy", name, "--target", "0.1941", "0.0016", "--n", "2", "--steps", "4", "--json")
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert proc.returncode == 0 and res["n"] == 2 and np.asarray(res["forces"]).shape == (2, 80, 2)
