"""A policy that learns from its own verified grasps (rejection-sampling fine-tuning, with the
simulator as the judge).

At most targets one of the policy's own samples grasps; the single sample often does not. Each
round turns that search into data:

1. draw K fresh uniform targets (their own seed per round, never an evaluation seed);
2. sample N candidates per target and run them all in one batch (``policy.verify``);
3. keep up to M verified grasps per target (best first, by the verification's rank) and record each
   exactly as a saved demo is recorded (forces, target, duration, states at the dataset rate),
   ``source = "policy"``, with the round and the parent policy in its ``provenance``;
4. append them to a copy of the dataset (the input file is never written; the original demos stay);
5. train the next policy (a fine-tune of the previous weights by default, or from scratch) and
   measure it: one open-loop sample over uniform R_val targets.

A 'basin' policy (replay with measured basins) learns differently: its candidates are replays of
its own demos, so a kept grasp would mostly copy one of them. Instead every verified try, a miss as
much as a grasp, is one more measurement of the tried demo's basin at that target; the next policy
is the parent with them added (``policy.basins.add_tries``), and no demo is appended. With
``adopt`` it also keeps, where its open-loop choice missed, the best grasp its search found there as a
new demo at that target, and grows its memory by it (``experiments.basin_round``).

Every phase leaves its output in the round's folder, so a killed run goes on where it stopped:
``kept.json`` (after the batch), ``demos.h5`` (after the append), ``train/last.pt`` (training
resumes exactly), ``eval.json``; ``improve.json`` sums the rounds up.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from data import dataset
from data.region import REGIONS
from experiments.basin_round import adopted_grasps, grow_cost, grown, learned
from experiments.extend import check_compatible
from experiments.recording import record_kept
from experiments.reporting import hardware, jsonable, phase_counter
from policy.evaluate import evaluate
from policy.policy import Policy, Samples, load
from policy.robust import ROBUST_TOP, own_basin, survived
from policy.train import TrainConfig, train_to
from policy.verify import enclosing_best_first, verify
from sim.backends import make_runner
from sim.errors import SpiroflowError
from sim.limits import MAX_VERIFY
from sim.rollout import BatchRunner

TARGET_SEED_SALT = 7_919_000
"""Added to the run's seed (and the round) for each round's targets: evaluations draw with seeds 0
and 1, so a round never learns at the targets it is measured on."""
MAX_TARGETS_PER_ROUND = 5000
WHAT = "Rounds of learning from the policy's own verified grasps"
"""What an ``improve.json`` record measures (its ``record.what``; ``app.cli_records`` says the same, without
importing torch)."""
Log = Callable[[str], None]


class ImproveError(SpiroflowError):
    """A setting or input that an improvement run cannot use (bad input)."""


@dataclass(frozen=True)
class ImproveConfig:
    """One improvement run.

    Attributes:
        rounds: Rounds of verify → keep → train.
        targets: K fresh uniform targets per round.
        verify: N candidates sampled and checked per target.
        keep: M verified grasps kept per target at most (best first).
        region: Where the targets are drawn (a key of ``data.region.REGIONS``).
        iters: Optimiser steps of each round's training.
        lr: Adam learning rate of each round's training.
        warm: Fine-tune the previous round's weights (True) or train from scratch (False).
        steps: Euler steps of the sampler.
        eval_n: Uniform R_val targets of each round's one-sample measurement (0: skip it).
        eval_seed: Their seed (an evaluation seed: 0 as the README's numbers).
        seed: Seeds the round targets and the candidate draws.
        n_threads: Rollout threads.
        robust: Robust grasps first: the best verified candidates of a target are played again
            under small perturbations (``policy.robust``) and those that survive the most are kept.
        basin_n: Also measure the basin of each round's own grasps: one sample at this many R_val
            targets (the evaluation seed), each grasp played under the same perturbations (0: skip).
        demo_weight: How much more often training draws the original demos than the policy's own
            grasps (1: alike).
        curve: Also measure, at the start and after each round, one sample over ``eval_n`` R_val
            targets of the other evaluation seed and over 200 training-band targets.
        confirm_seed: Also measure, at the start and after each round, one sample over ``eval_n``
            R_val targets of this seed: targets that neither the start nor a choice between rounds
            was made on, to confirm a decision taken on the evaluation seeds (None: skip).
        adopt: A basin policy plays its open-loop choice at every round target and its other
            candidates only where that missed, and keeps the best grasp found there as a new demo.
        adopt_tries: With ``adopt``: a missed target's best grasps tried in rank order until one
            replays from its stored form (``experiments.recording``); 1, the best only.
    """

    rounds: int = 3
    targets: int = 200
    verify: int = 32
    keep: int = 1
    region: str = "all"
    iters: int = 2000
    lr: float = 1e-3
    warm: bool = True
    steps: int = 30
    eval_n: int = 1000
    eval_seed: int = 0
    seed: int = 0
    n_threads: int = 2
    device: str = "cpu"
    """Where training and sampling run (auto|cpu|cuda)."""
    robust: bool = False
    basin_n: int = 0
    demo_weight: float = 1.0
    curve: bool = False
    confirm_seed: int | None = None
    adopt: bool = False
    adopt_tries: int = 1

    def __post_init__(self) -> None:
        checks = {"rounds": (self.rounds, 1, 100), "targets": (self.targets, 1, MAX_TARGETS_PER_ROUND),
                  "verify": (self.verify, 1, MAX_VERIFY), "keep": (self.keep, 1, MAX_VERIFY),
                  "iters": (self.iters, 0, 1_000_000), "steps": (self.steps, 1, 1000), "eval_n": (self.eval_n, 0, 100_000),
                  "basin_n": (self.basin_n, 0, 100_000), "n_threads": (self.n_threads, 1, 256),
                  "adopt_tries": (self.adopt_tries, 1, MAX_VERIFY)}
        for name, (v, lo, hi) in checks.items():
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ImproveError(f"{name} must be an integer in {lo}..{hi}, got {v!r}")
        if self.confirm_seed is not None and (isinstance(self.confirm_seed, bool) or not isinstance(self.confirm_seed, int)
                                              or not 2 <= self.confirm_seed < TARGET_SEED_SALT):
            raise ImproveError(f"confirm_seed must be an integer in 2..{TARGET_SEED_SALT - 1} (0 and 1 are the "
                               f"evaluation seeds), got {self.confirm_seed!r}")
        if self.adopt and (self.verify < 2 or self.keep != 1 or self.robust):
            raise ImproveError("adopt keeps one grasp per missed target among its other candidates: it needs "
                               f"verify >= 2, keep 1 and no robust (got verify {self.verify}, keep {self.keep})")
        if self.adopt_tries > 1 and not self.adopt:
            raise ImproveError(f"adopt_tries ({self.adopt_tries}) names the grasps an adopting round tries: it needs adopt")
        if self.keep > self.verify:
            raise ImproveError(f"keep ({self.keep}) cannot exceed verify ({self.verify}): it keeps verified candidates")
        if self.region not in REGIONS:
            raise ImproveError(f"unknown region {self.region!r}; choose one of {', '.join(sorted(REGIONS))}")
        if not (0 < self.lr <= 1):
            raise ImproveError(f"lr must be in (0, 1], got {self.lr!r}")
        if not (0 < self.demo_weight <= 1000):
            raise ImproveError(f"demo_weight must be in (0, 1000], got {self.demo_weight!r}")


def round_targets(cfg: ImproveConfig, r: int) -> np.ndarray:
    """Round ``r``'s K uniform targets (K, 2) [m]."""
    return REGIONS[cfg.region].sample(cfg.targets, seed=TARGET_SEED_SALT + 1000 * cfg.seed + r, spread=False)


def kept_grasps(policy: Policy, targets: np.ndarray, cfg: ImproveConfig, r: int,
                progress: Callable[[int], None] | None = None, runner: Any | None = None) -> dict[str, Any]:
    """Sample N candidates per target, run them in one batch, keep up to M grasps per target.

    Returns what ``kept.json`` holds: per kept grasp its target, forces (80, 2) [N], duration [s],
    verdict (and with ``cfg.robust`` its surviving share); and the round's counts (targets with a
    grasp, rollouts)."""
    runner = runner or BatchRunner(policy.sim_config, n_threads=cfg.n_threads)
    reps = np.repeat(targets, cfg.verify, axis=0)  # (K·N, 2): a target's candidates are adjacent
    s = policy.sample(reps, steps=cfg.steps, seed=cfg.seed * 1000 + r)
    v = verify(policy, targets, cfg.verify, steps=cfg.steps, samples=s, runner=runner, progress=progress)
    orders = [enclosing_best_first(g) for g in v.candidates]
    shares: dict[int, float] = {}
    played = 0
    if cfg.robust:  # the best few of each target played under the perturbations; the survivors first
        top = max(ROBUST_TOP, cfg.keep)
        rows = [i * cfg.verify + k for i, o in enumerate(orders) for k in o[:top]]
        part = Samples(s.forces[rows], s.durations[rows], s.seed, s.steps)
        held, n_played = survived(policy, reps[rows], part, [(cfg.seed, r, row) for row in rows], runner=runner)
        shares = dict(zip(rows, (held / np.maximum(n_played, 1)).tolist(), strict=True))
        played = int(n_played.sum())
        for i, o in enumerate(orders):
            mine = {k: shares[i * cfg.verify + k] for k in o[:top]}
            orders[i] = sorted(mine, key=mine.__getitem__, reverse=True)  # stable: the rank breaks ties
    kept = []
    for i, group in enumerate(v.candidates):
        for k in orders[i][: cfg.keep]:
            row = i * cfg.verify + k
            kept.append({"target": targets[i].tolist(), "forces": s.forces[row].tolist(),
                         "duration_s": float(s.durations[row]), "result": group[k].to_dict(),
                         **({"robust_share": shares[row]} if cfg.robust else {})})
    tries = {}
    if policy.kind == "basin":  # which demo each candidate replayed, and whether it grasped: all of it is learnt
        tries = {"tries": {"demos": policy.replay_indices(reps).tolist(),
                           "hits": [int(res.enclosed) for g in v.candidates for res in g]}}
    return {"round": r, "targets": len(targets), "grasped_targets": int((v.grasped > 0).sum()),
            "candidates_grasped": int(v.grasped.sum()), "rollouts": len(targets) * cfg.verify,
            "robust_rollouts": played, "kept": kept, **tries,
            **({"robust_shares": [[shares[i * cfg.verify + k] for k in o] for i, o in enumerate(orders)]} if cfg.robust else {})}


def _phase_seconds(kept: dict[str, Any], rd: Path, ev: dict[str, Any] | None) -> dict[str, float | None]:
    """What each phase of a round cost when it ran [s] (kept in the round's files, so a resumed run
    still reports it; None where a file made before this was recorded has no time)."""
    log_file = rd / "train" / "log.json"
    train = json.loads(log_file.read_text()).get("wall_s") if log_file.is_file() else None
    measure = None if ev is None else ev.get("sample_s", 0.0) + ev.get("simulate_s", 0.0)
    return {"verify": kept.get("wall_s"), "train": train, "measure": measure, "grow": grow_cost(rd / "grow")[1]}


def _measure(policy: Policy, cfg: ImproveConfig, path: Path, log: Log, n: int | None = None, seed: int | None = None,
             region: str = "all") -> dict[str, Any]:
    """One open-loop sample over ``n`` (default ``cfg.eval_n``) uniform targets of ``region`` drawn
    with ``seed`` (default ``cfg.eval_seed``), kept in ``path``: a resumed run does not measure again."""
    n = cfg.eval_n if n is None else n
    seed = cfg.eval_seed if seed is None else seed
    if not path.is_file():
        e = evaluate(policy, n, seed, cfg.steps, region=REGIONS[region], n_threads=cfg.n_threads)
        e["hits"] = [t["success"] for t in e.pop("trials")]  # per target, for paired comparisons
        path.write_text(json.dumps(jsonable(e)))
    ev: dict[str, Any] = json.loads(path.read_text())
    log(f"  one sample over {n} {'R_val' if region == 'all' else region} targets (seed {seed}): "
        f"{100 * ev['success_rate']:.1f} %")
    return ev


CURVE_BAND_N = 200
"""Training-band targets of the curve's band measurement."""


def other_seed(eval_seed: int) -> int:
    """The evaluation seed the curve measures beside ``eval_seed`` (seeds 0 and 1 are the evaluation seeds)."""
    return 1 if eval_seed != 1 else 0


def _curve(policy: Policy, cfg: ImproveConfig, folder: Path, stem: str, log: Log) -> dict[str, Any] | None:
    """With ``cfg.curve``: one sample over ``cfg.eval_n`` R_val targets of the other evaluation seed
    and over 200 band targets (at most ``eval_n``; files ``<stem>_seed<k>.json`` and ``<stem>_band.json``
    in ``folder``); with ``cfg.confirm_seed``, also over ``eval_n`` R_val targets of that seed
    (``<stem>_seed<S>.json``, key ``confirm``). None when neither is asked or ``eval_n`` is 0."""
    if not cfg.eval_n or not (cfg.curve or cfg.confirm_seed is not None):
        return None
    got: dict[str, dict[str, Any]] = {}
    if cfg.curve:
        other = other_seed(cfg.eval_seed)
        got["other_seed"] = _measure(policy, cfg, folder / f"{stem}_seed{other}.json", log, seed=other)
        got["band"] = _measure(policy, cfg, folder / f"{stem}_band.json", log, n=min(CURVE_BAND_N, cfg.eval_n),
                               region="train")
    if cfg.confirm_seed is not None:
        got["confirm"] = _measure(policy, cfg, folder / f"{stem}_seed{cfg.confirm_seed}.json", log, seed=cfg.confirm_seed)
    return {k: {f: v[f] for f in ("n", "seed", "success_rate", "ci95")} for k, v in got.items()}


def _basin(policy: Policy, cfg: ImproveConfig, path: Path, runner: Any, log: Log) -> dict[str, Any] | None:
    """The basin of the policy's own one-sample grasps over ``cfg.basin_n`` R_val targets (kept in
    ``path``); None when ``basin_n`` is 0."""
    if not cfg.basin_n:
        return None
    if not path.is_file():
        path.write_text(json.dumps(jsonable(own_basin(policy, cfg.basin_n, cfg.eval_seed, cfg.steps, runner=runner))))
    b: dict[str, Any] = json.loads(path.read_text())
    if b["share"] is not None:
        log(f"  its {b['grasps']} one-sample grasps of {b['n']} keep {100 * b['share']:.1f} % under the perturbations")
    return b


def _train(data: Path, parent: Policy, cfg: ImproveConfig, out: Path, log: Log) -> Path:
    """The round's training (resumed from ``out/last.pt`` when a killed run left one); returns its last.pt."""
    tc_parent = parent.meta.get("train_config", {})
    tc = TrainConfig(model=str(tc_parent.get("model", "light")), patch=int(tc_parent.get("patch", 4)), iters=cfg.iters,
                     lr=cfg.lr, seed=cfg.seed, val_every=max(1, min(500, cfg.iters or 1)), demo_weight=cfg.demo_weight)
    st = train_to(data, tc, out, init=parent if cfg.warm else None, device=cfg.device).state
    log(f"  trained {st.step} steps ({'fine-tune' if cfg.warm else 'from scratch'}); validation MSE {st.best_val:.4f}")
    return out / "last.pt"


def _try_targets(cfg: ImproveConfig, kept: dict[str, Any]) -> np.ndarray:
    """The target (T, 2) [m] of each try of a basin round: named by an adopting round, which plays only
    some candidates; else every round target's ``cfg.verify`` candidates in turn."""
    t = kept["tries"]
    return np.array(t["targets"]) if "targets" in t else np.repeat(round_targets(cfg, int(kept["round"])), cfg.verify, 0)


def _kept_file(policy: Policy, cfg: ImproveConfig, r: int, path: Path, runner: Any,
               progress: Callable[[str, int, int], None] | None) -> dict[str, Any]:
    """Round ``r``'s kept grasps, found once and kept in ``path`` (written whole: a kill mid-batch
    leaves no file, and the batch runs again)."""
    if not path.is_file():
        t0 = time.perf_counter()
        if cfg.adopt:
            kept = adopted_grasps(policy, round_targets(cfg, r), cfg.verify, r, cfg.steps, cfg.seed, runner, progress,
                                  tries=cfg.adopt_tries)
        else:
            tick = phase_counter(f"round {r}: verify", cfg.targets * cfg.verify, progress)
            kept = kept_grasps(policy, round_targets(cfg, r), cfg, r, progress=tick, runner=runner)
        kept["wall_s"] = round(time.perf_counter() - t0, 1)
        tmp = path.with_suffix(".partial")
        tmp.write_text(json.dumps(kept))
        tmp.replace(path)
    got: dict[str, Any] = json.loads(path.read_text())
    return got


def _round_data(policy: Policy, kept: dict[str, Any], cfg: ImproveConfig, rd: Path, data: Path, parent: str,
                src: dataset.Dataset, progress: Callable[[str, int, int], None] | None) -> Path:
    """The round's dataset ``rd/demos.h5``: a copy of ``data`` with the kept grasps recorded as demos
    (a flow's, or an adopting basin round's; in the simulator of the input dataset ``src``), written
    whole, so a kill never leaves half of it."""
    round_data = rd / "demos.h5"
    if not round_data.is_file():
        tmp_data = rd / ".demos.h5.building"
        shutil.copyfile(data, tmp_data)
        if policy.kind == "flow" or cfg.adopt:  # else a basin policy learns its demos' basins instead
            dataset.append(tmp_data, record_kept(policy, kept, parent, progress), cfg=src.cfg)
        tmp_data.replace(round_data)
    return round_data


def improve(policy_path: str | Path, data: str | Path, out_dir: str | Path, cfg: ImproveConfig = ImproveConfig(),
            log: Log = print, progress: Callable[[str, int, int], None] | None = None,
            backend: str = "local", address: str | None = None) -> dict[str, Any]:
    """Run ``cfg.rounds`` rounds from ``policy_path`` on a copy of ``data``; returns the summary
    (``improve.json``). ``progress(phase, done, total)`` reports each phase's rollouts or steps;
    ``backend`` ('local' or 'ray', at ``address``) runs the candidates' rollouts."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    src = dataset.validate(data)
    policy = load(policy_path, cfg.device)
    check_compatible(policy, src)
    if policy.kind not in ("flow", "basin"):
        raise ImproveError(f"improve learns a flow or basin policy; {policy_path} is a {policy.kind} policy")
    if cfg.adopt and policy.kind != "basin":
        raise ImproveError(f"adopt grows a basin policy's memory; {policy_path} is a {policy.kind} policy")
    rows: list[dict[str, Any]] = []
    parent_path, data_path = Path(policy_path), Path(data)
    runner = make_runner(backend, policy.sim_config, (), cfg.n_threads, address)
    start = _measure(policy, cfg, out / "start_eval.json", log) if cfg.eval_n else None  # the curve's first point
    start_curve = _curve(policy, cfg, out, "start_eval", log)
    start_basin = _basin(policy, cfg, out / "start_basin.json", runner, log)
    for r in range(cfg.rounds):
        rd = out / f"round_{r}"
        rd.mkdir(exist_ok=True)
        t0 = time.perf_counter()
        kept = _kept_file(policy, cfg, r, rd / "kept.json", runner, progress)
        log(f"round {r}: {kept['grasped_targets']} of {kept['targets']} targets grasped by one of "
            f"{cfg.verify} candidates; " + (f"keeping {len(kept['kept'])} grasps" if policy.kind == "flow"
                                             else f"learning all {kept['rollouts']} tries"
                                             + (f", adopting {len(kept['kept'])} grasps" if cfg.adopt else "")))
        round_data = _round_data(policy, kept, cfg, rd, data_path, parent_path.name, src, progress)
        n_demos = len(dataset.read(round_data))
        added = n_demos - len(dataset.read(data_path))
        last = (_train(round_data, policy, cfg, rd / "train", log) if policy.kind == "flow"
                else learned(policy, kept["tries"], _try_targets(cfg, kept), rd / "train", log))
        if cfg.adopt and added:
            last = grown(round_data, load(last), rd / "grow", log, r, progress)
        policy = load(last, cfg.device)
        ev = _measure(policy, cfg, rd / "eval.json", log) if cfg.eval_n else None
        curve = _curve(policy, cfg, rd, "eval", log)
        basin = _basin(policy, cfg, rd / "basin.json", runner, log)
        rows.append({"round": r, "targets": kept["targets"], "grasped_targets": kept["grasped_targets"],
                     "kept": added, "not_replayable": len(kept["kept"]) - added, "demos": n_demos,
                     "rollouts": kept["rollouts"],
                     "policy": str(last.relative_to(out)), "one_sample": None if ev is None else
                     {k: ev[k] for k in ("n", "success_rate", "ci95")}, "curve": curve, "basin": basin,
                     "robust_rollouts": kept.get("robust_rollouts", 0), "basin_rollouts": grow_cost(rd / "grow")[0],
                     "phase_s": _phase_seconds(kept, rd, ev), "wall_s_this_run": round(time.perf_counter() - t0, 1)})
        parent_path, data_path = last, round_data
    summary = {"what": "rounds of learning from the policy's own verified grasps", "config": asdict(cfg),
               "start_policy": Path(policy_path).name, "start_data": Path(data).name, "kind": policy.kind,
               "start_one_sample": None if start is None else {k: start[k] for k in ("n", "success_rate", "ci95")},
               "start_curve": start_curve, "start_basin": start_basin,
               "rounds": rows, "hardware": hardware()}
    (out / "improve.json").write_text(json.dumps(jsonable(summary), indent=1))
    return summary
