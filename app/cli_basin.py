"""CLI subcommands for how far one grasp reaches and which arm design reaches furthest: ``basin`` and
``design-sweep``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from tqdm import tqdm

from app.cli_args import float_in, int_in, physics_args, physics_cfg, seed_int
from data.expert import ExpertConfig
from sim.errors import UsageError
from sim.limits import BACKENDS, DESIGN_PARAMS, EXECUTORS, MAX_TARGETS


def _cmd_basin(a: argparse.Namespace) -> None:
    from experiments.basin import (
        PERTURBATIONS,
        BasinConfig,
        basin,
        load_plans,
        markdown,
        with_default_tightening,
        write,
    )
    from experiments.plans import SHIPPED_EXPERT_PLANS

    if a.address and a.backend != "ray":
        raise UsageError("--address is for the ray backend; add --backend ray")
    path = Path(a.plans) if a.plans else SHIPPED_EXPERT_PLANS
    if not path.is_file():
        raise UsageError(f"--plans {path}: no such file")
    bcfg = BasinConfig(n_plans=a.n_plans, grid=a.grid, n_threads=a.threads, backend=a.backend, address=a.address,
                       executor=a.executor, contact_threshold_m=a.contact_threshold_mm / 1000)
    plans, cfg = load_plans(path)
    if a.tighten:
        plans = with_default_tightening(plans)
    cfg = physics_cfg(a, cfg)
    bar = tqdm(desc="basin", unit="rollout", dynamic_ncols=True, disable=a.json)
    try:
        r = basin(plans, cfg, bcfg=bcfg, progress=bar.update)
    finally:
        bar.close()
    summary = write({**r, "plans_file": str(path)}, a.output, log=(lambda _m: None) if a.json else tqdm.write)
    share = {p: summary["share"][p] for p in PERTURBATIONS}
    print(json.dumps({**summary, "share": share}, default=str) if a.json else markdown(r))


def _cmd_design_sweep(a: argparse.Namespace) -> None:
    from experiments.design import SweepConfig, design_sweep, markdown, parse_grid, write

    if a.address and a.backend != "ray":
        raise UsageError("--address is for the ray backend; add --backend ray")
    designs = parse_grid(a.grid or [])
    scfg = SweepConfig(n=a.n, seed=a.seed, n_plans=a.n_plans, tighten=a.tighten, n_threads=a.threads)
    # Locally the bar counts searched targets (a design takes minutes); a Ray run reports whole designs.
    local = a.backend == "local"
    bar = tqdm(total=len(designs) * (a.n if local else 1), desc="design sweep", unit="target" if local else "design",
               dynamic_ncols=True, disable=a.json)
    try:
        r = design_sweep(designs, scfg, a.backend, a.address,
                         on_design=None if local else (lambda _row: bar.update(1)),
                         on_target=(lambda _res: bar.update(1)) if local else None)
    finally:
        bar.close()
    write(r, a.output, log=(lambda _m: None) if a.json else tqdm.write)
    print(json.dumps(r, default=str) if a.json else markdown(r))


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``basin`` and ``design-sweep`` to the ``spiroflow`` parser."""
    b = sub.add_parser("basin", help="how far one expert plan's grasp reaches: object shifts, sizes, shapes, speeds",
                       description="Play K expert plans spread over the band unchanged with the object moved over "
                                   "a ±10 mm and a ±20 mm grid, with 20/40/60 mm cylinders and the four prisms at "
                                   "the target, and at 0.5·T and 2·T; writes basin.json, basin.md and basin.png.")
    b.add_argument("--plans", metavar="COVERAGE.json",
                   help="expert plans (`spiroflow coverage` output; default: the shipped training-band plans)")
    b.add_argument("--n-plans", type=int_in(1, 200), default=10, metavar="K", help="plans spread over the band (default 10)")
    b.add_argument("--grid", type=int_in(1, 11), default=5, metavar="N", help="points per axis of each shift grid (odd; default 5)")
    b.add_argument("--tighten", action="store_true",
                   help="append the default tightening (wrapping tendon to F_max over 0.6 s) to 8-parameter plans")
    physics_args(b, keep=True)
    b.add_argument("--executor", default="open", choices=EXECUTORS,
                   help="open: each schedule open loop (the paper's protocol, default); contact: its wrap starts "
                        "when contact is sensed through the tendon lengths")
    b.add_argument("--contact-threshold-mm", type=float_in(0.0, 50.0, lo_open=True), default=1.0, metavar="MM",
                   help="tendon-length difference from the free-space twin that counts as contact (default 1 mm)")
    b.add_argument("--threads", type=int_in(1, 256), default=2, help="local rollout threads (default 2)")
    b.add_argument("--backend", default="local", choices=BACKENDS, help="where rollouts run (default local)")
    b.add_argument("--address", help="Ray cluster address (with --backend ray)")
    b.add_argument("-o", "--output", required=True, metavar="DIR")
    b.add_argument("--json", action="store_true", help="print one JSON object as the last line of stdout")
    b.set_defaults(func=_cmd_basin)

    d = sub.add_parser("design-sweep", help="the expert's R_val coverage and basin for a grid of arm designs",
                       description="For every combination of the --grid values (the rest as SimConfig's "
                                   "defaults), search expert plans at N uniform R_val targets and run the basin "
                                   "of K of them; writes sweep.json, sweep.md and sweep.png. Parameters: "
                                   + "; ".join(f"{k} ({w}, {lo:g}..{hi:g})" for k, (w, lo, hi) in DESIGN_PARAMS.items()))
    d.add_argument("--grid", action="append", metavar="NAME=V1,V2",
                   help="values of one design parameter (repeat for more; none: the default design alone)")
    d.add_argument("--n", type=int_in(1, MAX_TARGETS), default=40, help="uniform R_val targets per design (default 40)")
    d.add_argument("--seed", type=seed_int, default=0, help="seeds the targets and the search (default 0)")
    d.add_argument("--n-plans", type=int_in(1, 200), default=5, metavar="K", help="plans per basin (default 5)")
    d.add_argument("--tighten", action=argparse.BooleanOptionalAction, default=ExpertConfig.tighten,
                   help="search the expert's family with its tightening phase (default on; --no-tighten: 8 parameters)")
    d.add_argument("--threads", type=int_in(1, 256), default=2, help="rollout threads per design (default 2)")
    d.add_argument("--backend", default="local", choices=BACKENDS, help="local: one design after another; "
                                                                       "ray: one task per design")
    d.add_argument("--address", help="Ray cluster address (with --backend ray)")
    d.add_argument("-o", "--output", required=True, metavar="DIR")
    d.add_argument("--json", action="store_true", help="print one JSON object as the last line of stdout")
    d.set_defaults(func=_cmd_design_sweep)
