"""CLI subcommands for the paper's studies and for hardware: ``study``, ``export`` and ``report``."""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from app.cli_args import POLICY_HELP, finite, float_in, int_in, policy_arg, seed_int
from data.region import REGIONS
from sim import ObjectSpec
from sim.errors import UsageError
from sim.limits import BACKENDS, DEFAULT_OBJECT, MAX_TARGETS, MAX_VERIFY, STUDIES, TIME_SCALE_RANGE


def _emit(payload: dict[str, Any], as_json: bool, lines: list[str]) -> None:
    print(json.dumps(payload, default=str) if as_json else "\n".join(lines))


def _cmd_study(a: argparse.Namespace) -> None:
    from experiments.conditions import StudyConfig, StudyError
    from experiments.plans import nearest_baseline
    from experiments.running import run_study
    from policy.policy import load

    try:
        cfg = StudyConfig(n=a.n, seed=a.seed, steps=a.steps, region=a.region, n_threads=a.threads,
                          backend=a.backend, address=a.address, dist_samples=a.samples, cage=a.cage)
        if a.target:
            cfg = replace(cfg, dist_target=(float(a.target[0]), float(a.target[1])))
    except StudyError as e:
        raise UsageError(str(e)) from None
    if a.address and a.backend != "ray":
        raise UsageError("--address is for the ray backend; add --backend ray")
    if a.expert and not Path(a.expert).is_file():
        raise UsageError(f"--expert {a.expert}: no such file")
    pol = load(a.policy)
    nearest, data = nearest_baseline(pol, a.data, a.policy)
    bars: list[tqdm] = []  # made at the first rollout, so an early error prints only its line

    def progress(done: int, total: int) -> None:
        if not bars:
            bars.append(tqdm(total=total, desc=f"study {a.name}", unit="rollout", dynamic_ncols=True, disable=a.json))
        bars[0].update(done - bars[0].n)

    log = (lambda _m: None) if a.json else tqdm.write
    try:
        r = run_study(a.name, pol, nearest, a.output, cfg, a.expert, log=log, progress=progress)
    finally:
        for b in bars:
            b.close()
    r.pop("trials")
    _emit({**r, "nearest_data": data}, a.json, [
        (Path(a.output) / "study.md").read_text().rstrip(),
        f"wrote {a.output}/study.json, study.png, study.md",
    ])


def _cmd_export(a: argparse.Namespace) -> None:
    from experiments.export import export_onnx, export_plan, sampler_parity
    from policy.policy import load

    pol = load(a.policy)
    s = export_plan(pol, (a.target[0], a.target[1]), a.output, a.steps, a.seed, a.time_scale,
                    ObjectSpec.parse(a.object), a.rate, a.verify)
    checked = (f"best of {a.verify} checked in simulation ({s['verify_grasped']} grasp), " if a.verify > 1 else "")
    lines = [checked + f"target ({s['target'][0]:.3f}, {s['target'][1]:.3f}) m: T = {s['duration_s']:.2f} s × {a.time_scale:g}, "
             f"simulated {'grasp' if s['grasp']['enclosed'] else 'no grasp'}; peak Δl "
             f"{1000 * s['peak_dl_m'][0]:.1f} / {1000 * s['peak_dl_m'][1]:.1f} mm (left / right)",
             f"wrote {a.output}/forces.csv, displacement.csv, export.json, export.png"]
    if a.onnx:
        o = export_onnx(pol, a.output, a.seed)
        par = sampler_parity(pol, a.output, np.array([s["target"]]), a.steps, a.seed)
        s["onnx"] = {**o, **par}
        lines.append(f"wrote {o['onnx']} ({o['bytes'] / 1e6:.1f} MB, opset {o['opset']}) and {Path(o['sampler']).name}; "
                     f"parity: velocity {o['velocity_max_abs_err']:.1e}, sampled forces "
                     f"{par['forces_max_abs_err_n']:.1e} N")
    _emit(s, a.json, lines)


def _cmd_report(a: argparse.Namespace) -> None:
    from experiments.report import ReportError, build_report

    if not a.runs:
        _records_page(a)
        return
    if a.output is None:
        raise ReportError("a report of run folders needs -o DIR")
    r = build_report(a.runs, a.output)
    _emit(r, a.json, [f"{len(r['results'])} results: " + ", ".join(x.get("study", x["kind"]) for x in r["results"]),
                      f"wrote {r['report_md']} and {r['report_html']}"])


def _records_page(a: argparse.Namespace) -> None:
    from experiments import records, results_page

    folder = Path(a.results) if a.results else records.RESULTS
    if not folder.is_dir():
        raise records.RecordError(f"{folder}: no such folder of result records")
    out = results_page.write(folder, Path(a.output) if a.output else results_page.PAGE)
    n = len(list(folder.glob("*.json")))
    _emit({"page": str(out), "records": n}, a.json, [f"wrote {out} from {n} records in {folder}"])


