"""``make policy`` in small: train, the rounds of learning from its own grasps, measure, ship; resumed,
without rounds, and from weights trained before."""

import hashlib
import json

import pytest

from data import dataset
from experiments import ship
from experiments.improve import ImproveConfig
from policy.policy import load

ROUNDS = ImproveConfig(rounds=1, targets=2, verify=3, region="train", iters=3, eval_n=0)
EVALS = {"band": (2, "train", 1)}


def _sha(p) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def _ship(work, out, *extra):
    ship.main(["--data", str(dataset.DEFAULT_DATASET), "--iters", "20", "--work", str(work), "--out", str(out),
               "--data-out", str(out.with_name(out.stem + "_demos.h5")), *extra], ROUNDS, EVALS)
    return json.loads(out.with_suffix(".json").read_text())


@pytest.fixture(scope="module")
def shipped(tmp_path_factory):
    work = tmp_path_factory.mktemp("ship")
    rec = _ship(work, work / "out" / "default.pt", "--rounds", "1")
    return work, rec


def test_the_shipped_weights_are_the_rounds_fine_tune_of_the_trained_ones(shipped):
    work, rec = shipped
    assert rec["recipe"]["iters"] == "20" and rec["training"]["step"] == 20
    (row,) = rec["improve"]["rounds"]
    assert row["rollouts"] >= 2 * 3 and row["demos"] == len(dataset.read(dataset.DEFAULT_DATASET)) + row["kept"]
    assert rec["improve"]["config"]["lr"] == ROUNDS.lr and rec["improve"]["start"] == "last_20.pt"
    pol = load(work / "out" / "default.pt")
    assert pol.meta["step"] == 3 and pol.meta["dataset"].endswith("demos.h5")  # 3 fine-tune steps on the round's data
    assert _sha(work / "out" / "default.pt") != _sha(work / "last_20.pt")
    assert rec["measured"]["band"]["n"] == 2 and 0 <= rec["measured"]["band"]["success_rate"] <= 1
    # The data the round trained on ships beside it, named in its record, with its kept grasps.
    data = work / "out" / "default_demos.h5"
    assert rec["trained_on"] == data.name and len(dataset.read(data)) == row["demos"]
    assert [d.source for d in dataset.read(data).demos].count("policy") == row["kept"]


def test_a_second_run_resumes_every_step_and_ships_the_same_weights(shipped, capsys):
    work, rec = shipped
    again = _ship(work, work / "again.pt", "--rounds", "1")
    assert "step train_20: done before" in capsys.readouterr().out
    assert _sha(work / "again.pt") == _sha(work / "out" / "default.pt") and again["measured"] == rec["measured"]


def test_no_rounds_ships_the_trained_weights_and_base_skips_training(shipped, tmp_path):
    work, _ = shipped
    plain = _ship(work, tmp_path / "plain.pt", "--rounds", "0")
    assert plain["improve"] is None and _sha(tmp_path / "plain.pt") == _sha(work / "last_20.pt")
    assert plain["trained_on"] == dataset.DEFAULT_DATASET.name and not (tmp_path / "plain_demos.h5").exists()
    (tmp_path / "other.pt").write_bytes((work / "out" / "default.pt").read_bytes())
    based = _ship(tmp_path / "w", tmp_path / "based.pt", "--rounds", "0", "--base", str(tmp_path / "other.pt"))
    assert based["recipe"]["base"] == "other.pt" and not (tmp_path / "w" / "train").exists()  # nothing trained
    assert _sha(tmp_path / "based.pt") == _sha(tmp_path / "other.pt")


def test_negative_rounds_are_refused(tmp_path):
    with pytest.raises(SystemExit) as e:
        ship.main(["--rounds", "-1", "--work", str(tmp_path)], ROUNDS, EVALS)
    assert e.value.code == 2
