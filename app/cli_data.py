"""CLI subcommands for demonstrations: ``dataset ...``, ``demos generate`` and ``coverage``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from tqdm import tqdm

from app import cli_refine
from app.cli_args import POLICY_HELP, float_in, int_in, physics_args, physics_cfg, policy_arg, seed_int
from data import dataset
from data.demo import QUALITIES
from data.expert import ExpertConfig, ExpertResult
from data.generate import DEMO_ROBUST_M, generate_demos
from data.region import REGIONS, TRAINING_BAND, region
from data.schedule_family import FAMILIES
from sim import ObjectSpec, SimConfig
from sim.errors import UsageError
from sim.limits import DEFAULT_OBJECT, MAX_TARGETS


def _emit(payload: dict[str, Any], as_json: bool, lines: list[str]) -> None:
    print(json.dumps(payload) if as_json else "\n".join(lines))


# -- library functions (tests call these) --------------------------------------------------------
def dataset_info(path: str | Path | None = None) -> dict[str, Any]:
    """Summary of a dataset (default: the shipped one) as a JSON-ready dict."""
    p = Path(path) if path is not None else dataset.DEFAULT_DATASET
    ds = dataset.read(p)
    demos = [
        {
            "name": d.name, "target": list(d.target), "duration_s": d.duration_s, "num_samples": d.num_samples,
            "object": d.obj.to_dict(), "source": d.source, "success": d.success,
            "in_training_region": bool(TRAINING_BAND.contains(*d.target)),
            "quality": d.quality, "tags": list(d.tags), "note": d.note,
        }
        for d in ds.demos
    ]
    return {
        "path": str(p), "default": path is None, "num_demos": len(ds), "total_samples": sum(d.num_samples for d in ds.demos),
        "masks": {k: len(v) for k, v in ds.masks.items()},
        "training_region": TRAINING_BAND.name, "training_region_share": TRAINING_BAND.share(),
        "demos_in_training_region": sum(d["in_training_region"] for d in demos),
        "success_rate": (sum(d.success for d in ds.demos) / len(ds)) if len(ds) else None,
        "quality": {q: sum(d.quality == q for d in ds.demos) for q in QUALITIES},
        "f_max_n": ds.cfg.f_max_n, "created_by": ds.created_by, "size_bytes": p.stat().st_size,
        "targets": [d["target"] for d in demos], "demos": demos,
    }


def _info_lines(info: dict[str, Any]) -> list[str]:
    lines = [
        f"{info['path']}{' (the shipped default dataset)' if info['default'] else ''}",
        f"  demos: {info['num_demos']} ({info['total_samples']} samples), masks: "
        + (", ".join(f"{k}={v}" for k, v in info["masks"].items()) or "none"),
        f"  training region '{info['training_region']}': {100 * info['training_region_share']:.2f} % of R_val; "
        f"{info['demos_in_training_region']} demos inside",
        f"  F_max {info['f_max_n']} N, {info['size_bytes'] / 1e6:.2f} MB, written by {info['created_by']}",
        "  labels: " + ", ".join(f"{k} {v}" for k, v in info["quality"].items()),
        "",
        f"  {'demo':<9} {'x [m]':>8} {'z [m]':>8} {'T [s]':>6} {'samples':>7}  {'object':<14} {'source':<7} "
        f"{'success':<7}  label",
    ]
    for d in info["demos"]:
        obj = f"{d['object']['shape']}:{d['object']['size']}"
        label = " ".join([d["quality"], *(f"#{t}" for t in d["tags"])]) + (f" — {d['note']}" if d["note"] else "")
        lines.append(
            f"  {d['name']:<9} {d['target'][0]:>8.4f} {d['target'][1]:>8.4f} {d['duration_s']:>6.2f} "
            f"{d['num_samples']:>7}  {obj:<14} {d['source']:<7} {d['success']!s:<7}  {label}"
        )
    return lines


def _expert_bar(total: int, desc: str, unit: str) -> tuple[tqdm, Any]:
    bar = tqdm(total=total, desc=desc, unit=unit, dynamic_ncols=True)
    stats = {"ok": 0, "done": 0, "rollouts": 0}

    def on_target(res: ExpertResult) -> None:
        stats["done"] += 1
        stats["ok"] += int(res.success)
        stats["rollouts"] += res.rollouts
        bar.set_postfix(grasped=f"{stats['ok']}/{stats['done']}", rollouts=stats["rollouts"])
        if unit == "target" or res.success:
            bar.update(1)

    return bar, on_target


# -- handlers ----------------------------------------------------------------------------------
def _cmd_info(a: argparse.Namespace) -> None:
    info = dataset_info(a.file)
    _emit(info, a.json, _info_lines(info))


def _cmd_validate(a: argparse.Namespace) -> None:
    ds = dataset.validate(a.file)
    payload = {"path": str(a.file), "valid": True, "num_demos": len(ds)}
    _emit(payload, a.json, [f"{a.file}: valid spiroflow dataset, {len(ds)} demos, every field checked"])


def _cmd_export(a: argparse.Namespace) -> None:
    files = dataset.export_csv(a.file, a.output)
    _emit({"files": [str(f) for f in files]}, a.json, [f"wrote {len(files) - 1} demo CSVs and {files[0]}"])


def _cmd_label(a: argparse.Namespace) -> None:
    if a.quality is None and not a.tag and not a.untag and a.note is None:
        raise UsageError("say what to change: --quality, --tag, --untag or --note")
    d = dataset.label(a.file, a.demo, a.quality, a.tag, a.untag, a.note)
    _emit({"name": d.name, "quality": d.quality, "tags": list(d.tags), "note": d.note}, a.json,
          [f"{a.file}: {d.name} is {d.quality}" + (f", tags {', '.join(d.tags)}" if d.tags else "")
           + (f"; note: {d.note}" if d.note else "")])


def _cmd_export_lerobot(a: argparse.Namespace) -> None:
    from data.lerobot import export_lerobot

    info = export_lerobot(a.file, a.output)
    _emit({"path": a.output, **info}, a.json,
          [f"wrote {a.output}: LeRobotDataset {info['codebase_version']}, {info['total_episodes']} episodes, "
           f"{info['total_frames']} frames at {info['fps']} Hz"])


def _cmd_import_lerobot(a: argparse.Namespace) -> None:
    from data.lerobot import import_lerobot

    names = import_lerobot(a.dir, a.output)
    _emit({"path": a.output, "num_demos": len(names)}, a.json, [f"wrote {a.output}: {len(names)} demos"])


def _cmd_merge(a: argparse.Namespace) -> None:
    if Path(a.output).resolve() in {Path(f).resolve() for f in a.files}:
        raise UsageError("the merged file must be new; it may not be one of the inputs")
    names = dataset.merge(a.files, a.output)
    _emit({"path": a.output, "num_demos": len(names)}, a.json, [f"wrote {a.output}: {len(names)} demos"])


def _cmd_delete(a: argparse.Namespace) -> None:
    left = dataset.delete(a.file, a.demos, a.output)
    dest = a.output or a.file
    _emit({"path": str(dest), "deleted": a.demos, "num_demos": len(left)}, a.json,
          [f"deleted {', '.join(a.demos)}; {dest} now has {len(left)} demos"])


def _expert_cfg(a: argparse.Namespace, stop_when_caged: bool) -> ExpertConfig:
    robust_mm = getattr(a, "robust_mm", 0.0)
    if not (0.0 <= robust_mm <= 30.0):
        raise UsageError(f"--robust-mm must be in 0..30 mm, got {robust_mm}")
    try:
        return ExpertConfig(iterations=a.iters, population=a.population, seed=a.seed, stop_when_caged=stop_when_caged,
                            elites=min(8, a.population), restarts=a.restarts, robust_m=robust_mm / 1000.0,
                            tighten=a.tighten, family=a.family)
    except ValueError as e:
        raise UsageError(str(e)) from None


def _cmd_generate(a: argparse.Namespace) -> None:
    reg = region(a.region)
    obj = ObjectSpec.parse(a.object)
    ecfg = _expert_cfg(a, False)
    cfg = physics_cfg(a, SimConfig())
    bar, cb = _expert_bar(a.n, f"expert demos in '{reg.name}'", "demo")
    with bar:
        s = generate_demos(a.output, a.n, reg, a.seed, obj, cfg=cfg, expert_cfg=ecfg,
                           n_threads=a.threads, on_target=cb)
    payload = {"path": str(s.path), "num_demos": len(s.names), "attempts": s.attempts,
               "failed_targets": s.failed_targets, "rollouts": s.rollouts, "wall_s": round(s.wall_s, 1),
               "region": reg.name, "region_share": reg.share()}
    _emit(payload, a.json, [
        f"wrote {s.path}: {len(s.names)} expert demos in region '{reg.name}' ({100 * reg.share():.2f} % of R_val)",
        f"  {s.attempts} targets tried, {len(s.failed_targets)} skipped (no grasp found), {s.rollouts} rollouts, "
        f"{s.wall_s:.0f} s",
    ])


def _cmd_extend(a: argparse.Namespace) -> None:
    from experiments.extend import Failures, check_compatible, extend
    from policy.policy import load

    source = Path(a.data) if a.data else dataset.DEFAULT_DATASET
    if Path(a.output).resolve() == source.resolve():
        raise UsageError("the extended dataset must be a new file (-o), not the source dataset")
    src = dataset.validate(source)  # a damaged source fails here, in one line, before the policy runs
    pol = load(a.policy)
    check_compatible(pol, src)
    reg = region(a.region)
    obj = ObjectSpec.parse(a.object)
    ecfg = _expert_cfg(a, False)
    n_cand = a.candidates or None
    probe = tqdm(desc="policy over candidate targets", unit="trial", dynamic_ncols=True, disable=a.json)
    found: dict[str, Any] = {}

    def on_candidates(f: Failures) -> None:
        probe.close()
        found.update(n=len(f.candidates), failed=int((~f.grasped).sum()))
        if not a.json:
            print(f"the policy failed at {found['failed']} of {found['n']} uniform targets in '{reg.name}'")

    bar, cb = _expert_bar(a.n, "expert demos where it failed", "demo")
    with bar:
        s = extend(pol, source, a.output, a.n, reg, a.seed, obj, n_cand, ecfg, a.threads, a.steps,
                   on_target=cb, on_candidates=on_candidates, progress=probe.update)
    payload = {"path": str(s.path), "source": str(s.source), "added": s.names, "num_added": len(s.names),
               "attempts": s.attempts, "failed_targets": s.failed_targets, "rollouts": s.rollouts,
               "wall_s": round(s.wall_s, 1), "resumed_with": s.resumed, "candidates": found}
    _emit(payload, a.json, [
        f"wrote {s.path}: {s.source.name} + {len(s.names)} expert demos where the policy failed"
        + (f" (resumed with {s.resumed} already made)" if s.resumed else ""),
        f"  {s.attempts} targets tried, {len(s.failed_targets)} the expert could not grasp, {s.rollouts} rollouts, "
        f"{s.wall_s:.0f} s",
    ])


def _cmd_coverage(a: argparse.Namespace) -> None:
    obj = ObjectSpec.parse(a.object)
    ecfg = _expert_cfg(a, True)
    cfg = physics_cfg(a, SimConfig())
    bar, cb = _expert_bar(a.n, "expert coverage", "target")
    with bar:
        from experiments.coverage import expert_coverage

        s = expert_coverage(a.output, a.n, a.seed, obj, cfg=cfg,
                            expert_cfg=ecfg, n_threads=a.threads, on_target=cb,
                            region=region(a.region))
    lo, hi = s["ci95"]
    where = "R_val" if a.region == "all" else f"region '{a.region}'"
    _emit(s, a.json, [
        f"expert grasps {100 * s['success_rate']:.1f} % of {where} (95 % CI {100 * lo:.1f}–{100 * hi:.1f} %, "
        f"n = {s['n']}); caged {100 * s['caged_rate']:.1f} %",
        f"training region '{s['training_region']}': {100 * s['training_region_share']:.2f} % of R_val",
        f"wrote {a.output}/coverage.json, coverage.png, coverage.md ({s['wall_s']:.0f} s)",
    ])


def _json_flag(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--json", action="store_true", help="print one JSON object as the last line of stdout")


def _expert_args(sp: argparse.ArgumentParser, iters: int, pop: int, restarts: int) -> None:
    sp.add_argument("--seed", type=seed_int, default=0, help="seeds targets and search (default 0)")
    sp.add_argument("--object", default=DEFAULT_OBJECT, metavar="SHAPE:SIZE", help=f"default {DEFAULT_OBJECT}")
    sp.add_argument("--iters", type=int_in(1, 1000), default=iters, help=f"CEM iterations per target (default {iters})")
    sp.add_argument("--population", type=int_in(2, 100_000), default=pop, help=f"rollouts per CEM iteration (default {pop})")
    sp.add_argument("--restarts", type=int_in(0, 100), default=restarts,
                    help=f"fresh CEM runs for a target where none enclosed (default {restarts})")
    sp.add_argument("--threads", type=int_in(1, 256), default=2, help="rollout threads (default 2)")
    sp.add_argument("--tighten", action=argparse.BooleanOptionalAction, default=ExpertConfig.tighten,
                    help="search schedules that end by tightening the wrap (10 parameters: its level and duration; "
                         "on by default, --no-tighten: the 8-parameter family)")
    sp.add_argument("--family", default=ExpertConfig.family, choices=sorted(FAMILIES),
                    help="schedule tempo: fast, the swings CEM finds best (default); slow, phases of 0.5-3 s and "
                         "tendons no faster than 4 N/s, as a hand at the sliders")
    _json_flag(sp)


def register(sub: argparse._SubParsersAction, parser_class: type[argparse.ArgumentParser]) -> None:
    """Add the data subcommands (dataset ACTION, demos ACTION, coverage) to the ``spiroflow`` parser."""
    _add_dataset(sub, parser_class)
    _add_demos(sub, parser_class)
    _add_coverage(sub)


def _add_dataset(sub: argparse._SubParsersAction, parser_class: type[argparse.ArgumentParser]) -> None:
    d = sub.add_parser("dataset", help="inspect, validate, export, merge or edit an HDF5 demo dataset")
    dsub = d.add_subparsers(dest="action", required=True, parser_class=parser_class, metavar="ACTION")
    i = dsub.add_parser("info", help="summary and per-demo table (no FILE: the shipped default dataset)")
    i.add_argument("file", nargs="?", help="dataset .h5 (default: the shipped 30-demo dataset)")
    _json_flag(i)
    i.set_defaults(func=_cmd_info)
    v = dsub.add_parser("validate", help="check every field of every demo; names the first bad one")
    v.add_argument("file")
    _json_flag(v)
    v.set_defaults(func=_cmd_validate)
    e = dsub.add_parser("export-csv", help="one CSV per demo (t, F_left, F_right) plus index.csv")
    e.add_argument("file")
    e.add_argument("-o", "--output", required=True, metavar="DIR")
    _json_flag(e)
    e.set_defaults(func=_cmd_export)
    lb = dsub.add_parser("label", help="label a demo good or bad, tag it, or write a note (a new file renamed into place)")
    lb.add_argument("file")
    lb.add_argument("demo", metavar="DEMO", help="e.g. demo_3")
    lb.add_argument("--quality", choices=QUALITIES, help="bad demos can be left out of training (--exclude-quality)")
    lb.add_argument("--tag", action="append", default=[], metavar="TAG", help="add a tag (repeatable)")
    lb.add_argument("--untag", action="append", default=[], metavar="TAG", help="remove a tag (repeatable)")
    lb.add_argument("--note", help="replace the note ('' clears it)")
    _json_flag(lb)
    lb.set_defaults(func=_cmd_label)
    lr = dsub.add_parser("export-lerobot", help="write a LeRobotDataset v3.0 (parquet, state-only) folder")
    lr.add_argument("file")
    lr.add_argument("-o", "--output", required=True, metavar="DIR", help="a new or empty folder")
    _json_flag(lr)
    lr.set_defaults(func=_cmd_export_lerobot)
    li = dsub.add_parser("import-lerobot", help="read a LeRobot v3.0 folder that export-lerobot wrote into a new .h5")
    li.add_argument("dir", metavar="DIR")
    li.add_argument("-o", "--output", required=True, metavar="OUT.h5")
    _json_flag(li)
    li.set_defaults(func=_cmd_import_lerobot)
    m = dsub.add_parser("merge", help="concatenate datasets into a new file")
    m.add_argument("files", nargs="+", metavar="FILE")
    m.add_argument("-o", "--output", required=True, metavar="OUT.h5")
    _json_flag(m)
    m.set_defaults(func=_cmd_merge)
    r = dsub.add_parser("delete", help="remove demos (written as a new file, renamed into place)")
    r.add_argument("file")
    r.add_argument("demos", nargs="+", metavar="DEMO", help="demo names, e.g. demo_3")
    r.add_argument("-o", "--output", metavar="OUT.h5", help="write here instead of replacing FILE")
    _json_flag(r)
    r.set_defaults(func=_cmd_delete)


def _add_demos(sub: argparse._SubParsersAction, parser_class: type[argparse.ArgumentParser]) -> None:
    g = sub.add_parser("demos", help="make demonstrations with the expert demonstrator")
    gsub = g.add_subparsers(dest="action", required=True, parser_class=parser_class, metavar="ACTION")
    gen = gsub.add_parser("generate", help="n successful expert demos at spread targets in a region")
    gen.add_argument("--n", type=int_in(1, MAX_TARGETS), default=30, help="demos to make (default 30)")
    gen.add_argument("--region", default="train", choices=sorted(REGIONS), help="target region (default train)")
    gen.add_argument("-o", "--output", required=True, metavar="OUT.h5")
    _expert_args(gen, ExpertConfig.iterations, ExpertConfig.population, 0)  # a failed target is skipped anyway
    gen.add_argument("--robust-mm", type=float_in(0.0, 50.0), default=DEMO_ROBUST_M * 1000,
                     help="score schedules over the target and four neighbours this far away, so demos grasp "
                          f"with the object a little off (default {DEMO_ROBUST_M * 1000:g} mm; 0 = target only)")
    physics_args(gen)
    gen.set_defaults(func=_cmd_generate)

    ext = gsub.add_parser("extend", help="add K expert demos where a policy fails, to a copy of a dataset",
                          description="Try the policy once at uniform candidate targets, let the expert solve K of "
                                      "the failed ones (spread over the failures, farthest from the dataset's own "
                                      "targets first) and write the dataset plus those demos to OUT.h5. The source "
                                      "is never written; an interrupted run resumes when started again the same way.")
    ext.add_argument("--policy", required=True, type=policy_arg, metavar="CKPT",
                     help=POLICY_HELP)
    ext.add_argument("--data", help="source dataset .h5 (default: the shipped 30-demo dataset)")
    ext.add_argument("--n", type=int_in(1, MAX_TARGETS), required=True, help="demos to add (K)")
    ext.add_argument("--region", default="all", choices=sorted(REGIONS), help="where candidates are drawn (default all = R_val)")
    ext.add_argument("--candidates", type=int_in(0, 1_000_000), default=0,
                     help="uniform targets the policy is tried at (default max(200, 10·K))")
    ext.add_argument("--steps", type=int_in(1, 1000), default=30, help="Euler steps of the flow policy (default 30)")
    ext.add_argument("-o", "--output", required=True, metavar="OUT.h5")
    _expert_args(ext, ExpertConfig.iterations, ExpertConfig.population, 0)
    ext.add_argument("--robust-mm", type=float_in(0.0, 50.0), default=DEMO_ROBUST_M * 1000,
                     help=f"as for generate (default {DEMO_ROBUST_M * 1000:g} mm; 0 = target only, 5× cheaper)")
    ext.set_defaults(func=_cmd_extend)
    cli_refine.add(gsub)


def _add_coverage(sub: argparse._SubParsersAction) -> None:
    c = sub.add_parser("coverage", help="share of uniform R_val targets the expert grasps (the policy's upper bound)")
    c.add_argument("--n", type=int_in(1, MAX_TARGETS), default=200, help="uniform targets (default 200)")
    c.add_argument("--region", default="all", choices=sorted(REGIONS),
                   help="where the targets are drawn (default all = R_val); the plans serve `study --expert`")
    c.add_argument("-o", "--output", required=True, metavar="DIR")
    _expert_args(c, ExpertConfig.iterations, ExpertConfig.population, ExpertConfig.restarts)
    physics_args(c)
    c.set_defaults(func=_cmd_coverage)
