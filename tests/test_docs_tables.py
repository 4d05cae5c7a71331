"""Tables in docs/ that are generated from result records say what their records say."""

import json
from pathlib import Path

from experiments import physics_table as P

DOCS = Path(__file__).resolve().parent.parent / "docs"


def test_the_physics_table_in_adapt_md_is_its_record():
    rec = json.loads((DOCS.parent / "results" / "physics_compare_seed0.json").read_text())
    doc = (DOCS / "adapt.md").read_text()
    assert P.splice(doc, P.markdown(rec), "physics_compare_seed0.json") == doc
    for row in rec["variants"]:  # each input is named by file and hash, never by a machine's path
        for ident in row["inputs"].values():
            assert "/" not in ident["file"] and len(ident["sha256"]) == 64


def test_the_check_sees_an_edited_table():
    rec = json.loads((DOCS.parent / "results" / "physics_compare_seed0.json").read_text())
    doc = (DOCS / "adapt.md").read_text()
    edited = doc.replace(P.markdown(rec).splitlines()[2], P.markdown(rec).splitlines()[2].replace("%", "%%", 1))
    assert P.splice(edited, P.markdown(rec), "physics_compare_seed0.json") != edited


def test_the_readme_results_table_is_its_records():
    from experiments import readme_table as R

    readme = (DOCS.parent / "README.md").read_text()
    assert R.splice(readme, R.markdown()) == readme, "run: python -m experiments.readme_table"
    assert len(readme.splitlines()) <= 150  # a user's guide; the findings are in docs/findings.md
    edited = readme.replace("21.6 %", "31.6 %", 1)
    assert "21.6 %" in readme and R.splice(edited, R.markdown()) != edited  # the check sees an edit


def test_a_merged_variant_keeps_what_was_measured_before():
    rec = json.loads((DOCS.parent / "results" / "physics_compare_seed0.json").read_text())
    name = rec["variants"][-1]["variant"]
    new = {"variants": [{"variant": name, "inputs": {"reproduce": {"file": "r.json", "sha256": "0" * 64}},
                         "reproduce": {"flow_light_30_steps": 0.5, "flow_n": 10, "nearest": 0.1, "nearest_n": 10}},
                        {"variant": "new one", "inputs": {}, "basin": rec["variants"][-1]["basin"]}]}
    out = P.merge(rec, new)
    assert [v["variant"] for v in out["variants"]] == [v["variant"] for v in rec["variants"]] + ["new one"]
    merged = out["variants"][-2]
    assert merged["basin"] == rec["variants"][-1]["basin"] and merged["reproduce"]["flow_light_30_steps"] == 0.5
    assert set(merged["inputs"]) == set(rec["variants"][-1]["inputs"]) | {"reproduce"}
    assert out["variants"][:-2] == rec["variants"][:-1] and "reproduce" not in rec["variants"][-1]  # old unchanged


def test_the_generated_tables_in_docs_are_their_records():
    from experiments import doc_tables as T

    marked = 0
    for path in sorted(DOCS.glob("*.md")):
        doc = path.read_text()
        marked += len(T.MARK.findall(doc))
        assert T.refresh(doc) == doc, f"{path.name}: run python -m experiments.doc_tables"
    assert marked >= 1
    doc = (DOCS / "grasping.md").read_text()
    edited = doc.replace("31.5 % (28.7–34.4)", "41.5 % (28.7–34.4)", 1)
    assert edited != doc and T.refresh(edited) == doc  # an edited cell is rendered back from its record


def test_a_table_of_eval_records_has_a_row_per_record_and_a_one_record_kind_refuses_two():
    import pytest

    from experiments import doc_tables as T
    from experiments.records import RecordError

    two = "eval_shipped_noise1_rval_seed0.json eval_shipped_noise0_rval_seed0.json"
    doc = T.refresh(f"<!-- table: evals {two} -->\n<!-- /table -->")
    rows = [line for line in doc.splitlines() if line.startswith("| `default.pt`")]
    assert len(rows) == 2 and "| 1 | one open-loop sample | 41.8 % (38.8–44.9) |" in rows[0]
    assert "| 0 | one open-loop sample | 46.6 % (43.5–49.7) |" in rows[1]
    with pytest.raises(RecordError, match="renders one record, not 2"):
        T.refresh(f"<!-- table: bench {two} -->\n<!-- /table -->")


def test_a_candidates_table_names_each_policy_by_its_training():
    from experiments import doc_tables as T

    names = "eval_cosine_f6_improved_rval_seed0.json eval_nearest_improved_band_seed0.json eval_shipped_noise1_rval_seed0.json"
    rows = [line for line in T.refresh(f"<!-- table: candidates {names} -->\n<!-- /table -->").splitlines()
            if line.startswith("| ") and not line.startswith("| policy") and not line.startswith("| ---")]
    assert len(rows) == 3
    assert rows[0].startswith("| light (0.69 M), target Fourier features, 6 octaves, 20 000 steps, Adam 1e-3, cosine rate "
                              "| `improved_demos.h5` | 1000 uniform R_val, seed 0")
    assert rows[1].startswith("| nearest-demo replay of 232 demos (mirrored) | `improved_demos.h5` | 200 training-band")
    assert rows[2].startswith("| `default.pt` (2bc09e06, 0.69 M) | – |")  # before evals named the training
    assert rows[1].endswith("| 93.5 % (89.2–96.2) |")


def test_a_verify_rows_table_puts_each_policys_success_against_n_on_one_row():
    from experiments import doc_tables as T

    names = "verify_rates_default_preadopt_seed0.json verify_rates_basin_seed0.json"
    lines = T.refresh(f"<!-- table: verify_rows {names} -->\n<!-- /table -->").splitlines()
    assert lines[1] == "| weights | targets | N = 1 | N = 2 | N = 4 | N = 8 | N = 16 | N = 32 |"
    pre, basin = lines[3], lines[4]
    assert pre.startswith("| `basin.pt` (38c40818) | 1000 uniform R_val, seed 0 | 72.0 % | 77.9 % |")
    assert pre.endswith("| 87.8 % |") and basin.endswith("| 87.2 % |")
