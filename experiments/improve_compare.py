"""Improvement runs compared target by target: did a variant (robust keeping, M > 1, weighted
demos, another start) grasp more of the same evaluation targets than a reference?

Each round of ``spiroflow improve`` measures one open-loop sample over the same uniform R_val
targets (the evaluation seed) and keeps, per target, whether it grasped (``eval.json``'s
``hits``). Two such measurements on the same targets compare by the exact McNemar test on the
targets where they disagree; that is far sharper than two overlapping intervals.

    .venv/bin/python -m experiments.improve_compare --ref plain=runs/a:0 robust=runs/b:0 \\
        [--pair "round 3, seed 1=runs/a:2/seed1" "start, seed 1=runs/a:start/seed1"] -o RECORD.json

``DIR:ROUND`` names a round's measurement (``start`` for the starting policy's), and
``DIR:ROUND/seedS`` or ``/band`` the ``--curve`` and ``--confirm-seed`` measurements beside it; a
``spiroflow eval`` record is named by its path (``DIR/eval.json``). The record lists,
for each variant against the reference: both rates, the targets won and lost, and the two-sided
p-value.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from data.stats import wilson_interval
from experiments import records
from policy.check import paired_p
from sim.errors import SpiroflowError, UsageError


class CompareError(SpiroflowError):
    """A measurement that is missing, or two that were not made on the same targets."""


MEASURES = {"": "", "band": "_band"}
"""``DIR:ROUND/WHICH``: the round's main measurement, or the ``--curve`` band one beside it; ``/seedS``
names the R_val measurement of seed S (``--curve``'s other evaluation seed, or ``--confirm-seed``)."""


def eval_file(spec: str) -> Path:
    """``DIR:ROUND`` (or ``DIR:start``), optionally ``/seedS`` or ``/band`` -> that measurement's file;
    a path ending in ``.json`` (``spiroflow eval -o DIR``'s ``eval.json``) is that file."""
    if spec.endswith(".json"):
        if not Path(spec).is_file():
            raise CompareError(f"{spec}: no such measurement")
        return Path(spec)
    where, _, rest = spec.rpartition(":")
    rnd, _, which = rest.partition("/")
    seed = which[4:] if which.startswith("seed") else ""
    if not where or not (rnd == "start" or rnd.isdigit()) or not (which in MEASURES or seed.isdigit()):
        raise UsageError(f"{spec!r}: expected DIR:ROUND (a round number, or start), optionally /seedS or /band")
    stem = "start_eval" if rnd == "start" else f"round_{rnd}/eval"
    suffix = MEASURES[which] if which in MEASURES else f"_seed{int(seed)}"
    path = Path(where) / f"{stem}{suffix}.json"
    if not path.is_file():
        raise CompareError(f"{spec}: no measurement at {path}")
    return path


def _hits(path: Path) -> tuple[np.ndarray, tuple[Any, ...]]:
    e = json.loads(path.read_text())
    if "hits" not in e and "trials" in e:  # spiroflow eval's own record: each target's verdict in its trial
        e["hits"] = [t["success"] for t in e["trials"]]
    if "hits" not in e:
        raise CompareError(f"{path}: made before measurements kept their per-target hits; delete it and resume "
                           "the run to measure it again")
    return np.asarray(e["hits"], dtype=bool), (e.get("n"), e.get("seed"), e.get("region"), e.get("steps"))


def basin_of(eval_path: Path) -> dict[str, Any] | None:
    """The basin measured beside a measurement (``--basin``), or None."""
    b = eval_path.parent / ("start_basin.json" if eval_path.name.startswith("start_") else "basin.json")
    if eval_path.stem not in ("eval", "start_eval"):  # the basin belongs to the main measurement
        return None
    if not b.is_file():
        return None
    got = json.loads(b.read_text())
    return {k: got[k] for k in ("n", "grasps", "share", "ci95")}


def compare(ref: Path, other: Path) -> dict[str, Any]:
    """``other`` against ``ref`` on their common targets: both rates, targets won and lost, the
    two-sided exact McNemar p-value, and each one's basin where it was measured."""
    a, set_a = _hits(other)
    b, set_b = _hits(ref)
    if set_a != set_b:
        raise CompareError(f"{other} and {ref} were measured on different targets ({set_a} against {set_b})")
    won, lost = int(np.sum(a & ~b)), int(np.sum(b & ~a))
    p = min(1.0, 2 * min(paired_p(lost, won), paired_p(won, lost)))
    rate = lambda h: {"n": len(h), "success_rate": float(h.mean()), "ci95": list(wilson_interval(float(h.sum()), len(h)))}  # noqa: E731
    return {"rate": rate(a), "ref_rate": rate(b), "won": won, "lost": lost, "p_two_sided": p,
            "basin": basin_of(other), "ref_basin": basin_of(ref)}


def _named(spec: str) -> tuple[str, Path]:
    name, _, where = spec.partition("=")
    if not name or not where:
        raise UsageError(f"{spec!r}: each measurement is NAME=DIR:ROUND")
    return name, eval_file(where)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.improve_compare", description=__doc__.split("\n\n")[0])
    ap.add_argument("--ref", metavar="NAME=DIR:ROUND", help="the reference of the positional measurements")
    ap.add_argument("variants", nargs="*", metavar="NAME=DIR:ROUND", help="the measurements compared with --ref")
    ap.add_argument("--pair", nargs=2, action="append", default=[], metavar=("NAME=DIR:ROUND", "REF=DIR:ROUND"),
                    help="one more comparison, with its own reference (repeatable)")
    ap.add_argument("-o", "--output", required=True, metavar="RECORD.json")
    a = ap.parse_args(argv)
    try:
        if bool(a.ref) != bool(a.variants) or not (a.variants or a.pair):
            raise UsageError("give --ref with the measurements compared to it, or --pair VARIANT REF")
        pairs = [(v, a.ref) for v in a.variants] + [tuple(p) for p in a.pair]
        named = [(_named(v), _named(r)) for v, r in pairs]
        rows = [{"variant": vn, "against": rn, **compare(rp, vp)} for (vn, vp), (rn, rp) in named]
    except SpiroflowError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    inputs = sorted({p for pair in named for _, p in pair})
    records.write(a.output, {"comparisons": rows}, "improve_compare",
                  "Improvement runs compared target by target on the same evaluation targets (exact McNemar)",
                  inputs, argv=None if argv is None else [__file__, *argv])
    for r in rows:
        print(f"{r['variant']} against {r['against']}: {100 * r['rate']['success_rate']:.1f} % against "
              f"{100 * r['ref_rate']['success_rate']:.1f} %, won {r['won']}, lost {r['lost']}, p = {r['p_two_sided']:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
