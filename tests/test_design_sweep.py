"""The design sweep: its grid, its refusals, and one tiny sweep through the CLI."""

import json
import math

import pytest

from app import cli
from experiments.design import DesignError, design_config, parse_grid
from sim import SimConfig


def test_a_grid_is_every_combination_of_its_values():
    designs = parse_grid(["k_base_nm=0.3,0.5", "f_max_n=15,20,25"])
    assert len(designs) == 6 and {"k_base_nm": 0.5, "f_max_n": 20.0} in designs
    assert parse_grid([]) == [{}]


def test_a_design_changes_only_what_it_names():
    cfg = design_config({"dtheta_deg": 25.0, "b": 0.2, "tendon_friction": 0.3})
    assert cfg.spiral.dtheta_rad == pytest.approx(math.radians(25)) and cfg.joint_limit_rad == pytest.approx(math.radians(24))
    assert cfg.spiral.b == 0.2 and cfg.tendon_friction == 0.3
    assert cfg.spiral.n_units == 24 and cfg.f_max_n == SimConfig().f_max_n  # 24 DOF stay


@pytest.mark.parametrize("spec, words", [
    ("stiffness=1", "unknown design parameter 'stiffness'"),
    ("f_max_n=30", "must be in 5..25"),
    ("f_max_n", "expected NAME=V1,V2"),
    ("k_base_nm=soft", "expected NAME=V1,V2"),
])
def test_a_bad_grid_is_one_line_and_exit_2_before_any_work(spec, words, capsys, tmp_path):
    with pytest.raises(DesignError):
        parse_grid([spec])
    assert cli.main(["design-sweep", "--grid", spec, "-o", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0], err
    assert not (tmp_path / "s").exists()


def test_a_tiny_sweep_measures_each_design(tmp_path, capsys):
    out = tmp_path / "sweep"
    assert cli.main(["design-sweep", "--grid", "f_max_n=20", "--n", "1", "--n-plans", "1", "-o", str(out), "--json"]) == 0
    r = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert [row["design"] for row in r["designs"]] == [{"f_max_n": 20.0}]
    for row in r["designs"]:
        assert row["coverage"]["n"] == 1 and row["sim_config"]["f_max_n"] == row["design"]["f_max_n"]
        if row["coverage"]["success_rate"] == 1.0:  # a plan that encloses at its target has a basin
            assert row["basin"]["plans"] == 1 and row["basin"]["share"]["shift_10mm"] > 0
    assert (out / "sweep.png").stat().st_size > 5_000 and "f_max_n=20" in (out / "sweep.md").read_text()


def test_a_local_sweep_reports_every_searched_target():
    from experiments.design import SweepConfig, design_sweep

    heard, designs = [], []
    r = design_sweep([{"f_max_n": 20.0}], SweepConfig(n=2, n_plans=1), on_target=heard.append,
                     on_design=designs.append)
    assert len(heard) == 2 and all(hasattr(res, "success") for res in heard)  # each target's search result
    assert designs == r["designs"] and r["designs"][0]["coverage"]["n"] == 2
