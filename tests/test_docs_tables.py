"""Tables in docs/ that are generated from result records say what their records say."""

import json
from pathlib import Path

from experiments import physics_table as P

DOCS = Path(__file__).resolve().parent.parent / "docs"


def test_the_physics_table_in_adapt_md_is_its_record():
    rec = json.loads((DOCS / "physics_compare_seed0.json").read_text())
    doc = (DOCS / "adapt.md").read_text()
    assert P.splice(doc, P.markdown(rec), "physics_compare_seed0.json") == doc
    for row in rec["variants"]:  # each input is named by file and hash, never by a machine's path
        for ident in row["inputs"].values():
            assert "/" not in ident["file"] and len(ident["sha256"]) == 64


def test_the_check_sees_an_edited_table():
    rec = json.loads((DOCS / "physics_compare_seed0.json").read_text())
    doc = (DOCS / "adapt.md").read_text()
    edited = doc.replace(P.markdown(rec).splitlines()[2], P.markdown(rec).splitlines()[2].replace("%", "%%", 1))
    assert P.splice(edited, P.markdown(rec), "physics_compare_seed0.json") != edited
