"""CLI subcommands for the research pipelines: ``grow``, ``verify-rates``, ``behind-base``,
``post-behind``, ``hand-model``, ``preset-check`` and ``displacement-replay``.

Each runs a library function of ``experiments`` (or ``app.hand_model``), resumable in its ``-o``
folder, and leaves its result there as a result record (``app/cli_records.py``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from tqdm import tqdm

from app.cli_args import POLICY_HELP, float_in, int_in, policy_arg, seed_int
from data.dataset import DEFAULT_DATASET
from sim.limits import LIVE_SPEED_RANGE, MAX_VERIFY, VERIFY_RATE_NS

GOLDEN_DEMOS = Path(__file__).resolve().parent.parent / "tests" / "golden_demos.h5"


def _write(out: str, name: str, result: dict[str, Any], md: str, as_json: bool) -> None:
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{name}.json").write_text(json.dumps(result, indent=1, default=float) + "\n")
    (folder / f"{name}.md").write_text(md + "\n")
    print(json.dumps(result, default=float) if as_json else f"{md}\n\nwrote {folder / name}.json and {name}.md")


def _log(a: argparse.Namespace) -> Any:
    return (lambda _m: None) if a.json else tqdm.write


def _cmd_grow(a: argparse.Namespace) -> None:
    from experiments.grow import GrowConfig, grow, markdown, plot

    cfg = GrowConfig(rounds=a.rounds, iters=a.iters, lr=a.lr, patch=a.patch, n_eval=a.n_eval,
                     n_verify_eval=a.n_verify_eval, verify=a.verify, robust_mm=a.robust_mm, seed=a.seed,
                     threads=a.threads)
    bar = tqdm(desc="grow", dynamic_ncols=True, disable=a.json)

    def progress(phase: str, done: int, total: int) -> None:
        bar.set_description(phase, refresh=False)
        bar.total = total
        bar.n = done
        bar.refresh()

    with bar:
        r = grow(a.data, a.output, cfg, log=_log(a), progress=progress)
    if a.figure:
        plot(r, Path(a.figure), a.ceiling)
    _write(a.output, "grow", r, markdown(r), a.json)


def _cmd_verify_rates(a: argparse.Namespace) -> None:
    from experiments.verify_rates import VerifyRatesConfig, markdown, plot, verify_rates
    from policy.policy import load

    cfg = VerifyRatesConfig(n_rval=a.n_rval, n_band=a.n_band, seed=a.seed, steps=a.steps, max_n=a.max_n,
                            top_up_from=a.top_up_from, threads=a.threads)
    r = {"policy": Path(a.policy).name, **verify_rates(load(a.policy), a.output, cfg, log=_log(a))}
    plot(r, Path(a.output) / "verify_rates.png", f"{Path(a.policy).name}: success against N")
    _write(a.output, "verify_rates", r, markdown(r), a.json)


def _cmd_behind_base(a: argparse.Namespace) -> None:
    from experiments import behind_base as B

    a.coverage = cov = B.DEFAULT_COVERAGE if a.coverage is None else Path(a.coverage)  # the record names it
    r = B.statics(cov, a.where, _log(a)) if a.statics else B.search_again(cov, a.where, a.n, a.threads, _log(a))
    _write(a.output, "behind_base", r, B.markdown(r), a.json)


def _cmd_post_behind(a: argparse.Namespace) -> None:
    from experiments.post_behind import markdown, post_behind

    r = post_behind([Path(p) for p in a.data], tuple(a.gaps_mm))
    _write(a.output, "post_behind", r, markdown(r), a.json)


def _cmd_hand_model(a: argparse.Namespace) -> None:
    from app.cli_serve import require_app_extra

    require_app_extra()  # it runs the app
    from app import hand_model

    hand_model.run(a)


def _json(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--json", action="store_true", help="print one JSON object as the last line of stdout")


def register(sub: argparse._SubParsersAction) -> None:
    """Add the research pipelines to the ``spiroflow`` parser."""
    for add in (_add_grow, _add_verify_rates, _add_behind_base, _add_post_behind, _add_hand_model, _add_preset_check,
                _add_displacement_replay):
        add(sub)


def _add_grow(sub: argparse._SubParsersAction) -> None:
    g = sub.add_parser("grow", help="success against the number of demos: demos added where the policy fails",
                       description="Train on the dataset; then, round by round, add as many expert demos as it has "
                                   "where the last policy fails, train again with the same budget, and measure one "
                                   "sample and the best of N over R_val. Resumable; writes grow.json and grow.md.")
    g.add_argument("--data", default=str(DEFAULT_DATASET), help="the starting dataset (default: the shipped 30 demos)")
    g.add_argument("--rounds", type=int_in(0, 6), default=2, help="rounds after the first training (default 2)")
    g.add_argument("--iters", type=int_in(0, 1_000_000), default=6000, help="training steps of every policy (default 6000)")
    g.add_argument("--lr", type=float_in(0.0, 1.0, lo_open=True), default=1e-3)
    g.add_argument("--patch", type=int, default=4)
    g.add_argument("--n-eval", type=int_in(1, 100_000), default=1000, help="R_val targets, one sample each (default 1000)")
    g.add_argument("--n-verify-eval", type=int_in(1, 100_000), default=200, help="R_val targets of the verified rate")
    g.add_argument("--verify", type=int_in(1, MAX_VERIFY), default=32, help="candidates of the verified rate (default 32)")
    g.add_argument("--robust-mm", type=float_in(0.0, 50.0), default=0.0, help="the expert's robust scoring (default 0)")
    g.add_argument("--seed", type=seed_int, default=0)
    g.add_argument("--threads", type=int_in(1, 256), default=2)
    g.add_argument("--figure", help="also plot success against demos to this PNG")
    g.add_argument("--ceiling", type=float_in(0.0, 100.0), help="the expert's coverage [%%], drawn as a line")
    g.add_argument("-o", "--output", required=True, metavar="DIR")
    _json(g)
    g.set_defaults(func=_cmd_grow)


def _add_verify_rates(sub: argparse._SubParsersAction) -> None:
    v = sub.add_parser("verify-rates", help="success against the number of verified candidates N, from one draw",
                       description="Sample up to 100 candidates per seeded target, run them all, and give the rate of "
                                   "the best of the first N for every N. Resumable; writes verify_rates.json/.md/.png.")
    v.add_argument("--policy", type=policy_arg, default="default", metavar="CKPT", help=POLICY_HELP)
    v.add_argument("--n-rval", type=int_in(0, 100_000), default=1000)
    v.add_argument("--n-band", type=int_in(0, 100_000), default=200)
    v.add_argument("--seed", type=seed_int, default=0)
    v.add_argument("--steps", type=int_in(1, 1000), default=30, help="Euler steps (default 30, the paper's)")
    v.add_argument("--max-n", type=int, default=MAX_VERIFY, choices=[k for k in VERIFY_RATE_NS if k >= 8],
                   help=f"candidates drawn per target (default {MAX_VERIFY}; 32 costs a third)")
    v.add_argument("--top-up-from", type=int, default=0, choices=[0, 8, 16, 32, 64],
                   help="extend the finished draw of this many candidates to --max-n with a second, independent draw")
    v.add_argument("--threads", type=int_in(1, 256), default=2)
    v.add_argument("-o", "--output", required=True, metavar="DIR")
    _json(v)
    v.set_defaults(func=_cmd_verify_rates)


def _add_behind_base(sub: argparse._SubParsersAction) -> None:
    b = sub.add_parser("behind-base", help="the expert's failures behind the base (or in the pocket) searched again",
                       description="Search a coverage run's failed targets again under several expert variants; "
                                   "--statics: how close held tension pairs' poses come to them, per design.")
    # The default is resolved when the command runs: experiments.behind_base loads MuJoCo and the expert.
    b.add_argument("--coverage", metavar="COVERAGE.json",
                   help="a coverage run's record (default: the shipped results/coverage_seed0.json)")
    b.add_argument("--where", choices=("behind", "pocket"), default="behind")
    b.add_argument("--n", type=int_in(1, 10_000), default=10, help="failed targets to search again (default 10)")
    b.add_argument("--threads", type=int_in(1, 256), default=2)
    b.add_argument("--statics", action="store_true", help="instead: the equilibrium poses' reach, per design")
    b.add_argument("-o", "--output", required=True, metavar="DIR")
    _json(b)
    b.set_defaults(func=_cmd_behind_base)


def _add_post_behind(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("post-behind", help="each band demo replayed at its own target with a post behind the object")
    p.add_argument("--data", nargs="+", default=[str(DEFAULT_DATASET), str(GOLDEN_DEMOS)], metavar="FILE.h5")
    p.add_argument("--gaps-mm", nargs="+", type=float_in(0.0, 500.0, lo_open=True), default=[20.0, 50.0])
    p.add_argument("-o", "--output", required=True, metavar="DIR")
    _json(p)
    p.set_defaults(func=_cmd_post_behind)


def _cmd_displacement_replay(a: argparse.Namespace) -> None:
    from experiments.displacement_replay import displacement_replay, markdown

    r = displacement_replay(a.data, tuple(a.kp), a.shift_mm, log=_log(a))
    _write(a.output, "displacement_replay", r, markdown(r), a.json)


def _add_displacement_replay(sub: argparse._SubParsersAction) -> None:
    ap = sub.add_parser("displacement-replay", help="each demo's Δl(t) replayed by position-controlled winches",
                        description="What the hardware executes: record each demo's tendon displacements from its "
                                    "force-driven run, replay them through length servos of each gain (at its target "
                                    "and with the object moved), and compare the verdicts. Writes displacement_replay.json.")
    ap.add_argument("--data", default=str(DEFAULT_DATASET), help="the demos (default: the shipped 30)")
    ap.add_argument("--kp", nargs="+", type=float_in(1.0, 1e6), default=[1000.0, 2000.0, 3000.0], metavar="N_PER_M",
                    help="winch gains [N/m] (default 1000 2000 3000; the explicit servo loop chatters above ~3000 "
                         "at dt = 2 ms)")
    ap.add_argument("--shift-mm", type=float_in(0.0, 50.0), default=10.0, help="object moved this far (default 10)")
    ap.add_argument("-o", "--output", required=True, metavar="DIR")
    _json(ap)
    ap.set_defaults(func=_cmd_displacement_replay)


def _cmd_preset_check(a: argparse.Namespace) -> None:
    from app.preset_check import preset_check
    from experiments.preset_report import markdown
    from policy.check import CheckSet

    cs = CheckSet(n_band=a.n_band, n_rval=a.n_rval, best_of=a.best_of)
    r = preset_check(Path(a.output), a.preset, a.new_demos, a.seed, cs, log=_log(a), in_use=a.in_use)
    _write(a.output, "preset_check", r, markdown(r), a.json)


def _add_preset_check(sub: argparse._SubParsersAction) -> None:
    from app.train_presets import PRESETS

    ap = sub.add_parser("preset-check", help="a Train-tab preset run as the page runs it, checked against the policy in use",
                        description="Open the app's state as `spiroflow serve` does, add demos where the policy fails "
                                    "(as the Demos tab's job), run the preset as the Train button does, and check the "
                                    "result and the policy in use on the same fixed targets. Writes preset_check.json.")
    ap.add_argument("--preset", choices=tuple(PRESETS), default="quick")
    ap.add_argument("--in-use", choices=("default", "flow"), default="default",
                    help="the policy in use: the shipped default (basin replay), or the shipped flow picked from the list")
    ap.add_argument("--new-demos", type=int_in(0, 100), default=1, help="demos added before training (default 1)")
    ap.add_argument("--seed", type=seed_int, default=0, help="seeds the added demos' targets")
    ap.add_argument("--n-band", type=int_in(0, 1000), default=50)
    ap.add_argument("--n-rval", type=int_in(0, 1000), default=50)
    ap.add_argument("--best-of", type=int_in(1, MAX_VERIFY), default=8)
    ap.add_argument("-o", "--output", required=True, metavar="DIR")
    _json(ap)
    ap.set_defaults(func=_cmd_preset_check)


def _add_hand_model(sub: argparse._SubParsersAction) -> None:
    ap = sub.add_parser("hand-model", help="a model of a person teleoperates the live app; Refine on the misses",
                        description="A model of a person follows the nearest demo's ghost through the live app's "
                                    "/api/forces in slow motion, with smooth noise and a lag, at band targets; then "
                                    "Refine on each miss. Resumable; writes hand_model.json.")
    ap.add_argument("--data", default=str(DEFAULT_DATASET), help="dataset whose demos are the ghosts (default: shipped)")
    ap.add_argument("--n", type=int_in(1, 1000), default=50, help="band targets (default 50)")
    ap.add_argument("--speed", type=float_in(*LIVE_SPEED_RANGE), default=0.25, help="the live arm's speed (default 0.25)")
    ap.add_argument("--noise", type=float_in(0.0, 5.0), default=0.5, help="hand noise sd per tendon [N] (default 0.5)")
    ap.add_argument("--lag", type=float_in(0.0, 5.0), default=0.2, help="the hand's lag behind the ghost [wall s] (default 0.2)")
    ap.add_argument("--seed", type=seed_int, default=0, help="seeds the hand noise")
    ap.add_argument("--target-seed", type=seed_int, default=1,
                    help="seeds the band targets (default 1; 0 draws the shipped demos' own targets)")
    ap.add_argument("--no-refine", action="store_true", help="skip Refine on the misses")
    ap.add_argument("-o", "--output", required=True, metavar="DIR", help="trials, misses and hand_model.json (resumable)")
    _json(ap)
    ap.set_defaults(func=_cmd_hand_model)
