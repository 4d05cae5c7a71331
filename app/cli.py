"""The ``spiroflow`` command line: one entry point, one plain library function per subcommand.

Conventions for every subcommand: ``--help`` explains it; ``--json`` prints one JSON object as the
last line of stdout; a bad argument or input prints one line on stderr and exits with code 2.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from app import cli_basin, cli_data, cli_improve, cli_policy, cli_research, cli_serve, cli_study
from app.cli_args import finite
from app.cli_records import code_now, stamp_output
from sim import DEFAULT_TARGET, Env, ObjectSpec, SimConfig, scripted_grasp
from sim.controls import force_controls
from sim.errors import SpiroflowError
from sim.limits import DEFAULT_OBJECT

EXIT_BAD_INPUT = 2
EXIT_FAILED = 1
BAD_PATH = (FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError, FileExistsError)
"""OSErrors that say a path the user gave is wrong: bad input."""


class _Parser(argparse.ArgumentParser):
    """argparse that reports errors as a single line (no usage dump) with exit code 2."""

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"{self.prog}: error: {message} (see --help)\n")
        raise SystemExit(EXIT_BAD_INPUT)


# -- library functions (tests call these directly) ---------------------------------------------
def run_grasp(
    target: tuple[float, float] = DEFAULT_TARGET, obj: ObjectSpec | None = None, cfg: SimConfig | None = None
) -> dict[str, Any]:
    """Run the scripted grasp at ``target`` and return the GraspResult as a dict (plus inputs and timing)."""
    env = Env(cfg)
    env.reset(target=target, obj=obj or ObjectSpec())
    sched = scripted_grasp(env.target)
    t0 = time.perf_counter()
    result = env.execute(sched, sched.duration)
    wall = time.perf_counter() - t0
    sim_s = sched.duration + env.cfg.hold_s
    return {
        "target": list(env.target),
        "object": env.obj.to_dict(),
        "duration_s": sched.duration,
        **result.to_dict(),
        "wall_s": round(wall, 4),
        "realtime_factor": round(sim_s / wall, 2) if wall > 0 else None,
    }


def run_render(target: tuple[float, float], out: str | Path, obj: ObjectSpec | None = None) -> dict[str, Any]:
    """Draw the arm at rest, curled, approaching and wrapped for the scripted grasp; returns paths and result."""
    from sim.render import render_grasp  # matplotlib: loaded by the one command that draws

    env = Env()
    env.reset(target=target, obj=obj or ObjectSpec())
    sched = scripted_grasp(env.target)
    ctrl = force_controls(sched, sched.duration, 1.0, env.cfg)
    dt = env.cfg.timestep_s
    ends = np.cumsum(sched.durations)
    marks = {"curled": round(ends[0] / dt), "approach": round(ends[1] / dt), "wrapped": len(ctrl)}
    snaps = [("rest", env.get_state())]
    done = 0
    for label, step in marks.items():
        env.run_controls(ctrl[done:step])
        done = step
        snaps.append((label, env.get_state()))
    result = env.judge()
    t = np.arange(1, len(ctrl) + 1) * dt
    title = (
        f"scripted grasp at ({target[0]:.3f}, {target[1]:.3f}) m: enclosed={result.enclosed}, caged={result.caged}, "
        f"{result.links_in_contact} links, {result.coverage_deg:.0f}° coverage"
    )
    path = render_grasp(env, snaps, t, ctrl, out, title)
    return {"png": str(path), **result.to_dict()}


# -- argument handling ---------------------------------------------------------------------------
def _target(values: Sequence[float] | None) -> tuple[float, float]:
    return DEFAULT_TARGET if values is None else (float(values[0]), float(values[1]))


def _emit(payload: dict[str, Any], as_json: bool, lines: Sequence[str]) -> None:
    if as_json:
        print(json.dumps(payload))
    else:
        print("\n".join(lines))


def _cmd_grasp(a: argparse.Namespace) -> None:
    res = run_grasp(_target(a.target), ObjectSpec.parse(a.object))
    rows = [f"{k:>17}: {v}" for k, v in res.items()]
    _emit(res, a.json, ["scripted grasp", *rows])


def _cmd_render(a: argparse.Namespace) -> None:
    res = run_render(_target(a.target), a.output, ObjectSpec.parse(a.object))
    _emit(res, a.json, [f"wrote {res['png']} (enclosed={res['enclosed']}, caged={res['caged']})"])


def build_parser() -> argparse.ArgumentParser:
    """The ``spiroflow`` argument parser with all subcommands."""
    p = _Parser(prog="spiroflow", description="Learn SpiRob whole-body grasps from actuation-space demonstrations.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser, metavar="COMMAND")

    def common(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("--target", nargs=2, type=finite, metavar=("X", "Z"),
                        help=f"object position in m, inside R_val (default {DEFAULT_TARGET[0]} {DEFAULT_TARGET[1]})")
        sp.add_argument("--object", default=DEFAULT_OBJECT, metavar="SHAPE:SIZE",
                        help=f"object shape and size in m: cylinder|triangle|square|hexagon|star, 0.01-0.08 (default {DEFAULT_OBJECT})")
        sp.add_argument("--json", action="store_true", help="print one JSON object as the last line of stdout")

    g = sub.add_parser("grasp", help="run the hand-written grasp schedule and print the GraspResult",
                       description="Run the scripted pack-approach-wrap schedule open loop in MuJoCo and judge it "
                                   "(enclosed, caged, links in contact, coverage, winding).")
    common(g)
    g.set_defaults(func=_cmd_grasp)
    r = sub.add_parser("render", help="draw a top view of the arm at rest, curled and wrapped",
                       description="Run the scripted grasp and save a PNG: the arm at rest, curled, approaching and "
                                   "wrapped over the workspace, and the force schedule.")
    common(r)
    r.add_argument("-o", "--output", required=True, metavar="FILE.png", help="PNG file to write")
    r.set_defaults(func=_cmd_render)
    cli_data.register(sub, _Parser)
    cli_policy.register(sub)
    cli_study.register(sub)
    cli_basin.register(sub)
    cli_improve.register(sub)
    cli_research.register(sub)
    cli_serve.register(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: parse, dispatch, and turn bad input into one stderr line and exit code 2."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help (0) or a bad argument (2, already reported in one line)
        return e.code if isinstance(e.code, int) else EXIT_BAD_INPUT
    try:
        code = code_now(args)  # the commit the measurement starts on
        args.func(args)
        stamp_output(args, None if argv is None else ["spiroflow", *argv], code)  # its result file becomes a record
    except SpiroflowError as e:  # every refusal of every layer: one line, exit 2
        sys.stderr.write(f"spiroflow {args.command}: error: {e}\n")
        return EXIT_BAD_INPUT
    except BAD_PATH as e:  # a path given on the command line that is missing, a folder, not allowed, ...
        sys.stderr.write(f"spiroflow {args.command}: error: {e.strerror or e}: {e.filename or ''}\n")
        return EXIT_BAD_INPUT
    except OSError as e:  # disk full, I/O error: not the user's input, so not exit 2
        sys.stderr.write(f"spiroflow {args.command}: failed: {e.strerror or e}: {e.filename or ''}\n")
        return EXIT_FAILED
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
