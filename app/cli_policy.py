"""CLI subcommands for policies: ``train``, ``eval`` and ``sample``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from app.cli_args import POLICY_HELP, device_flag, finite, float_in, int_in, policy_arg, seed_int
from data import dataset
from data.curves import N_SAMPLES
from data.demo import QUALITIES
from data.region import REGIONS, region
from sim import ObjectSpec
from sim.errors import UsageError
from sim.limits import (
    DEFAULT_OBJECT,
    LR_SCHEDULES,
    MAX_ITERS,
    MAX_NOISE_SCALE,
    MAX_TARGETS,
    MAX_VERIFY,
    MODELS,
    TIME_SCALE_RANGE,
    TRAIN_BATCH,
    TRAIN_ITERS,
    TRAIN_LR,
    TRAIN_VAL_EVERY,
)

# torch and the policy package load only when a policy command runs, so every other subcommand
# (and --help) starts fast.
PATCHES = tuple(p for p in range(1, N_SAMPLES + 1) if N_SAMPLES % p == 0)
"""DiT temporal patches: timesteps per token, a divisor of the N action steps."""


def _emit(payload: dict[str, Any], as_json: bool, lines: list[str]) -> None:
    print(json.dumps(payload) if as_json else "\n".join(lines))


# -- library functions -------------------------------------------------------------------------
def run_train(data: str | Path | None, cfg: Any, out: str | Path, resume: str | Path | None = None,
              show_progress: bool = True, tensorboard: bool = False, device: str = "cpu") -> dict[str, Any]:
    """Train (or resume) with a ``policy.train.TrainConfig``; returns a summary with the checkpoint paths
    (``tensorboard``: the curves also as TensorBoard event files in ``out/tensorboard``)."""
    from policy.train import Progress, Trainer

    trainer = Trainer(data or dataset.DEFAULT_DATASET, cfg, out, tensorboard=tensorboard, device=device)
    if resume is not None:
        trainer.resume(resume)
    bar = tqdm(total=cfg.iters, initial=trainer.state.step, desc=f"train {cfg.model}", unit="it",
               dynamic_ncols=True, disable=not show_progress)

    def on_progress(p: Progress) -> None:
        if p.total != bar.total:  # 'basin' counts the rollouts that measure its basins, not steps
            bar.reset(total=p.total)
            bar.unit, bar.desc = "rollout", "basins"
        bar.update(p.step - bar.n)
        post = {"loss": f"{p.loss:.4f}"} if p.loss == p.loss else {}  # NaN: no loss (the replay kinds)
        if trainer.state.history:
            post["val"] = f"{trainer.state.history[-1]['val']:.4f}"
        bar.set_postfix(post)

    with bar:
        st = trainer.run(on_progress)
    return {
        "model": cfg.model, "kind": cfg.kind, "params": trainer.policy().num_params(), "iters": st.step,
        "best_val": st.best_val, "best_step": st.best_step, "wall_s": round(st.wall_s, 1),
        "n_train_demos": trainer.n_train, "n_valid_demos": trainer.n_valid,
        "best": str(Path(out) / "best.pt"), "last": str(Path(out) / "last.pt"), "history": st.history,
        "config": str(Path(out) / "config.json"),
    }


def run_sample(ckpt: str | Path, target: tuple[float, float], n: int = 100, steps: int = 30, seed: int = 0,
               out: str | Path | None = None, execute_them: bool = True, noise_scale: float = 1.0,
               cage: bool = False, verify_n: int = 1, device: str = "cpu") -> dict[str, Any]:
    """Sample n sequences at one target; optionally execute them all (``cage``: with the caging
    test) and plot the distribution. With ``verify_n`` = N > 1 each of the n is the best of N
    candidates checked in simulation (n·N rollouts; they are executed anyway)."""
    from policy.evaluate import force_band_plot
    from policy.policy import load
    from policy.verify import choose

    pol = load(ckpt, device)
    target = pol.sim_config.workspace.validate(target)
    targets = np.repeat(np.array([target]), n, axis=0)
    s, checked = choose(pol, targets, verify_n, steps=steps, seed=seed, noise_scale=noise_scale, check_cage=cage,
                        run_single=execute_them)
    payload: dict[str, Any] = {
        "target": list(target), "n": n, "steps": s.steps, "seed": seed, "noise_scale": noise_scale, "verify": verify_n,
        "forces": np.round(s.forces, 4).tolist(), "durations": np.round(s.durations, 4).tolist(),
    }
    grasped = None
    if checked is not None and verify_n > 1:
        payload["candidates_grasped"] = int(checked.grasped.sum())
    if checked is not None:
        grasped = np.array([r.enclosed for r in checked.results])
        payload["grasped"] = int(grasped.sum())
        payload["caged"] = int(sum(r.caged for r in checked.results)) if cage else None
    if out is not None:
        title = (f"{n} samples at ({target[0]:.3f}, {target[1]:.3f}) m, {s.steps} steps"
                 + (f": {payload['grasped']}/{n} grasp" if grasped is not None else ""))
        payload["png"] = str(force_band_plot(s, out, title, grasped))
    return payload


# -- handlers ----------------------------------------------------------------------------------
TRAIN_FLAGS = {"model": "--model", "iters": "--iters", "batch": "--batch", "lr": "--lr", "seed": "--seed",
               "tau": "--tau", "patch": "--patch", "val_every": "--val-every", "max_demos": "--max-demos",
               "exclude_quality": "--exclude-quality", "no_mirror": "--no-mirror", "lr_schedule": "--lr-schedule",
               "cond_octaves": "--cond-octaves"}
"""The flags a run's config.json replaces (``train --config``)."""


