"""Tables in docs/ generated from result records, between markers, so that none is retyped.

A generated table sits between two comment lines::

    <!-- table: improve improve_30demo_seed0.json -->
    | ... the table ... |
    <!-- /table -->

The first names the renderer (a key of :data:`RENDERERS`) and the record in ``results/``, or, for
a kind of :data:`ROWS`, several records, one row each.
``python -m experiments.doc_tables`` rewrites every such table in docs/*.md from its record;
``tests/test_docs_tables.py`` fails when a table and its record disagree.
"""

from __future__ import annotations

import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from experiments import basin_agreement, improve_report, records
from experiments.reporting import pct

DOCS = records.ROOT / "docs"
MARK = re.compile(r"<!-- table: (?P<kind>[\w-]+) (?P<record>[\w.-]+\.json(?: [\w.-]+\.json)*) -->\n"
                  r"(?P<body>.*?)<!-- /table -->", re.S)


def compare_markdown(rec: dict[str, Any]) -> str:
    """An ``improve_compare`` record as a table: each variant against its reference, target by target
    (and, where measured, the share of its own one-sample grasps that survive the perturbations)."""
    def basin(b: dict[str, Any] | None) -> str:
        return "–" if b is None or b["share"] is None else f"{100 * b['share']:.1f} % of {b['grasps']}"

    rows = rec["comparisons"]
    has_basin = any(r.get("basin") for r in rows)
    lines = ["| variant | one sample | against | its one sample | targets won | lost | p (two-sided) |"
             + (" own grasps surviving |" if has_basin else ""),
             "| --- " * (7 + has_basin) + "|"]
    lines += [f"| {r['variant']} | {pct(r['rate'])} | {r['against']} | {pct(r['ref_rate'])} | {r['won']} | {r['lost']} "
              f"| {r['p_two_sided']:.2f} |" + (f" {basin(r.get('basin'))} |" if has_basin else "") for r in rows]
    return "\n".join(lines)


def verify_rates_markdown(rec: dict[str, Any]) -> str:
    """A ``verify-rates`` record: the best of the first N candidates per region, for every N drawn."""
    from experiments.verify_rates import markdown  # loads torch: only when a doc has such a table

    return markdown(rec)


def preset_check_markdown(rec: dict[str, Any]) -> str:
    """A ``preset-check`` record: the preset's run beside the policy in use, per region."""
    from experiments.preset_report import markdown  # loads torch: only when a doc has such a table

    return markdown(rec)


def study_markdown(rec: dict[str, Any]) -> str:
    """A ``spiroflow study`` record: its table and its cost, as ``study.md`` gives them (without the heading)."""
    from experiments.output import markdown

    return "\n".join(markdown(rec).splitlines()[2:]).strip()


def bench_markdown(rec: dict[str, Any]) -> str:
    """A benchmark's record (``--record``): the tables it printed, as it printed them."""
    out = []
    for t in rec["tables"]:
        cols = t["columns"]
        out += ["| " + " | ".join(cols) + " |", "| --- " * len(cols) + "|"]
        out += ["| " + " | ".join(row[c] for c in cols) + " |" for row in t["rows"]]
        out.append("")
    return "\n".join(out[:-1])


RENDERERS: dict[str, Callable[[dict[str, Any]], str]] = {
    "basin_agreement": basin_agreement.markdown,
    "bench": bench_markdown,
    "improve": improve_report.markdown,
    "improve_compare": compare_markdown,
    "preset_check": preset_check_markdown,
    "study": study_markdown,
    "verify_rates": verify_rates_markdown,
}


def _weights(r: dict[str, Any], more: str = "") -> str:
    """An eval record's weights by file and hash, ``more`` inside the brackets ("–" when it names no input)."""
    ins = r["record"]["inputs"]
    return f"`{ins[0]['file']}` ({ins[0]['sha256'][:8]}{more})" if ins else "–"


def _targets(r: dict[str, Any]) -> str:
    where = "uniform R_val" if r["region"] == "all" else "training-band"
    return f"{r['n']} {where}, seed {r['seed']}"


def evals_markdown(recs: list[dict[str, Any]]) -> str:
    """``spiroflow eval`` records, one row each: the weights (file and hash), the targets, the noise
    scale and the verified candidates, and the success rate."""
    lines = ["| weights | targets | noise scale S | candidates | grasped |", "| --- | --- | --- | --- | --- |"]
    for r in recs:
        best = "one open-loop sample" if r["verify"] == 1 else f"best of {r['verify']} verified"
        lines.append(f"| {_weights(r)} | {_targets(r)} | {r['noise_scale']:g} | {best} | {pct(r)} |")
    return "\n".join(lines)


