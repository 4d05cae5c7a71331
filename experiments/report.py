"""One report from the result folders: the reproduce tables and every study, with their figures,
the hardware and the time each took, as Markdown and as a self-contained HTML page."""

from __future__ import annotations

import datetime as dt
import json
import shutil
from pathlib import Path
from typing import Any

import markdown as md

from experiments.reporting import hardware
from sim.errors import SpiroflowError
from sim.limits import STUDIES

HTML_STYLE = """
body { font-family: system-ui, sans-serif; max-width: 60rem; margin: 2rem auto; padding: 0 1rem; color: #222; }
table { border-collapse: collapse; margin: 0.5rem 0 1rem; } th, td { border: 1px solid #ccc; padding: 0.25rem 0.6rem; }
th { background: #f3f3f3; } img { max-width: 100%; border: 1px solid #eee; } code { background: #f6f6f6; }
"""


class ReportError(SpiroflowError):
    """Nothing to report, or an unreadable result file."""


def _read(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ReportError(f"{path}: unreadable result file ({type(e).__name__})") from None


def find_results(roots: list[Path], out: Path) -> tuple[list[Path], list[Path]]:
    """(reproduce.json files, study.json files) under ``roots``, skipping the report folder itself."""
    out = out.resolve()
    repro, studies = [], []
    for root in roots:
        if not root.exists():
            raise ReportError(f"{root}: no such folder")
        for p in sorted(root.rglob("*.json")):
            if out in p.resolve().parents:
                continue
            if p.name == "reproduce.json":
                repro.append(p)
            elif p.name == "study.json":
                studies.append(p)
    return repro, studies


def _figure(src: Path, out: Path, name: str) -> str | None:
    if not src.is_file():
        return None
    (out / "img").mkdir(parents=True, exist_ok=True)
    dst = out / "img" / name
    shutil.copyfile(src, dst)
    return f"img/{name}"


def _entries(repro: list[Path], studies: list[Path]) -> list[dict[str, Any]]:
    """The results to report, read: reproductions first, then the studies in the paper's order."""
    entries: list[dict[str, Any]] = [{"kind": "reproduce", "path": p, "data": _read(p)} for p in repro]
    order = {s: i for i, s in enumerate(STUDIES)}
    loaded = [(p, _read(p)) for p in studies]
    loaded.sort(key=lambda x: (order.get(str(x[1].get("study")), 99), str(x[0])))
    return entries + [{"kind": "study", "path": p, "data": d} for p, d in loaded]


def build_report(roots: list[str | Path], out_dir: str | Path) -> dict[str, Any]:
    """Gather every reproduce and study result under ``roots`` into ``report.md`` and ``report.html``.

    Returns:
        A summary: what was found (paths, study names, times) and the two report paths.
    """
    out = Path(out_dir)
    repro, studies = find_results([Path(r) for r in roots], out)
    if not repro and not studies:
        raise ReportError(f"no reproduce.json or study.json under {', '.join(map(str, roots))}; "
                          "run `spiroflow reproduce` or `spiroflow study` first")
    out.mkdir(parents=True, exist_ok=True)
    hw = hardware()
    parts = [
        "# spiroflow report", "",
        f"Made {dt.datetime.now().strftime('%Y-%m-%d %H:%M')} on {hw['cores']} cores ({hw['cpu']}), "
        f"{hw['system']}, Python {hw['python']}. Each section states the machine and time of its own run.", "",
        "| result | folder | wall time |", "| --- | --- | --- |",
    ]
    entries = _entries(repro, studies)
    for e in entries:
        d = e["data"]
        label = "reproduce" if e["kind"] == "reproduce" else f"study `{d.get('study')}`"
        wall = d.get("wall_s")
        parts.append(f"| {label} | `{e['path'].parent}` | {'–' if wall is None else f'{wall:.0f} s'} |")
    parts.append("")
    summary: list[dict[str, Any]] = []
    for k, e in enumerate(entries):
        folder = e["path"].parent
        d = e["data"]
        if e["kind"] == "reproduce":
            text = (folder / "reproduce.md").read_text() if (folder / "reproduce.md").is_file() else ""
            parts += ["# Reproduction of the paper's tables", "", _demote(text), ""]
            steps = (d.get("main", {}).get("by_steps") or [{}])[0].get("steps")
            fig = _figure(folder / "main" / f"steps_{steps}" / "eval.png", out, f"{k:02d}_reproduce_map.png")
            if fig:
                parts += [f"![the main result's map of successes over R_val]({fig})", ""]
            summary.append({"kind": "reproduce", "path": str(e["path"]), "wall_s": d.get("wall_s")})
            continue
        name = d.get("study", "?")
        text = (folder / "study.md").read_text() if (folder / "study.md").is_file() else ""
        fig = _figure(folder / "study.png", out, f"{k:02d}_{name}.png")
        parts += [_demote(text)]
        if fig:
            parts += ["", f"![study {name}]({fig})", ""]
        parts += [f"Source: `{e['path']}`.", ""]
        summary.append({"kind": "study", "study": name, "path": str(e["path"]), "wall_s": d.get("wall_s")})
    text = "\n".join(parts)
    (out / "report.md").write_text(text)
    body = md.markdown(text, extensions=["tables"])
    (out / "report.html").write_text(
        f"<!doctype html><html><head><meta charset='utf-8'><title>spiroflow report</title>"
        f"<style>{HTML_STYLE}</style></head><body>{body}</body></html>")
    return {"report_md": str(out / "report.md"), "report_html": str(out / "report.html"), "results": summary}


def _demote(text: str) -> str:
    """Sub-reports' headings one level down, under the report's own title."""
    return "\n".join(("#" + line) if line.startswith("#") else line for line in text.splitlines())
