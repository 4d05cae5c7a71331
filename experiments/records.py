"""Result records: one JSON file per measurement, each with the same envelope.

Every command that measures something writes its result as a record. A record is the command's own
result (its keys unchanged, so the code that reads a coverage or a reproduce result reads a record
as it is) plus one ``record`` block that says where the numbers came from:

* ``kind`` (coverage, reproduce, study, basin, ...) and ``what`` (one sentence);
* ``command``: the command line, with every path reduced to its file name;
* ``commit``: the git commit of the code that ran (``dirty`` when the checkout had changes);
* ``machine``: CPU model, cores, torch threads, OS and Python;
* ``date``: when it was written (UTC, ISO 8601);
* ``inputs``: each input file by name and SHA-256, never by a machine's path.

The records the documentation quotes live in ``results/`` at the repository root. ``spiroflow
report`` builds docs/results.md from them, and the README's table is generated from them too.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import re
import shlex
import subprocess
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from experiments.reporting import file_identity, hardware, jsonable
from sim.errors import SpiroflowError

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "results"
"""The records that docs/ and the README quote."""
VERSION = 1
ENVELOPE_KEYS = ("version", "kind", "what", "command", "commit", "dirty", "machine", "date", "inputs")


class RecordError(SpiroflowError):
    """A record that is unreadable or lacks its envelope."""


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, timeout=10, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def commit() -> tuple[str | None, bool]:
    """(HEAD's commit, whether tracked files differ from it); (None, False) outside a git checkout."""
    head = _git("rev-parse", "HEAD")
    if head is None:
        return None, False
    return head, bool(_git("status", "--porcelain", "--untracked-files=no"))


def command_line(argv: list[str] | None = None) -> str:
    """The command as typed, every absolute path reduced to its name (records never hold a machine's paths)."""
    args = list(sys.argv if argv is None else argv)
    if args and args[0].endswith(("spiroflow", "__main__.py")):
        args[0] = "spiroflow"
    elif args and args[0].endswith(".py"):  # python -m benchmarks.x: argv[0] is the module's file
        rel = Path(args[0]).resolve()
        mod = rel.relative_to(ROOT).with_suffix("") if ROOT in rel.parents else Path(rel.stem)
        args[0] = "python -m " + ".".join(mod.parts)
    out = [a if a.startswith("python -m ") else (Path(a).name if os.path.isabs(a) else a) for a in args]
    return " ".join(a if a.startswith("python -m ") else shlex.quote(a) for a in out)


def machine() -> dict[str, Any]:
    """hardware() plus the torch threads a run used (when torch is loaded)."""
    m = hardware()
    torch = sys.modules.get("torch")
    m["torch_threads"] = torch.get_num_threads() if torch is not None else None
    return m


def envelope(kind: str, what: str, inputs: Iterable[str | Path] = (), argv: list[str] | None = None,
             code: tuple[str | None, bool] | None = None) -> dict[str, Any]:
    """The ``record`` block of a measurement made now, by this process (``code``: the commit and
    dirty flag when the measurement started, :func:`commit`; default: now)."""
    head, dirty = code if code is not None else commit()
    return {"version": VERSION, "kind": kind, "what": what, "command": command_line(argv), "commit": head,
            "dirty": dirty, "machine": machine(), "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
            "inputs": [file_identity(p) for p in inputs]}


def stamp(result: dict[str, Any], kind: str, what: str, inputs: Iterable[str | Path] = (),
          argv: list[str] | None = None, code: tuple[str | None, bool] | None = None) -> dict[str, Any]:
    """``result`` with its ``record`` block, as a JSON-safe dict; a machine path anywhere in it (a
    checkpoint's training-data path, say) is reduced to its file name."""
    return {**without_paths(jsonable(result)), "record": envelope(kind, what, inputs, argv, code)}


def without_paths(x: Any) -> Any:
    """``x`` with every machine path (see :func:`problems`) reduced to its name, also where a string
    holds one among other words (a benchmark's printed text)."""
    if isinstance(x, str):
        return MACHINE_PATH.sub(lambda m: Path(m[0]).name, x)
    if isinstance(x, dict):
        return {k: without_paths(v) for k, v in x.items()}
    if isinstance(x, list):
        return [without_paths(v) for v in x]
    return x


def write(path: str | Path, result: dict[str, Any], kind: str, what: str, inputs: Iterable[str | Path] = (),
          argv: list[str] | None = None, code: tuple[str | None, bool] | None = None) -> Path:
    """Write ``result`` as a record at ``path`` (atomically: a kill leaves the old file or the new one)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".partial")
    tmp.write_text(json.dumps(stamp(result, kind, what, inputs, argv, code), indent=1) + "\n")
    os.replace(tmp, p)
    return p


def stamp_file(path: str | Path, kind: str, what: str, inputs: Iterable[str | Path] = (),
               argv: list[str] | None = None, code: tuple[str | None, bool] | None = None) -> Path:
    """Turn a result file a library function wrote into a record in place."""
    p = Path(path)
    try:
        result = json.loads(p.read_text())
    except (OSError, ValueError) as e:
        raise RecordError(f"{p.name}: unreadable result file ({type(e).__name__})") from None
    result.pop("record", None)
    return write(p, result, kind, what, inputs, argv, code)


def problems(rec: Any) -> list[str]:
    """What is wrong with a record's envelope (empty when it is sound)."""
    if not isinstance(rec, dict) or not isinstance(rec.get("record"), dict):
        return ["no record block"]
    env = rec["record"]
    out = [f"no '{k}'" for k in ENVELOPE_KEYS if k not in env]
    if env.get("commit") is not None and (len(str(env["commit"])) != 40):
        out.append("commit is not a 40-digit hash")
    for ident in env.get("inputs") or []:
        if "/" in str(ident.get("file", "/")) or len(str(ident.get("sha256", ""))) != 64:
            out.append(f"input {ident!r} is not a file name with its SHA-256")
    if _has_abs_path(rec):
        out.append("holds an absolute path")
    return out


MACHINE_PREFIXES = ("/home/", "/work/", "/tmp/", "/root/", "/Users/")
"""Where a path on some machine starts, which a record never holds."""
MACHINE_PATH = re.compile(r"(?<![\w.~/])(?:" + "|".join(map(re.escape, MACHINE_PREFIXES)) + r")[^\s'\"`,;()]*")
"""Such a path, at the start of a string or after a space or punctuation."""


def _has_abs_path(x: Any) -> bool:
    if isinstance(x, str):
        return MACHINE_PATH.search(x) is not None
    if isinstance(x, dict):
        return any(_has_abs_path(v) for v in x.values())
    if isinstance(x, list):
        return any(_has_abs_path(v) for v in x)
    return False


def load(path: str | Path) -> dict[str, Any]:
    """A record, checked: RecordError names the file and what is wrong."""
    p = Path(path)
    try:
        rec = json.loads(p.read_text())
    except (OSError, ValueError) as e:
        raise RecordError(f"{p.name}: unreadable record ({type(e).__name__})") from None
    bad = problems(rec)
    if bad:
        raise RecordError(f"{p.name}: not a result record: " + "; ".join(bad))
    return rec


def load_all(folder: str | Path = RESULTS) -> dict[str, dict[str, Any]]:
    """Every record in ``folder`` by file name, sorted."""
    return {p.name: load(p) for p in sorted(Path(folder).glob("*.json"))}


def result(name: str, folder: str | Path = RESULTS) -> dict[str, Any]:
    """The record ``name`` in ``folder`` (e.g. ``result("coverage_seed0.json")``)."""
    return load(Path(folder) / name)
