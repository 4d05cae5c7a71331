"""CLI subcommand ``improve``: rounds of learning from the policy's own verified grasps."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from tqdm import tqdm

from app.cli_args import POLICY_HELP, device_flag, float_in, int_in, policy_arg, seed_int
from data import dataset
from data.region import REGIONS
from sim.errors import UsageError
from sim.limits import BACKENDS, MAX_VERIFY


def _writable(out: Path) -> None:
    """Make ``out`` and write a probe file in it, or UsageError (before any work starts)."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-probe"
        probe.write_text("")
        probe.unlink()
    except OSError as e:
        raise UsageError(f"-o {out}: cannot write there ({e.strerror or type(e).__name__})") from None


def _cmd_improve(a: argparse.Namespace) -> None:
    from experiments.improve import ImproveConfig, improve

    data = Path(a.data) if a.data else dataset.DEFAULT_DATASET
    out = Path(a.output)
    _writable(out)
    if out.resolve() == data.resolve() or data.resolve() in out.resolve().parents:
        raise UsageError("-o must be a new folder, not the dataset or a folder holding it")
    dataset.validate(data)  # a bad dataset fails here, in one line, before the policy runs
    policy = a.policy
    if a.flow is not None:  # its draws are the candidates past each target's 16 best demos
        from experiments.ship_basin import flow_beside

        policy = flow_beside(a.policy, a.flow, out / "start")
    cfg = ImproveConfig(rounds=a.rounds, targets=a.targets, verify=a.verify, keep=a.keep, region=a.region,
                        iters=a.iters, lr=a.lr, warm=not a.scratch, steps=a.steps, eval_n=a.eval_n, seed=a.seed,
                        n_threads=a.threads, device=a.device, robust=a.robust, basin_n=a.basin,
                        demo_weight=a.demo_weight, curve=a.curve, confirm_seed=a.confirm_seed,
                        adopt=a.adopt, adopt_tries=a.adopt_tries)
    bars: dict[str, tqdm] = {}

    def progress(phase: str, done: int, total: int) -> None:
        if a.json:
            return
        bar = bars.get(phase)
        if bar is None:
            bar = bars[phase] = tqdm(total=total, desc=phase, unit="rollout", dynamic_ncols=True)
        bar.n = done
        bar.refresh()
        if done >= total:
            bar.close()

    s = improve(policy, data, out, cfg, log=(lambda _m: None) if a.json else tqdm.write, progress=progress,
                backend=a.backend, address=a.address)
    for bar in bars.values():
        bar.close()
    from experiments.improve_report import markdown, plot

    (out / "improve.md").write_text(markdown(s) + "\n")
    if a.figure:
        plot({f"from {s['start_policy']} on {s['start_data']}": s}, a.figure)
    if a.json:
        print(json.dumps(s, default=str))
        return
    print(f"wrote {out}/improve.json; the last round's policy is {out}/{s['rounds'][-1]['policy']}")
    for row in s["rounds"]:
        one = row["one_sample"]
        measured = "" if one is None else f"; one sample {100 * one['success_rate']:.1f} % of {one['n']}"
        learnt = f"kept {row['kept']} grasps"
        if s.get("kind") == "basin":
            learnt = f"played {row['rollouts']} tries" + (f", adopted {row['kept']} grasps" if row["kept"] else "")
        print(f"  round {row['round']}: {learnt}; grasped {row['grasped_targets']} of {row['targets']} "
              f"targets ({row['rollouts']} rollouts), {row['demos']} demos{measured}")


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``improve`` to the ``spiroflow`` parser."""
    p = sub.add_parser("improve", help="learn from the policy's own verified grasps, round by round",
                       description="Each round: sample N candidates at K fresh uniform targets, run them in one "
                                   "batch, keep up to M verified grasps per target as demos (source 'policy') in a "
                                   "copy of the dataset, fine-tune the policy on it and measure one open-loop sample "
                                   "over R_val. Resumes where a killed run stopped.")
    p.add_argument("--policy", required=True, type=policy_arg, metavar="CKPT", help=POLICY_HELP)
    p.add_argument("--data", help="dataset .h5 (default: the shipped 30-demo dataset); never written")
    p.add_argument("--rounds", type=int_in(1, 100), default=3, help="rounds (default 3)")
    p.add_argument("--targets", type=int_in(1, 5000), default=200, metavar="K", help="fresh targets per round (default 200)")
    p.add_argument("--verify", type=int_in(1, MAX_VERIFY), default=32, metavar="N", help="candidates per target (default 32)")
    p.add_argument("--keep", type=int_in(1, MAX_VERIFY), default=1, metavar="M", help="grasps kept per target (default 1)")
    p.add_argument("--robust", action="store_true",
                   help="robust grasps first: play each target's best 4 verified candidates again with the object "
                        "moved 10 mm and with 0.3 N of smooth force noise, and keep those that survive the most")
    p.add_argument("--adopt", action="store_true",
                   help="a basin policy: play its open-loop choice at every target and the other candidates only "
                        "where it missed; keep the best grasp found there as a new demo and measure its basin")
    p.add_argument("--adopt-tries", type=int_in(1, MAX_VERIFY), default=1, metavar="T",
                   help="with --adopt: try a missed target's T best grasps in turn until one replays from its stored "
                        "form (default 1: the best only)")
    p.add_argument("--flow", type=policy_arg, metavar="CKPT",
                   help="a basin policy: put this flow beside it first, in place of any it has; its draws are the "
                        "candidates past each target's 16 best demos (default: the policy's own flow, if any)")
    p.add_argument("--basin", type=int_in(0, 100_000), default=0, metavar="N",
                   help="also measure how many of each policy's own one-sample grasps at N R_val targets survive "
                        "those perturbations (default 0: skip)")
    p.add_argument("--demo-weight", type=float_in(0.0, 1000.0, lo_open=True), default=1.0, metavar="W",
                   help="draw the original demos W times as often as the policy's own grasps in training (default 1)")
    p.add_argument("--region", default="all", choices=sorted(REGIONS), help="where the targets are drawn (default all)")
    p.add_argument("--iters", type=int_in(0, 1_000_000), default=2000, help="training steps per round (default 2000)")
    p.add_argument("--lr", type=float_in(0.0, 1.0, lo_open=True), default=1e-3, help="Adam learning rate (default 1e-3)")
    p.add_argument("--scratch", action="store_true", help="train each round from scratch instead of fine-tuning")
    p.add_argument("--steps", type=int_in(1, 1000), default=30, help="Euler steps (default 30)")
    p.add_argument("--eval-n", type=int_in(0, 100_000), default=1000, metavar="N",
                   help="R_val targets of each round's one-sample measurement, seed 0 (default 1000; 0 skips it)")
    p.add_argument("--curve", action="store_true",
                   help="also measure each round over R_val with seed 1 and over 200 training-band targets")
    p.add_argument("--confirm-seed", type=int_in(2, 7_918_999), metavar="S",
                   help="also measure the start and each round over as many R_val targets of seed S: targets no "
                        "choice was made on, to confirm one made on seeds 0 and 1 (a resumed run measures only this)")
    p.add_argument("--seed", type=seed_int, default=0, help="seeds the round targets and candidates (default 0)")
    p.add_argument("--threads", type=int_in(1, 256), default=2, help="rollout threads (default 2)")
    p.add_argument("--backend", default="local", choices=BACKENDS, help="where the candidates' rollouts run (default local)")
    p.add_argument("--address", help="Ray cluster address (with --backend ray; default $RAY_ADDRESS or a local Ray)")
    device_flag(p, "training and sampling")
    p.add_argument("--figure", metavar="PNG", help="also draw the curve of one sample over the rounds here")
    p.add_argument("-o", "--output", required=True, metavar="DIR")
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line of stdout")
    p.set_defaults(func=_cmd_improve)
