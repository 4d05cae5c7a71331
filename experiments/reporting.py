"""What every experiment's output shares: success as a percentage with its interval, the machine
that ran it, JSON-safe copies, headless figures, and the log callback type."""

from __future__ import annotations

import hashlib
import json
import os
import platform
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import matplotlib.pyplot as plt  # noqa: F401  (``from experiments.reporting import plt``: see __getattr__)

def __getattr__(name: str) -> Any:
    """``plt``: matplotlib's pyplot, headless (experiments write PNG files, never open windows). Loaded
    on first use, not with this module: pyplot takes half a second, and every command line and
    record that needs none of it (``spiroflow --help``, a refused argument) would pay for it."""
    if name == "plt":
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot

        return matplotlib.pyplot
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


Log = Callable[[str], None]
"""Where an experiment reports its progress in words (``print`` by default)."""
Progress = Callable[[int], None]
"""Called with the number of rollouts finished since the last call."""
PhaseProgress = Callable[[str, int, int], None]
"""``(phase, done, total)``: a pipeline's progress in its current phase."""


def phase_counter(phase: str, total: int, progress: PhaseProgress | None) -> Progress:
    """A rollout-count callback (:data:`Progress`) that reports ``(phase, done, total)``."""
    done = [0]

    def tick(k: int) -> None:
        done[0] += k
        if progress is not None:
            progress(phase, done[0], total)
    return tick


def pct(r: dict[str, Any]) -> str:
    """A success-rate record (``rate``: n, success_rate, ci95) as "12.3 % (10.1–14.8)"; "–" when empty."""
    if not r.get("n"):
        return "–"
    lo, hi = r["ci95"]
    return f"{100 * r['success_rate']:.1f} % ({100 * lo:.1f}–{100 * hi:.1f})"


def jsonable(x: Any) -> Any:
    """A copy of ``x`` that ``json.dumps`` accepts (paths, numpy scalars and the like as strings)."""
    return json.loads(json.dumps(x, default=str))


def file_identity(path: str | Path) -> dict[str, str]:
    """An input file as a record names it: its file name and SHA-256, never a machine's path."""
    p = Path(path)
    return {"file": p.name, "sha256": hashlib.sha256(p.read_bytes()).hexdigest()}


def hardware() -> dict[str, Any]:
    """What ran it: CPU model and count, OS, Python (stated beside every timing).

    ``cpu_id`` (family and model) and ``simd`` say more than a virtual machine's model name (often
    just "AMD EPYC"): two CPUs of one name with different vector units round the policy's float
    arithmetic differently, and a few chaotic rollouts at the edge of a grasp flip with those bits."""
    info: dict[str, str] = {}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, val = line.partition(":")
            info.setdefault(key.strip(), val.strip())  # the first processor's
    except OSError:
        pass
    cpu = info.get("model name") or platform.processor() or ""
    flags = set(info.get("flags", "").split())
    out: dict[str, Any] = {"cpu": cpu, "cores": os.cpu_count(), "system": f"{platform.system()} {platform.release()}",
                           "python": platform.python_version()}
    if "cpu family" in info:
        out["cpu_id"] = f"family {info['cpu family']} model {info.get('model', '?')}"
        out["simd"] = sorted(flags & {"avx2", "avx512f", "avx512_bf16", "amx_tile"})
    return out


def write_result(r: dict[str, Any], out_dir: str | Path, stem: str, md: str, plot: Callable[[dict[str, Any], Path], None],
                 log: Log = print) -> None:
    """STEM.json (all of ``r``), STEM.md (``md``) and STEM.png (``plot(r, path)``) under ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{stem}.json").write_text(json.dumps(jsonable(r), indent=1))
    (out / f"{stem}.md").write_text(md + "\n")
    plot(r, out / f"{stem}.png")
    log(f"wrote {out}/{stem}.json, {stem}.md, {stem}.png")