def jflag(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--json", action="store_true", help="print one JSON object as the last line of stdout")


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``study``, ``export`` and ``report`` to the ``spiroflow`` parser."""
    _add_study(sub)
    _add_export(sub)
    _add_report(sub)


def _add_study(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser("study", help="a robustness study of a policy: size, shape, timescale, friction, obstacles, "
                                     "distribution",
                       description="Run the policy, nearest-demo replay and the expert's nominal plans on the same "
                                   "uniform targets under each condition of the study; writes study.json, study.png "
                                   "and study.md.")
    s.add_argument("name", choices=STUDIES)
    s.add_argument("--policy", required=True, type=policy_arg, metavar="CKPT", help=POLICY_HELP)
    s.add_argument("--n", type=int_in(1, MAX_TARGETS), default=200, help="uniform targets per condition (default 200)")
    s.add_argument("--seed", type=seed_int, default=0, help="seeds the targets and the sampling (default 0)")
    s.add_argument("--steps", type=int_in(1, 1000), default=30, help="Euler steps of the flow policy (default 30)")
    s.add_argument("--region", default="train", choices=sorted(REGIONS),
                   help="where targets are drawn (default train, where the policy was taught; all = R_val)")
    s.add_argument("--expert", metavar="COVERAGE.json",
                   help="the expert's plans for these targets (`spiroflow coverage --region R --n N --seed S`); "
                        "default: the shipped plans for the default targets, else search them first (5–10 s per target)")
    s.add_argument("--data", help="dataset for nearest-demo replay (default: the policy's own, else the shipped one)")
    s.add_argument("--samples", type=int_in(1, 10_000), default=100, help="distribution: samples at the target (default 100)")
    s.add_argument("--target", nargs=2, type=finite, metavar=("X", "Z"), help="distribution: the target in m")
    s.add_argument("--threads", type=int_in(1, 256), default=2, help="local rollout threads (default 2)")
    s.add_argument("--cage", action="store_true",
                   help="also run the caging pull test on every enclosed grasp and report caged rates (slower)")
    s.add_argument("--backend", default="local", choices=BACKENDS, help="where rollouts run (default local)")
    s.add_argument("--address", help="Ray cluster address (with --backend ray; default $RAY_ADDRESS or a local Ray)")
    s.add_argument("-o", "--output", required=True, metavar="DIR")
    jflag(s)
    s.set_defaults(func=_cmd_study)


def _add_export(sub: argparse._SubParsersAction) -> None:
    e = sub.add_parser("export", help="force function and tendon displacements Δl(t) for the robot, optional ONNX",
                       description="Sample one force sequence at the target, execute it in MuJoCo and write the "
                                   "force function and the tendon displacement profiles Δl(t) (CSV + JSON + PNG) "
                                   "for position-controlled motors; --onnx also exports the velocity network.")
    e.add_argument("--policy", required=True, type=policy_arg, metavar="CKPT", help=POLICY_HELP)
    e.add_argument("--target", nargs=2, type=finite, required=True, metavar=("X", "Z"), help="object position in m")
    e.add_argument("--steps", type=int_in(1, 1000), default=30, help="Euler steps (default 30)")
    e.add_argument("--seed", type=seed_int, default=0)
    e.add_argument("--time-scale", type=float_in(*TIME_SCALE_RANGE), default=1.0,
                   help="play over s·T ({:g}–{:g}; default 1)".format(*TIME_SCALE_RANGE))
    e.add_argument("--rate", type=float_in(0.0, 100_000.0, lo_open=True), help="resample the CSVs to this command rate in Hz (default: physics, 500)")
    e.add_argument("--object", default=DEFAULT_OBJECT, metavar="SHAPE:SIZE")
    e.add_argument("--verify", type=int_in(1, MAX_VERIFY), default=1, metavar="N",
                   help=f"export the best of N samples checked in simulation (1..{MAX_VERIFY}; default 1 = the sample as drawn)")
    e.add_argument("--onnx", action="store_true", help="also write velocity.onnx + sampler.json, with a parity check")
    e.add_argument("-o", "--output", required=True, metavar="DIR")
    jflag(e)
    e.set_defaults(func=_cmd_export)


def _add_report(sub: argparse._SubParsersAction) -> None:
    r = sub.add_parser("report", help="docs/results.md from the result records; or a report of run folders",
                       description="With no folder: rebuild docs/results.md from every result record in results/ "
                                   "(--results, -o to change either). With folders: collect every reproduce.json "
                                   "and study.json under them (with their figures) into DIR/report.md and "
                                   "DIR/report.html.")
    r.add_argument("runs", nargs="*", metavar="FOLDER", help="run folders to report on (default: the result records)")
    r.add_argument("--results", metavar="DIR", help="the records' folder (default results/ of this checkout)")
    r.add_argument("-o", "--output", metavar="PATH", help="DIR for a run report (required with folders); the page "
                                                          "for the records (default docs/results.md)")
    jflag(r)
    r.set_defaults(func=_cmd_report)
