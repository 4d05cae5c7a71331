"""The basin benchmark: its grids, plan choice, bad plans files, and a tiny run through the CLI."""

import json

import numpy as np
import pytest

from app import cli
from experiments.basin import PERTURBATIONS, BasinConfig, BasinError, Plan, basin, grid_offsets, load_plans, spread
from experiments.plans import SHIPPED_EXPERT_PLANS
from sim import SimConfig


def test_a_shift_grid_spans_its_half_width_and_holds_the_target():
    g = grid_offsets(0.010, 5)
    assert g.shape == (25, 2)
    assert np.allclose(np.unique(g[:, 0]), [-0.010, -0.005, 0.0, 0.005, 0.010])
    assert np.allclose(np.unique(g[:, 1]), np.unique(g[:, 0]))
    assert any(np.allclose(p, 0) for p in g)
    assert np.allclose(grid_offsets(0.020, 1), [[0.0, 0.0]])


def test_plans_are_spread_over_the_band_by_polar_angle():
    plans = [Plan((0.3 * np.sin(a), 0.3 * np.cos(a)), (0.5,) * 8) for a in np.radians([30, -40, 10, -10, 40, 0, -25])]
    picked = spread(plans, 3)
    angles = [np.degrees(np.arctan2(*p.target)) for p in picked]
    assert np.allclose(angles, [-40, 0, 40])
    assert len(spread(plans, 50)) == len(plans)


@pytest.mark.parametrize("text", ['{"trials": 3}', '[1, 2]', '{"n": 5}', 'not json', '{"trials": []}'])
def test_a_plans_file_of_the_wrong_kind_is_refused_in_one_line(tmp_path, capsys, text):
    bad = tmp_path / "plans.json"
    bad.write_text(text)
    with pytest.raises(BasinError, match="plans.json"):
        load_plans(bad)
    assert cli.main(["basin", "--plans", str(bad), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "plans.json" in err[0]
    assert not (tmp_path / "out").exists()


def test_bad_basin_settings_are_refused():
    with pytest.raises(BasinError, match="odd"):
        BasinConfig(grid=4)
    with pytest.raises(BasinError, match="n_plans"):
        BasinConfig(n_plans=0)


def test_one_plan_reproduces_its_own_grasp_and_the_table_counts_every_rollout():
    plans, cfg = load_plans(SHIPPED_EXPERT_PLANS)
    assert cfg == SimConfig()
    r = basin(plans, cfg, BasinConfig(n_plans=1, grid=3))
    recs = r["records"]
    # 9 + 9 shift points (fewer when the grid leaves R_val), 3 sizes, 4 prisms, 4 time scales, 2 x 8 noise draws
    assert 2 + 27 <= len(recs) <= 18 + 27 and len(recs) == r["rollouts"]
    assert [row["perturbation"] for row in r["table"]] == list(PERTURBATIONS)
    target = r["plans"][0]["target"]
    centre = [q for q in recs if q["perturbation"] == "shift_10mm" and np.allclose(q["object_xz"], target)]
    assert len(centre) == 1 and centre[0]["enclosed"], "the plan must still grasp at its own target"
    for row in r["table"]:
        mine = [q["enclosed"] for q in recs if q["perturbation"] == row["perturbation"]]
        assert row["rollouts"] == len(mine) and row["enclosed"] == sum(mine)
        if mine:
            assert row["share"] == pytest.approx(np.mean(mine))
            assert row["ci95"][0] <= row["share"] <= row["ci95"][1]


def test_the_cli_writes_the_table_figure_and_a_json_share_per_perturbation(tmp_path, capsys):
    out = tmp_path / "basin"
    assert cli.main(["basin", "--n-plans", "2", "--grid", "1", "-o", str(out), "--json"]) == 0
    last = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert list(last["share"]) == list(PERTURBATIONS)
    assert all(v is None or 0.0 <= v <= 1.0 for v in last["share"].values())
    assert len(last["plans"]) == 2 and "records" not in last
    assert (out / "basin.png").stat().st_size > 10_000
    assert "| shift_20mm |" in (out / "basin.md").read_text()
    saved = json.loads((out / "basin.json").read_text())
    assert len(saved["records"]) == saved["rollouts"] == last["rollouts"]


def test_hand_noise_is_smooth_seeded_and_of_the_stated_size():
    from sim.controls import hand_noise, perturbed_controls

    dt = SimConfig().timestep_s
    draws = np.stack([hand_noise(2000, dt, 0.3, np.random.default_rng(k)) for k in range(400)])  # (400, n, 2)
    assert np.std(draws) == pytest.approx(0.3, rel=0.1)
    assert np.abs(np.diff(draws, axis=1)).max() < 0.3 * 0.05  # slow: a 2 ms step moves it by < 5 % of sd
    np.testing.assert_array_equal(hand_noise(50, dt, 1.0, np.random.default_rng(3)),
                                  hand_noise(50, dt, 1.0, np.random.default_rng(3)))
    ctrl = np.full((2000, 2), 0.1)
    noisy = perturbed_controls(ctrl, draws[0] * 10, SimConfig())
    assert noisy.min() >= 0.0 and noisy.max() <= SimConfig().f_max_n and not np.array_equal(noisy, ctrl)
