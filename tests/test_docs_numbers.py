"""Every success rate quoted with its interval in docs/ is one that a result record holds.

A rate with its 95 % interval ("21.6 % (19.2–24.3)") is specific enough that a match is not chance:
the test reads every such triple in docs/*.md and looks it up among the rates of every record in
results/. The few measured before records existed, whose runs were not kept, are listed in
tests/unrecorded_numbers.txt; that list may only shrink (a listed number that is now recorded, or
no longer quoted, fails the test too, so the list stays true).
"""

import re
from pathlib import Path
from typing import Any

from experiments import records

ROOT = Path(__file__).resolve().parent.parent
QUOTED = re.compile(r"(\d+\.\d) ?% \((?:95 % CI )?(\d+\.\d)[–-](\d+\.\d)")
Triple = tuple[float, float, float]


def recorded_rates(x: Any, out: set[Triple] | None = None) -> set[Triple]:
    """Every (rate, low, high) [%] in a record, rounded to 0.1 as the docs print them."""
    out = set() if out is None else out
    if isinstance(x, dict):
        r = x.get("success_rate", x.get("rate", x.get("share")))
        if isinstance(x.get("ci95"), list) and isinstance(r, int | float) and not isinstance(r, bool):
            lo, hi = x["ci95"]
            out.add((round(100 * r, 1), round(100 * lo, 1), round(100 * hi, 1)))
        for v in x.values():
            recorded_rates(v, out)
    elif isinstance(x, list):
        for v in x:
            recorded_rates(v, out)
    return out


def quoted(text: str) -> list[Triple]:
    return [(float(a), float(b), float(c)) for a, b, c in QUOTED.findall(text)]


def _listed() -> set[tuple[str, Triple]]:
    out = set()
    for line in (ROOT / "tests" / "unrecorded_numbers.txt").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            name, rest = (p.strip() for p in line.split("|", 1))
            out.add((name, quoted(rest)[0]))
    return out


def test_every_rate_quoted_in_the_docs_is_in_a_record():
    have: set[Triple] = set()
    for rec in records.load_all().values():
        recorded_rates(rec, have)
    found = {(p.name, t) for p in sorted((ROOT / "docs").glob("*.md")) if p.name != "results.md"
             for t in quoted(p.read_text())}
    assert len(found) > 100  # the docs do quote rates; the pattern reads them
    missing = {(name, t) for name, t in found if t not in have}
    listed = _listed()
    assert not missing - listed, f"quoted in docs/ but in no record in results/: {sorted(missing - listed)}"
    assert not listed - missing, f"tests/unrecorded_numbers.txt lists what is recorded or no longer quoted: " \
                                 f"{sorted(listed - missing)}"


def test_the_check_reads_a_quoted_rate():
    assert quoted("one sample 21.6 % (19.2–24.3), then 40.1 % (95 % CI 37.1-43.2)") == [
        (21.6, 19.2, 24.3), (40.1, 37.1, 43.2)]
    assert (21.6, 19.2, 24.3) in recorded_rates(records.load(records.RESULTS / "reproduce_tightened_seed0.json"))