def _trained(r: dict[str, Any]) -> str:
    """An eval record's policy in words: its kind and size, and how its weights were last trained."""
    t = r.get("training")
    if t is None:  # a record from before evals named the training: the weights by file and hash
        return _weights(r, f", {r['params'] / 1e6:.2f} M") if r["record"]["inputs"] else r["policy"]
    if r["policy"] == "nearest":
        return f"nearest-demo replay of {t.get('n_train_demos', '?')} demos (mirrored)"
    if r["policy"] == "basin":
        return f"replay with measured basins of {t.get('n_train_demos', '?')} demos (mirrored)"
    bits = [f"{t.get('model', r['policy'])} ({r['params'] / 1e6:.2f} M)"]
    if t.get("cond_octaves"):
        bits.append(f"target Fourier features, {t['cond_octaves']} octaves")
    if "iters" in t:
        lr = f"{t['lr']:.0e}".replace("e-0", "e-")
        steps = f"{t['iters']:,}".replace(",", " ")
        bits.append(f"{steps} steps, Adam {lr}, {t.get('lr_schedule', 'constant')} rate")
    return ", ".join(bits)


def candidates_markdown(recs: list[dict[str, Any]]) -> str:
    """``spiroflow eval`` records of policies trained differently, one row each: the policy as its
    training made it, its data, the targets and the success rate."""
    lines = ["| policy | trained on | targets | grasped |", "| --- | --- | --- | --- |"]
    for r in recs:
        data = f"`{r['training']['data']}`" if (r.get("training") or {}).get("data") else "–"
        best = "" if r["verify"] == 1 else f", best of {r['verify']}"
        lines.append(f"| {_trained(r)} | {data} | {_targets(r)}, S = {r['noise_scale']:g}{best} | {pct(r)} |")
    return "\n".join(lines)


def verify_rows_markdown(recs: list[dict[str, Any]]) -> str:
    """``verify-rates`` records over the same uniform R_val targets, one row each (the weights by
    file and hash): the best of the first N candidates for every N that all of them drew."""
    ns = sorted(set.intersection(*({int(k) for k in r["rates"]["all"] if k.isdigit()} for r in recs)))
    lines = ["| weights | targets | " + " | ".join(f"N = {n}" for n in ns) + " |", "| --- " * (2 + len(ns)) + "|"]
    for r in recs:
        rates = r["rates"]["all"]
        cells = " | ".join(f"{100 * rates[str(n)]['success_rate']:.1f} %" for n in ns)
        lines.append(f"| {_weights(r)} | {rates['1']['n']} uniform R_val, seed {r['seed']} | {cells} |")
    return "\n".join(lines)


ROWS: dict[str, Callable[[list[dict[str, Any]]], str]] = {
    "evals": evals_markdown,
    "candidates": candidates_markdown,
    "verify_rows": verify_rows_markdown,
}
"""Kinds whose table has a row per record (the marker names several)."""


def refresh(doc: str, folder: Path = records.RESULTS) -> str:
    """``doc`` with every marked table rendered again from its records in ``folder``."""
    def one(m: re.Match[str]) -> str:
        kind, names = m["kind"], m["record"].split()
        if kind not in RENDERERS and kind not in ROWS:
            raise records.RecordError(f"unknown table kind {kind!r} (one of {', '.join([*RENDERERS, *ROWS])})")
        if kind in RENDERERS and len(names) > 1:
            raise records.RecordError(f"a {kind} table renders one record, not {len(names)}")
        for name in names:
            if not (folder / name).is_file():
                raise records.RecordError(f"a generated table names {name}, which is not in {folder.name}/")
        recs = [records.load(folder / name) for name in names]
        body = ROWS[kind](recs) if kind in ROWS else RENDERERS[kind](recs[0])
        return f"<!-- table: {kind} {m['record']} -->\n{body}\n<!-- /table -->"

    return MARK.sub(one, doc)


def main(argv: list[str] | None = None) -> int:
    """Rewrite the generated tables of docs/*.md; print the files that changed."""
    del argv
    for path in sorted(DOCS.glob("*.md")):
        text = path.read_text()
        new = refresh(text)
        if new != text:
            path.write_text(new)
            print(f"rewrote the generated tables of {path.relative_to(records.ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
