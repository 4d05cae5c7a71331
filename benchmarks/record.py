"""``--record FILE.json`` for every benchmark: what it printed, kept as a result record.

A benchmark prints Markdown tables. Run with ``--record results/bench_sim.json`` (any path), it
also writes a record (``experiments.records``) of the printed text and of each table as rows,
so docs/results.md is made from what was measured, with the machine, the commit and the date.
"""

from __future__ import annotations

import contextlib
import io
import sys
from collections.abc import Callable
from typing import Any

from experiments import records


def tables(text: str) -> list[dict[str, Any]]:
    """Each Markdown table in ``text``: its heading (the last ``#`` line above it), columns and rows."""
    out: list[dict[str, Any]] = []
    heading, block = "", []
    for line in [*text.splitlines(), ""]:
        s = line.strip()
        if s.startswith("|"):
            block.append([c.strip() for c in s.strip("|").split("|")])
            continue
        if len(block) >= 2:
            cols, body = block[0], [r for r in block[2:] if len(r) == len(block[0])]
            out.append({"heading": heading, "columns": cols, "rows": [dict(zip(cols, r, strict=True)) for r in body]})
        block = []
        if s.startswith("#"):
            heading = s.lstrip("#").strip()
    return out


class _Tee(io.TextIOBase):
    def __init__(self, out: Any) -> None:
        self.out, self.buf = out, io.StringIO()

    def write(self, s: str) -> int:
        self.buf.write(s)
        return self.out.write(s)

    def flush(self) -> None:
        self.out.flush()


def run(main: Callable[[], Any], kind: str, what: str) -> None:
    """Run a benchmark's ``main``; with ``--record PATH`` in argv, write what it printed as a record."""
    argv = list(sys.argv)
    path = None
    if "--record" in argv:
        i = argv.index("--record")
        if i + 1 >= len(argv):
            sys.exit("--record needs a file name")
        path = argv[i + 1]
        sys.argv = argv[:i] + argv[i + 2 :]
    tee = _Tee(sys.stdout)
    with contextlib.redirect_stdout(tee):
        main()
    if path is not None:
        text = tee.buf.getvalue()
        records.write(path, {"printed": text, "tables": tables(text)}, kind, what, argv=argv)
        print(f"wrote {path}")
