"""Training, checkpoints, resume, sampling determinism and evaluation on the shipped dataset."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from app import cli
from data import dataset as D
from policy.evaluate import evaluate
from policy.policy import PolicyError, load
from policy.train import TrainConfig, Trainer, TrainError, learning_rate

DATA = D.DEFAULT_DATASET


def _fast(**kw) -> TrainConfig:
    """The light DiT with 8-step patches (10 tokens): quick enough for unit tests."""
    base = {"model": "light", "patch": 8, "iters": 20, "batch": 16, "val_every": 10, "lr": 1e-3}
    return TrainConfig(**{**base, **kw})


def test_loss_falls_on_the_demos(tmp_path):
    t = Trainer(DATA, _fast(), tmp_path)
    losses = [t.step() for _ in range(150)]
    assert np.mean(losses[-20:]) < 0.6 * np.mean(losses[:20])
    assert t.n_train == 27 and t.n_valid == 3 and len(t.train_set) == 54  # mirrored copies added


def test_regressor_loss_falls(tmp_path):
    t = Trainer(DATA, TrainConfig(model="mlp", batch=16, lr=1e-3), tmp_path)
    losses = [t.step() for _ in range(100)]
    assert np.mean(losses[-10:]) < 0.8 * np.mean(losses[:10])


def _briefly_trained(tmp_path: Path):
    """A flow policy after 5 optimiser steps: untrained but with non-trivial weights."""
    t = Trainer(DATA, _fast(), tmp_path)
    for _ in range(5):
        t.step()
    return t.policy()


def test_sampling_is_seeded_and_chunk_independent(tmp_path):
    pol = _briefly_trained(tmp_path)
    targets = np.repeat([[-0.15, 0.25]], 6, axis=0)
    a, b = pol.sample(targets, steps=4, seed=7), pol.sample(targets, steps=4, seed=7)
    np.testing.assert_array_equal(a.forces, b.forces)
    assert not np.array_equal(a.forces, pol.sample(targets, steps=4, seed=8).forces)
    assert a.forces.shape == (6, 80, 2) and a.durations.shape == (6,)
    assert a.forces.min() >= 0 and a.forces.max() <= 15.0 and a.durations.min() >= 0.2
    import policy.policy as P

    old, P.SAMPLE_CHUNK = P.SAMPLE_CHUNK, 4
    try:
        np.testing.assert_allclose(pol.sample(targets, steps=4, seed=7).forces, a.forces, atol=1e-5)
    finally:
        P.SAMPLE_CHUNK = old


def test_noise_scale_narrows_the_samples_and_zero_is_deterministic(tmp_path):
    pol = _briefly_trained(tmp_path)
    targets = np.repeat([[-0.15, 0.25]], 16, axis=0)
    zero = [pol.sample(targets, steps=4, seed=s, noise_scale=0.0).forces for s in (1, 2)]
    np.testing.assert_array_equal(zero[0], zero[1])  # no noise: the seed does not matter
    np.testing.assert_array_equal(zero[0], zero[0][:1].repeat(16, axis=0))  # one sequence per target, exactly
    mixed = pol.sample(np.array([[-0.15, 0.25], [0.12, 0.28], [-0.15, 0.25]]), steps=4, noise_scale=0.0)
    np.testing.assert_array_equal(mixed.forces[0], mixed.forces[2])
    spread = {ns: pol.sample(targets, steps=4, seed=3, noise_scale=ns).forces.std(axis=0).mean() for ns in (0.5, 1.0)}
    assert spread[0.5] < spread[1.0]
    for bad in (-0.1, 2.5, float("nan")):
        with pytest.raises(PolicyError, match="noise_scale"):
            pol.sample(targets, steps=4, noise_scale=bad)


def test_checkpoint_round_trip_and_weights_only(tmp_path):
    t = Trainer(DATA, _fast(), tmp_path)
    t.run()
    ck = torch.load(tmp_path / "best.pt", weights_only=True)
    assert ck["format"] == "spiroflow-policy" and ck["kind"] == "flow" and ck["meta"]["train_config"]["model"] == "light"
    pol = load(tmp_path / "last.pt")
    targets = np.array([[-0.2, 0.2], [0.15, 0.3]])
    np.testing.assert_array_equal(pol.sample(targets, 5, 1).forces, t.policy().sample(targets, 5, 1).forces)
    log = json.loads((tmp_path / "log.json").read_text())
    assert [h["step"] for h in log["history"]] == [10, 20]


def test_resume_continues_exactly(tmp_path):
    straight = Trainer(DATA, _fast(iters=20), tmp_path / "a")
    straight.run()
    first = Trainer(DATA, _fast(iters=10), tmp_path / "b")
    first.run()
    resumed = Trainer(DATA, _fast(iters=20), tmp_path / "b")
    resumed.resume(tmp_path / "b" / "last.pt")
    assert resumed.state.step == 10
    resumed.run()
    for (k, v), (_, w) in zip(straight.ema.state_dict().items(), resumed.ema.state_dict().items(), strict=True):
        assert torch.equal(v, w), k
    assert straight.state.history == resumed.state.history


def test_a_cosine_schedule_falls_to_zero_and_resumes_on_the_same_curve(tmp_path):
    cfg = _fast(iters=20, lr_schedule="cosine")
    assert learning_rate(cfg, 0) == pytest.approx(1e-3) and learning_rate(cfg, 10) == pytest.approx(5e-4)
    assert learning_rate(cfg, 20) == pytest.approx(0.0, abs=1e-12)
    rates = [learning_rate(cfg, s) for s in range(21)]
    assert all(a > b for a, b in zip(rates, rates[1:], strict=False))
    assert learning_rate(_fast(iters=20), 15) == 1e-3  # constant: the paper's
    straight = Trainer(DATA, cfg, tmp_path / "a")
    for _ in range(15):
        straight.step()
    assert straight.opt.param_groups[0]["lr"] == pytest.approx(learning_rate(cfg, 14))
    straight.run()
    killed = Trainer(DATA, cfg, tmp_path / "b")
    killed.run(cancel=lambda: killed.state.step >= 10)  # stopped where it had just saved last.pt
    resumed = Trainer(DATA, cfg, tmp_path / "b")
    resumed.resume(tmp_path / "b" / "last.pt")
    assert resumed.state.step == 10
    resumed.run()  # the rate is a function of the step: the resumed run follows the same curve
    assert straight.state.history[-1] == resumed.state.history[-1]
    for (k, v), (_, w) in zip(straight.ema.state_dict().items(), resumed.ema.state_dict().items(), strict=True):
        assert torch.equal(v, w), k
    with pytest.raises(TrainError, match="unknown lr_schedule"):
        TrainConfig(lr_schedule="step")


def test_bad_training_inputs(tmp_path):
    with pytest.raises(TrainError, match="unknown model"):
        TrainConfig(model="huge")
    other = Trainer(DATA, TrainConfig(model="mlp", iters=2, val_every=1), tmp_path / "mlp")
    other.run()
    t = Trainer(DATA, _fast(), tmp_path / "flow")
    with pytest.raises(TrainError, match="checkpoint of another model"):
        t.resume(tmp_path / "mlp" / "last.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(PolicyError, match="not a readable policy checkpoint"):
        load(junk)
    one = tmp_path / "one.h5"
    D.create(one, demos=D.read(DATA).demos[:1])
    with pytest.raises(TrainError, match="at least 2"):
        Trainer(one, _fast(), tmp_path / "x")
    with pytest.raises(TrainError, match="not an HDF5 file"):
        Trainer(junk, _fast(), tmp_path / "x")


def test_evaluation_counts_match_the_trial_records(tmp_path):
    t = Trainer(DATA, TrainConfig(model="nearest"), tmp_path)
    t.run()
    pol = load(tmp_path / "best.pt")
    s = evaluate(pol, n=6, seed=3, out_dir=tmp_path / "ev")
    assert s["n"] == len(s["trials"]) == 6
    assert s["successes"] == sum(r["success"] for r in s["trials"])
    assert s["success_rate"] == pytest.approx(s["successes"] / 6)
    assert s["training_region"]["n"] == sum(r["in_training_region"] for r in s["trials"])
    saved = json.loads((tmp_path / "ev" / "eval.json").read_text())
    assert saved["successes"] == s["successes"] and (tmp_path / "ev" / "eval.png").stat().st_size > 10_000
    # Nearest-demo replay at a demo's own target replays that demo: it grasps.
    d = D.read(DATA).demos[0]
    again = pol.sample(np.array([d.target]))
    np.testing.assert_allclose(again.durations[0], d.duration_s, rtol=1e-6)


def test_cli_train_eval_sample(tmp_path, capsys):
    out = tmp_path / "run"
    assert cli.main(["train", "--model", "mlp", "--iters", "20", "--val-every", "10", "-o", str(out), "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["iters"] == 20 and res["kind"] == "mlp" and (out / "best.pt").exists()
    assert cli.main(["eval", "--policy", str(out / "best.pt"), "--n", "4", "--json"]) == 0
    ev = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert ev["n"] == 4 and 0 <= ev["success_rate"] <= 1
    png = tmp_path / "band.png"
    argv = ["sample", "--policy", str(out / "best.pt"), "--target", "-0.15", "0.25", "--n", "5", "-o", str(png), "--json"]
    assert cli.main(argv) == 0
    sm = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert np.asarray(sm["forces"]).shape == (5, 80, 2) and len(sm["durations"]) == 5 and 0 <= sm["grasped"] <= 5
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert cli.main(["sample", "--policy", str(out / "best.pt"), "--target", "0.5", "0.5"]) == 2
    assert "outside the workspace" in capsys.readouterr().err
    assert cli.main(["eval", "--policy", str(tmp_path / "none.pt"), "--n", "3"]) == 2
    assert cli.main(["eval", "--policy", str(out / "best.pt"), "--n", "3", "--noise-scale", "-1"]) == 2
    assert "--noise-scale: must be a number in [0, 2]" in capsys.readouterr().err




def test_reproduce_pipeline_writes_consistent_tables(tmp_path):
    import json

    from experiments.reproduce import ReproduceConfig, markdown, reproduce

    coverage = Path(__file__).resolve().parent.parent / "results" / "coverage_seed0.json"
    cfg = ReproduceConfig(iters=3, table_demos=4, table_trials=3, eval_n=4, size_iters=2, step_counts=(2, 1),
                          table_models=("mlp", "nearest"), sizes=("light",), coverage=coverage)
    logs = []
    rep = reproduce(tmp_path, cfg, log=logs.append)
    on_disk = json.loads((tmp_path / "reproduce.json").read_text())
    assert [r["model"] for r in on_disk["table"]] == ["mlp", "nearest"]
    assert all(r["n"] == 3 and r["n_train_demos"] == 4 for r in on_disk["table"])
    assert [e["steps"] for e in on_disk["main"]["by_steps"]] == [2, 1]
    assert all(e["n"] == 4 for e in on_disk["main"]["by_steps"])
    # Each evaluation's count matches its per-trial file.
    trials = json.loads((tmp_path / "main" / "steps_2" / "eval.json").read_text())["trials"]
    assert sum(t["success"] for t in trials) == on_disk["main"]["by_steps"][0]["successes"]
    assert on_disk["expert"]["success_rate"] == json.loads(coverage.read_text())["success_rate"]  # the file's own
    md = (tmp_path / "reproduce.md").read_text()
    assert md == markdown(rep) and "| mlp |" in md and "expert (upper bound" in md
    assert any("wrote" in m for m in logs)


def test_reproduce_main_only_runs_the_main_result_alone(tmp_path):
    from experiments.reproduce import ReproduceConfig, main_only, reproduce

    cfg = main_only(ReproduceConfig(iters=3, eval_n=4, table_trials=2, step_counts=(1,)))
    rep = reproduce(tmp_path, cfg, log=lambda _m: None)
    assert rep["table"] == [] and rep["sizes"] == [] and not (tmp_path / "table").exists()
    assert [e["n"] for e in rep["main"]["by_steps"]] == [4] and rep["main"]["nearest"]["n"] == 4
    md = (tmp_path / "reproduce.md").read_text()
    assert "Baseline table" not in md and "DiT size" not in md and "## Main result" in md


def test_the_ship_recipe_exports_the_chosen_weights_without_training_state(tmp_path):
    from experiments.ship import export

    run = tmp_path / "train"
    t = Trainer(DATA, _fast(iters=20, val_every=5), run)
    t.run()
    log = json.loads((run / "log.json").read_text())
    last, step, val = export(run, "last", tmp_path)
    assert last.name == "last_20.pt" and step == 20
    ck = torch.load(last, weights_only=True)
    assert "train_state" not in ck and "train_state" in torch.load(run / "last.pt", weights_only=True)
    own = {h["step"]: h["val"] for h in log["history"]}
    assert ck["meta"]["val"] == own[20] == val and ck["meta"]["best_val"] == log["best_val"]  # its own score, and the run's
    assert torch.load(run / "best.pt", weights_only=True)["meta"]["val"] == own[log["best_step"]]
    targets = np.array([[-0.2, 0.2], [0.15, 0.3]])
    np.testing.assert_array_equal(load(last).sample(targets, 5, 1).forces, t.policy().sample(targets, 5, 1).forces)
    best, best_step, _ = export(run, "best", tmp_path)
    assert best_step == log["best_step"] and best.name == f"best_{best_step}.pt"
    np.testing.assert_array_equal(load(best).sample(targets, 5, 1).forces,
                                  load(run / "best.pt").sample(targets, 5, 1).forces)