def _train_config(a: argparse.Namespace) -> tuple[Any, str | Path | None]:
    """The training settings and data: from the flags, or all of them from ``--config`` (which
    refuses the flags it replaces, and data that is not the run's)."""
    from policy import run_config
    from policy.train import TrainConfig

    if a.config is None:
        try:
            return TrainConfig(model=a.model, iters=a.iters, batch=a.batch, lr=a.lr, seed=a.seed, tau=a.tau,
                               patch=a.patch, val_every=a.val_every, mirror=not a.no_mirror, max_demos=a.max_demos,
                               exclude_quality=tuple(a.exclude_quality), lr_schedule=a.lr_schedule, cond_octaves=a.cond_octaves), a.data
        except ValueError as e:
            raise UsageError(str(e)) from None
    given = [flag for dest, flag in TRAIN_FLAGS.items() if getattr(a, dest) != a.train_defaults[dest]]
    if given:
        raise UsageError(f"--config holds every training setting; drop {', '.join(given)}")
    rc = run_config.read(a.config)
    if rc.get("init") is not None:
        raise UsageError(f"{a.config}: that run fine-tuned another policy (spiroflow improve); repeat the improve run")
    return run_config.train_config(rc), run_config.data_file(rc, a.config, a.data)


def _cmd_train(a: argparse.Namespace) -> None:
    cfg, data = _train_config(a)
    res = run_train(data, cfg, a.output, a.resume, show_progress=not a.json, tensorboard=a.tensorboard, device=a.device)
    _emit(res, a.json, [
        f"trained {res['model']} ({res['params']:,} parameters) for {res['iters']} iterations in {res['wall_s']:.0f} s "
        f"on {res['n_train_demos']} demos",
        f"best validation MSE {res['best_val']:.4f} at step {res['best_step']}: {res['best']}",
    ])


def _cmd_eval(a: argparse.Namespace) -> None:
    from policy.evaluate import evaluate
    from policy.policy import load

    pol = load(a.policy, a.device)
    bar = tqdm(total=a.n, desc="rollouts", unit="trial", dynamic_ncols=True, disable=a.json)
    with bar:
        bar.total = a.n * a.verify
        s = evaluate(pol, a.n, a.seed, a.steps, region(a.region), ObjectSpec.parse(a.object), a.time_scale,
                     out_dir=a.output, progress=bar.update, noise_scale=a.noise_scale, check_cage=a.cage,
                     verify_n=a.verify)
    lo, hi = s["ci95"]
    tr = s["training_region"]
    caged = "caged not tested (--cage)" if s["caged"] is None else f"caged {100 * s['caged']['success_rate']:.1f} %"
    how = f", best of {a.verify} checked in simulation" if a.verify > 1 else " (one open-loop sample per target)"
    lines = [
        f"{s['policy']} policy, {s['steps']} Euler steps{how}: {100 * s['success_rate']:.1f} % grasped "
        f"(95 % CI {100 * lo:.1f}–{100 * hi:.1f} %) over {s['n']} uniform targets in '{s['region']}'",
        f"  {caged}; inside the training region "
        + (f"{100 * tr['success_rate']:.1f} % of {tr['n']}" if tr["n"] else "no targets"),
        f"  sampling {s['sample_s']:.1f} s, simulation {s['simulate_s']:.1f} s",
    ]
    if a.output:
        lines.append(f"  wrote {a.output}/eval.json and eval.png")
    _emit(s, a.json, lines)


def _cmd_sample(a: argparse.Namespace) -> None:
    res = run_sample(a.policy, (a.target[0], a.target[1]), a.n, a.steps, a.seed, a.output, not a.no_execute,
                     a.noise_scale, a.cage, a.verify, a.device)
    lines = [f"{res['n']} sequences at ({res['target'][0]:.3f}, {res['target'][1]:.3f}) m, {res['steps']} steps; "
             f"durations {min(res['durations']):.2f}–{max(res['durations']):.2f} s"]
    if "grasped" in res:
        caged = "caging not tested (--cage)" if res["caged"] is None else f"{res['caged']} caged"
        best = (f" (each the best of {res['verify']}; {res['candidates_grasped']} of {res['n'] * res['verify']} "
                "candidates grasped)" if res["verify"] > 1 else "")
        lines.append(f"  {res['grasped']}/{res['n']} grasp (enclosed){best}, {caged}")
    if "png" in res:
        lines.append(f"  wrote {res['png']}")
    _emit(res, a.json, lines)


