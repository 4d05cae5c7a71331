"""Result records: one envelope for every measurement, written by the command that measured it."""

import json

import pytest

from app import cli
from benchmarks.record import tables
from experiments import readme_table, records, results_page


def test_every_stored_record_has_its_envelope_and_no_machine_paths():
    recs = records.load_all()
    assert len(recs) >= 20
    for name, rec in recs.items():
        assert records.problems(rec) == [], name
        env = rec["record"]
        assert env["commit"] and env["date"] and env["kind"], name


def test_a_measuring_command_writes_a_record(tmp_path):
    out = tmp_path / "cov"
    assert cli.main(["coverage", "--n", "1", "--seed", "0", "--iters", "1", "--population", "4", "-o", str(out)]) == 0
    rec = records.load(out / "coverage.json")  # the command's own result, now a record
    env = rec["record"]
    assert env["kind"] == "coverage" and env["version"] == records.VERSION
    assert env["command"].startswith("spiroflow coverage") and str(tmp_path) not in json.dumps(rec)
    assert rec["n"] == 1 and len(rec["trials"]) == 1  # the result itself is unchanged
    assert env["machine"]["cores"] >= 1 and env["date"].startswith("20")


def test_a_record_names_its_inputs_by_name_and_hash(tmp_path):
    data = tmp_path / "in.bin"
    data.write_bytes(b"spiroflow")
    p = records.write(tmp_path / "r.json", {"x": {"n": 4, "success_rate": 0.5, "ci95": [0.15, 0.85]}}, "test",
                      "a test", [data], argv=["/usr/bin/python", "-o", str(tmp_path / "r.json")])
    env = records.load(p)["record"]
    assert env["inputs"] == [{"file": "in.bin", "sha256": records.file_identity(data)["sha256"]}]
    assert env["command"].endswith("-o r.json") and not (tmp_path / "r.json.partial").exists()


def test_a_file_without_an_envelope_is_not_a_record(tmp_path):
    (tmp_path / "bare.json").write_text(json.dumps({"n": 3}))
    with pytest.raises(records.RecordError, match="bare.json: not a result record: no record block"):
        records.load(tmp_path / "bare.json")
    rec = records.stamp({"path": "/work/main/x.h5", "meta": [{"dataset": "/tmp/a/grown.h5"}]}, "test", "a test")
    assert rec["path"] == "x.h5" and rec["meta"][0]["dataset"] == "grown.h5" and not records.problems(rec)
    rec["path"] = "/work/main/x.h5"  # a record made by hand with a machine path is refused
    assert "holds an absolute path" in records.problems(rec)
    # ...also inside a benchmark's printed text, which keeps the words around it.
    rec = records.stamp({"printed": "policy /work/main/policy/assets/default.pt (flow), 30 steps"}, "test", "a test")
    assert rec["printed"] == "policy default.pt (flow), 30 steps" and not records.problems(rec)
    rec["printed"] = "policy /work/main/policy/assets/default.pt (flow)"
    assert "holds an absolute path" in records.problems(rec)
    assert not records.problems({**rec, "printed": "R_val/work/x and runs/tmp/y"})  # not a machine's path


def test_benchmark_tables_are_kept_as_rows():
    text = "## Speed\n\n| path | wall [s] |\n| --- | --- |\n| loop | 1.5 |\n| batch | 0.7 |\n\nGoal: ...\n"
    assert tables(text) == [{"heading": "Speed", "columns": ["path", "wall [s]"],
                             "rows": [{"path": "loop", "wall [s]": "1.5"}, {"path": "batch", "wall [s]": "0.7"}]}]


def test_results_md_is_what_the_records_give():
    page = results_page.PAGE.read_text()
    assert results_page.page() == page, "run: spiroflow report"
    assert "reproduce_tightened_seed0.json" in page and "21.6 % (19.2–24.3)" in page


def test_report_rebuilds_the_page_from_a_records_folder(tmp_path, capsys):
    folder = tmp_path / "results"
    folder.mkdir()
    names = sorted({row.record for row in readme_table.ROWS})  # what the headline table needs
    for name in names:
        (folder / name).write_bytes((records.RESULTS / name).read_bytes())
    out = tmp_path / "results.md"
    assert cli.main(["report", "--results", str(folder), "-o", str(out)]) == 0
    text = out.read_text()
    assert text.count("\n### ") == len(names) and "## Physics variants" not in text
    assert cli.main(["report", "--results", str(tmp_path / "nowhere")]) == 2
    assert "no such folder of result records" in capsys.readouterr().err
    (folder / "junk.json").write_text("{}")
    assert cli.main(["report", "--results", str(folder), "-o", str(out)]) == 2
    assert "junk.json: not a result record" in capsys.readouterr().err
