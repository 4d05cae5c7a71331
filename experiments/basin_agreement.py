"""How far one measured grasp predicts the next: the same demo replayed at two nearby targets.

A basin policy ranks its demos at a target by the outcomes measured near it (``policy.basins``).
That can only be as good as the outcomes are smooth in the target: if a demo that grasps here
misses 1 mm away, no estimate from neighbours picks it reliably. This reads a basin checkpoint's
measurements (the ring of offsets and every learnt try) and, for every pair of replays of the same
demo, asks: when one of the two grasped, did the other, as a function of the distance between
their targets. No rollouts: it reads what the policy holds. Writes the record ``DIR/basin_agreement.json``.

    python -m experiments.basin_agreement --policy policy/assets/basin.pt -o DIR
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from experiments import records
from sim.errors import SpiroflowError, UsageError

WHAT = "Whether a demo that grasps at one target grasps at a nearby one, by the distance between them"
EDGES_MM = (0.0, 1.0, 2.0, 3.0, 5.0, 8.0, 12.0, 20.0)
"""Distance bins between the two targets [mm]."""


def pair_counts(offs: np.ndarray, outs: np.ndarray, edges_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Over the pairs of one demo's measured replays (offsets (P, 2) [m], outcomes (P,), NaN: none)
    in each distance bin of ``edges_m`` (B+1,): (pairs where both grasped (B,), pairs where exactly
    one did (B,))."""
    keep = ~np.isnan(outs)
    o, s = offs[keep], outs[keep] > 0.5
    iu = np.triu_indices(len(s), 1)
    d = np.sqrt(((o[:, None] - o[None]) ** 2).sum(-1))[iu]  # (pairs,)
    both, one = (s[:, None] & s[None])[iu], (s[:, None] ^ s[None])[iu]
    b = np.digitize(d, edges_m) - 1
    inside = (b >= 0) & (b < len(edges_m) - 1)
    nb = len(edges_m) - 1
    return (np.bincount(b[inside], both[inside], nb).astype(int), np.bincount(b[inside], one[inside], nb).astype(int))


def run(policy_path: str | Path) -> dict[str, Any]:
    from policy.basin_grow import parent_demos  # torch loads here, not when the docs render the record
    from policy.policy import load

    pol = load(policy_path)
    if pol.kind != "basin" or pol.basins is None or pol.memory is None:
        raise UsageError(f"{policy_path} is a {pol.kind} policy; this reads a basin policy's measurements")
    offs, outs = pol.basins
    # The demos' own rows only: a mirror row repeats its demo's measurements, mirrored.
    m = parent_demos(pol)
    edges = np.array(EDGES_MM) / 1000
    both, one = np.zeros(len(edges) - 1, dtype=int), np.zeros(len(edges) - 1, dtype=int)
    for j in range(m):
        b, o = pair_counts(offs[j], outs[j], edges)
        both, one = both + b, one + o
    rows = []
    for lo, hi, b, o in zip(EDGES_MM[:-1], EDGES_MM[1:], both, one, strict=True):
        # P(the other grasped | one did), each grasp of a pair counted once: 2·both / (2·both + one). The
        # pairs share replays, so they are not independent draws: a share, with no interval.
        rows.append({"from_mm": lo, "to_mm": hi, "pairs_both": int(b), "pairs_one": int(o),
                     "other_grasps": 2 * int(b) / (2 * int(b) + int(o)) if b + o else None})
    return {"policy": Path(policy_path).name, "demos": m, "replays": int((~np.isnan(outs[:m])).sum()), "rows": rows}


def markdown(r: dict[str, Any]) -> str:
    """The record as a table: the chance that a grasp's neighbour grasps, by distance."""
    out = ["| distance between the two targets | pairs with a grasp | the other grasps too |", "| --- | --- | --- |"]
    for row in r["rows"]:
        g = row["other_grasps"]
        cell = "–" if g is None else f"{100 * g:.1f} %"
        out.append(f"| {row['from_mm']:g}–{row['to_mm']:g} mm | {row['pairs_both'] + row['pairs_one']} | {cell} |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.basin_agreement", description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", required=True, help="a basin checkpoint (--model basin, improved or not)")
    ap.add_argument("-o", "--output", required=True, metavar="DIR")
    a = ap.parse_args(argv)
    try:
        code = records.commit()
        res = run(a.policy)
    except (SpiroflowError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    path = records.write(Path(a.output) / "basin_agreement.json", res, "basin_agreement", WHAT, [a.policy],
                         argv=None if argv is None else [__file__, *argv], code=code)
    print(markdown(res))
    print(f"record: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