def _cmd_reproduce(a: argparse.Namespace) -> None:
    from experiments.reproduce import ReproduceConfig, main_only, quick, reproduce

    data = Path(a.data) if a.data else dataset.DEFAULT_DATASET
    cfg = ReproduceConfig(data=data, iters=a.iters, lr=a.lr, table_demos=a.table_demos, table_trials=a.table_trials,
                          eval_n=a.n, size_iters=a.size_iters, seed=a.seed, patch=a.patch,
                          coverage=Path(a.coverage) if a.coverage else None)
    if a.quick:
        cfg = quick(cfg)
    if a.main_only:
        cfg = main_only(cfg)
    dataset.validate(cfg.data)  # a bad dataset fails here, in one line, before any training
    report = reproduce(a.output, cfg, log=(lambda _m: None) if a.json else print)
    if a.json:
        print(json.dumps(report, default=float))


def _json_flag(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--json", action="store_true", help="print one JSON object as the last line of stdout")


def _verify_flag(sp: argparse.ArgumentParser, what: str) -> None:
    sp.add_argument("--verify", type=int_in(1, MAX_VERIFY), default=1, metavar="N",
                    help=f"{what} the best of N samples checked in simulation (1..{MAX_VERIFY}; default 1 = "
                         "the paper's single open-loop sample)")


def _noise_flag(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--noise-scale", type=float_in(0.0, MAX_NOISE_SCALE), default=1.0, metavar="S",
                    help="std of the flow's starting noise (default 1; 0 = one deterministic sequence per target)")


def register(sub: argparse._SubParsersAction) -> None:
    """Add the policy subcommands (train, eval, sample, reproduce) to the ``spiroflow`` parser."""
    for add in (_add_train, _add_eval, _add_sample, _add_reproduce):
        add(sub)


def _add_train(sub: argparse._SubParsersAction) -> None:
    t = sub.add_parser("train", help="train a flow policy or a baseline on a demo dataset")
    t.add_argument("--data", help="dataset .h5 (default: the shipped 30-demo dataset)")
    t.add_argument("--model", default="light", choices=MODELS, help="flow sizes light|paper, or a baseline (default light)")
    t.add_argument("--iters", type=int_in(0, MAX_ITERS), default=TRAIN_ITERS, help=f"optimiser steps (default {TRAIN_ITERS})")
    t.add_argument("--batch", type=int_in(1, 65_536), default=TRAIN_BATCH)
    t.add_argument("--lr", type=float_in(0.0, 1.0, lo_open=True), default=TRAIN_LR, help=f"Adam learning rate (default {TRAIN_LR:g}, the paper's)")
    t.add_argument("--lr-schedule", default="constant", choices=LR_SCHEDULES,
                   help="constant (the paper) or cosine: the rate falls to 0 over --iters (default constant)")
    t.add_argument("--seed", type=seed_int, default=0)
    t.add_argument("--tau", default="uniform", help="flow-time sampler: uniform|beta|logit_normal")
    t.add_argument("--patch", type=int, choices=PATCHES, default=1, help="timesteps per DiT token (1 = the paper)")
    t.add_argument("--cond-octaves", type=int_in(0, 12), default=0,
                   help="Fourier features of the target, octaves (flow; default 0 = the raw target, as the paper)")
    t.add_argument("--val-every", type=int_in(1, 10_000_000), default=TRAIN_VAL_EVERY)
    t.add_argument("--max-demos", type=int_in(0, 1_000_000), default=0, help="use only the first K training demos (0 = all)")
    t.add_argument("--exclude-quality", action="append", default=[], choices=QUALITIES, metavar="QUALITY",
                   help="leave out demos labelled so (good, bad or unlabelled; repeatable), e.g. bad")
    t.add_argument("--no-mirror", action="store_true", help="do not add mirrored demos")
    t.add_argument("--resume", metavar="LAST.pt", help="continue a run exactly from its last.pt")
    t.add_argument("--config", metavar="CONFIG.json", help="repeat a run: every training setting and the data "
                   "(checked by SHA-256) from its config.json; --data gives the file if it has moved")
    device_flag(t, "training")
    t.add_argument("--tensorboard", action="store_true",
                   help="also write the loss and validation curves as TensorBoard event files (the tensorboard extra)")
    t.add_argument("-o", "--output", required=True, metavar="DIR")
    _json_flag(t)
    t.set_defaults(func=_cmd_train, train_defaults={d: t.get_default(d) for d in TRAIN_FLAGS})


def _add_eval(sub: argparse._SubParsersAction) -> None:
    e = sub.add_parser("eval", help="success rate over uniform targets, one open-loop execution each")
    e.add_argument("--policy", required=True, type=policy_arg, metavar="CKPT", help=POLICY_HELP)
    e.add_argument("--n", type=int_in(1, MAX_TARGETS), default=1000)
    e.add_argument("--seed", type=seed_int, default=0)
    e.add_argument("--steps", type=int_in(1, 1000), default=30, help="Euler steps (default 30)")
    e.add_argument("--region", default="all", choices=sorted(REGIONS))
    e.add_argument("--object", default=DEFAULT_OBJECT, metavar="SHAPE:SIZE")
    e.add_argument("--time-scale", type=float_in(*TIME_SCALE_RANGE), default=1.0,
                   help="play each sequence over s·T ({:g}–{:g}; default 1)".format(*TIME_SCALE_RANGE))
    _noise_flag(e)
    _verify_flag(e, "execute at each target")
    device_flag(e, "sampling")
    e.add_argument("--cage", action="store_true",
                   help="also run the caging pull test on every enclosed grasp (reports 'caged'; several times "
                        "the physics of the grasp itself)")
    e.add_argument("-o", "--output", metavar="DIR", help="write eval.json and eval.png here")
    _json_flag(e)
    e.set_defaults(func=_cmd_eval)


def _add_sample(sub: argparse._SubParsersAction) -> None:
    s = sub.add_parser("sample", help="sample force sequences at one target, plot them and count grasps")
    s.add_argument("--policy", required=True, type=policy_arg, metavar="CKPT", help=POLICY_HELP)
    s.add_argument("--target", nargs=2, type=finite, required=True, metavar=("X", "Z"))
    s.add_argument("--n", type=int_in(1, 10_000), default=100)
    s.add_argument("--steps", type=int_in(1, 1000), default=30)
    s.add_argument("--seed", type=seed_int, default=0)
    s.add_argument("--no-execute", action="store_true", help="only sample, do not simulate")
    s.add_argument("--cage", action="store_true", help="also run the caging pull test on the enclosed ones")
    _noise_flag(s)
    _verify_flag(s, "each returned sequence is")
    device_flag(s, "sampling")
    s.add_argument("-o", "--output", metavar="FILE.png", help="force-distribution plot")
    _json_flag(s)
    s.set_defaults(func=_cmd_sample)


def _add_reproduce(sub: argparse._SubParsersAction) -> None:
    r = sub.add_parser("reproduce", help="the paper's policy results: baseline table, DiT sizes, 1000-target success",
                       description="Train and evaluate the baseline table (10 demos: MLP, CNN, Transformer, flow, "
                                   "nearest demo), light vs paper DiT, and the light flow policy over 1000 uniform "
                                   "R_val targets at 30/4/1 Euler steps; writes reproduce.md and reproduce.json. "
                                   "About an hour on 2 CPU cores with the defaults; --quick runs a smoke version.")
    r.add_argument("--data", help="dataset .h5 (default: the shipped 30-demo dataset)")
    r.add_argument("--iters", type=int_in(1, MAX_ITERS), default=1500, help="optimiser steps per model (default 1500)")
    r.add_argument("--lr", type=float_in(0.0, 1.0, lo_open=True), default=1e-3, help="Adam learning rate (default 1e-3 for short CPU runs)")
    r.add_argument("--table-demos", type=int_in(1, 1_000_000), default=10, help="training demos of the baseline table (default 10)")
    r.add_argument("--table-trials", type=int_in(1, 1_000_000), default=100, help="targets per model in the table (default 100)")
    r.add_argument("--n", type=int_in(1, 1_000_000), default=1000, help="targets of the main result (default 1000)")
    r.add_argument("--size-iters", type=int_in(1, 1_000_000), default=150,
                   help="steps for each DiT size (default 150: a paper-size step takes seconds on a CPU)")
    r.add_argument("--seed", type=seed_int, default=0)
    r.add_argument("--patch", type=int, choices=PATCHES, default=4, help="DiT temporal patch (default 4; the paper: 1)")
    r.add_argument("--coverage", metavar="COVERAGE.json", help="quote the expert from a `spiroflow coverage` run")
    r.add_argument("--quick", action="store_true", help="tiny budgets: checks the pipeline in a few minutes")
    r.add_argument("--main-only", action="store_true",
                   help="only the main result (all demos, one sample per R_val target): skips the baseline table and "
                        "the DiT sizes, about a quarter of the time")
    r.add_argument("-o", "--output", required=True, metavar="DIR")
    _json_flag(r)
    r.set_defaults(func=_cmd_reproduce)
