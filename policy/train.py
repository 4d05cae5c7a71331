"""Training: Adam at 1e-4 (paper), EMA weights, seeded validation on held-out demos, exact resume.

Checkpoints in the output folder (plain dicts, ``torch.load(weights_only=True)``):
``last.pt`` (EMA weights + the full training state for ``--resume``), ``best.pt`` (the EMA weights
with the best validation score so far), ``log.json`` (loss and validation history) and
``config.json`` (everything needed to repeat the run, :mod:`policy.run_config`).
"""

from __future__ import annotations

import copy
import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from data.curves import N_SAMPLES
from data.demo import QUALITIES
from policy import basin_grow as grow
from policy import run_config
from policy.actions import Normalizer, build_set, demo_actions, replay_memory
from policy.baselines import REGRESSORS, RegressorConfig
from policy.basin_measure import memory_basins
from policy.basins import BasinConfig
from policy.device import resolve as resolve_device
from policy.dit import SIZES
from policy.flow import TAU_SAMPLERS, flow_loss
from policy.policy import KINDS, REPLAYS, Policy, build_net, canonical_config
from policy.split import TrainError, load_demos
from policy.tensorboard import TensorBoardCurves
from sim.limits import LR_SCHEDULES, MODELS, TRAIN_BATCH, TRAIN_ITERS, TRAIN_LR, TRAIN_VAL_EVERY


@dataclass(frozen=True)
class TrainConfig:
    """Training settings; defaults suit 2 CPU cores (the paper: Adam 1e-4, 50 k iterations on a GPU).

    Attributes:
        model: 'light' | 'paper' (flow DiT sizes), 'mlp' | 'cnn' | 'transformer', 'nearest', or
            'basin' (replay with measured basins: no optimiser, each training demo played at the
            offsets of ``policy.basins.BasinConfig`` around its target).
        iters: Optimiser steps.
        batch: Sequences per step.
        lr: Adam learning rate (paper: 1e-4).
        seed: Seeds initialisation, batches, noise and τ.
        tau: Flow-time sampler ('uniform' as the paper, 'beta', 'logit_normal').
        ema: EMA decay of the weights that are validated and saved.
        mirror: Add the mirror image of every demo ((x, z) → (−x, z), tendons swapped: an exact
            symmetry of the arm).
        patch: Temporal patch of the DiT (1 = the paper's per-timestep tokens).
        val_every: Validate and checkpoint every this many steps (and at the end).
        val_samples: Seeded samples per held-out demo for the flow's validation.
        val_steps: Euler steps for validation sampling.
        grad_clip: Gradient-norm clip.
        max_demos: Use only the first this many training demos (0 = all), e.g. 10 for the paper's table.
        cond_octaves: Fourier features of the target for the flow's state encoder (DiTConfig; 0 = the
            raw target, as the paper).
        exclude_quality: Leave out demos with these labels (e.g. ``("bad",)``), from training and validation.
        demo_weight: How much more often a batch draws a demo that is not the policy's own (source
            other than 'policy') than one of the policy's verified grasps (1: every demo alike).
        lr_schedule: 'constant' (the paper) or 'cosine': the learning rate falls from ``lr`` to 0 over
            ``iters`` steps as ½·(1 + cos(π·step/iters)) (Loshchilov & Hutter, SGDR, 2017), so the last
            weights settle instead of wandering at the full step size.
    """

    model: str = "light"
    iters: int = TRAIN_ITERS
    batch: int = TRAIN_BATCH
    lr: float = TRAIN_LR
    seed: int = 0
    tau: str = "uniform"
    ema: float = 0.995
    mirror: bool = True
    patch: int = 1
    val_every: int = TRAIN_VAL_EVERY
    val_samples: int = 4
    val_steps: int = 10
    grad_clip: float = 1.0
    max_demos: int = 0
    exclude_quality: tuple[str, ...] = ()
    demo_weight: float = 1.0
    lr_schedule: str = "constant"
    cond_octaves: int = 0

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise TrainError(f"unknown model {self.model!r}; choose one of {', '.join(MODELS)}")
        if self.tau not in TAU_SAMPLERS:
            raise TrainError(f"unknown tau sampler {self.tau!r}; choose one of {', '.join(TAU_SAMPLERS)}")
        if self.iters < 0 or self.batch < 1 or not (0 < self.lr <= 1) or not (0 <= self.ema < 1) or self.val_every < 1:
            raise TrainError("need iters >= 0, batch >= 1, 0 < lr <= 1, 0 <= ema < 1 and val_every >= 1")
        if self.max_demos < 0 or self.val_samples < 1 or self.val_steps < 1 or not (self.grad_clip > 0):
            raise TrainError("need max_demos >= 0, val_samples >= 1, val_steps >= 1 and grad_clip > 0")
        if not 0 <= self.cond_octaves <= 12:
            raise TrainError(f"cond_octaves must be in 0..12, got {self.cond_octaves}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise TrainError(f"unknown lr_schedule {self.lr_schedule!r}; choose one of {', '.join(LR_SCHEDULES)}")
        if not (0 < self.demo_weight <= 1000):
            raise TrainError(f"demo_weight must be in (0, 1000], got {self.demo_weight!r}")
        if not set(self.exclude_quality) <= set(QUALITIES):
            raise TrainError(f"exclude_quality: each must be one of {', '.join(QUALITIES)}, got {list(self.exclude_quality)}")
        patches = [p for p in range(1, N_SAMPLES + 1) if N_SAMPLES % p == 0]
        if self.patch not in patches:
            raise TrainError(f"patch must divide the {N_SAMPLES} action steps: one of {', '.join(map(str, patches))}; "
                             f"got {self.patch}")

    @property
    def kind(self) -> str:
        return "flow" if self.model in SIZES else self.model

    def model_config(self) -> dict | None:
        if self.kind == "flow":
            return replace(SIZES[self.model], patch=self.patch, cond_octaves=self.cond_octaves).to_dict()
        if self.kind in REGRESSORS:
            return RegressorConfig(kind=self.kind).to_dict()
        if self.kind == "basin":
            return BasinConfig().to_dict()
        return None


def learning_rate(cfg: TrainConfig, step: int) -> float:
    """The learning rate of optimiser step ``step`` (0-based) under ``cfg.lr_schedule``."""
    if cfg.lr_schedule == "cosine" and cfg.iters > 0:
        return cfg.lr * 0.5 * (1.0 + math.cos(math.pi * min(step, cfg.iters) / cfg.iters))
    return cfg.lr


@dataclass
class TrainState:
    """Everything that changes while training; saved in ``last.pt`` so a resume continues exactly."""

    step: int = 0
    best_val: float = math.inf
    best_step: int = -1
    history: list[dict[str, float]] = field(default_factory=list)
    wall_s: float = 0.0


@dataclass(frozen=True)
class Progress:
    """One training report: step, total, training loss (EMA-smoothed) and the latest validation."""

    step: int
    total: int
    loss: float
    val: float | None
    elapsed_s: float


class Trainer:
    """Owns the network, its EMA copy, the optimiser and the RNG of one training run."""

    def __init__(self, data_path: str | Path, cfg: TrainConfig, out_dir: str | Path, init: Policy | None = None,
                 tensorboard: bool = False, device: str = "cpu") -> None:
        """``init``: start from this policy's weights and keep its normalisation (a fine-tune); it must
        be the model ``cfg`` trains and act in the dataset's simulator (the run's config.json records
        its training settings). ``tensorboard``: also write the curves as TensorBoard event files in
        ``out_dir/tensorboard`` (needs the tensorboard package). ``device``: auto|cpu|cuda
        (:mod:`policy.device`); the random draws stay on the CPU generator."""
        self.cfg = cfg
        self.device = resolve_device(device)
        self.data_path = str(data_path)
        self.out = Path(out_dir)
        self.ds, train, valid = load_demos(data_path, cfg.max_demos, cfg.exclude_quality)
        f_max = self.ds.cfg.f_max_n
        acts, tgts = demo_actions(train, f_max), np.array([d.target for d in train])
        # A basin policy has no weights: its warm start keeps its memory and basins and adds the new demos.
        grows = init is not None and cfg.kind == "basin" and init.basins is not None and grow.parent_mirrored(init) == cfg.mirror
        if init is not None and (init.kind != cfg.kind or grow.trained_config(init.model_config) != grow.trained_config(cfg.model_config())
                                 or (init.net is None and not grows) or init.sim_config != self.ds.cfg):
            raise TrainError(f"cannot fine-tune a {init.kind} policy as a {cfg.model} run on {data_path} "
                             "(another model, size, patch, mirroring or simulator configuration)")
        self.norm = init.norm if init is not None else Normalizer.fit(acts, self.ds.cfg.workspace, f_max)
        self.train_set = build_set(acts, tgts, self.norm, cfg.mirror)
        # Per-row draw weights (rows as build_set lays them out: the demos, then their mirror images);
        # None keeps the uniform draw, and with it every earlier run's exact batches.
        w = np.array([1.0 if d.source == "policy" else cfg.demo_weight for d in train])
        self.weights = None if cfg.demo_weight == 1.0 else torch.as_tensor(np.tile(w, 2 if cfg.mirror else 1))
        self.valid_set = build_set(demo_actions(valid, f_max), np.array([d.target for d in valid]), self.norm, False)
        self.n_train, self.n_valid = len(train), len(valid)
        self.memory = replay_memory(tgts, acts, cfg.mirror)  # physical, for the replay kinds
        self.basins: tuple[np.ndarray, np.ndarray] | None = None  # 'basin': measured by run()
        self.parent = init if grows else None  # 'basin' warm start: every training demo it lacks is added
        if self.parent is not None:  # (the held-out demos stay out of its memory, as out of a fresh run's)
            self.added = grow.added(self.parent, train, f_max)
            self.memory = grow.grown_memory(self.parent, *self.added, cfg.mirror)
            self.n_train = grow.parent_demos(self.parent) + len(self.added[0])
        torch.manual_seed(cfg.seed)
        self.gen = torch.Generator().manual_seed(cfg.seed)
        self.net = build_net(cfg.kind, cfg.model_config())
        if init is not None and self.net is not None and init.net is not None:
            self.net.load_state_dict(init.net.state_dict())
        if self.net is not None:
            self.net = self.net.to(self.device)
        self.ema = copy.deepcopy(self.net) if self.net is not None else None
        self.opt = torch.optim.Adam(self.net.parameters(), lr=cfg.lr) if self.net is not None else None
        self.state = TrainState()
        self.smooth_loss = math.nan
        self.run_config = run_config.build(cfg, data_path, out_dir, self.ds.cfg,
                                           {"train_config": init.meta.get("train_config")} if init is not None else None)
        self.curves = TensorBoardCurves(self.out / "tensorboard") if tensorboard else None

    # -- policy views --------------------------------------------------------------------------
    def policy(self, ema: bool = True) -> Policy:
        net = self.ema if ema else self.net
        meta = {"train_config": asdict(self.cfg), "dataset": self.data_path, "step": self.state.step,
                "best_val": self.state.best_val, "best_step": self.state.best_step,
                # the validation MSE of these very weights (a last.pt's differs from the run's best)
                "val": self.state.history[-1]["val"] if self.state.history else self.state.best_val,
                "n_train_demos": self.n_train, "n_valid_demos": self.n_valid}
        if self.parent is not None:  # its learnt tries are still in the basins
            meta.update(basin_tries=int(self.parent.meta.get("basin_tries", 0)), added_demos=len(self.added[0]))
        memory = self.memory if self.cfg.kind in REPLAYS else None
        return Policy(self.cfg.kind, copy.deepcopy(net) if net is not None else None, grow.kept_config(self.parent, self.cfg.model_config()),
                      self.norm, self.ds.cfg, memory, meta, self.basins,
                      None if self.parent is None else self.parent.fallback)  # a grown basin keeps its flow

    # -- one step ----------------------------------------------------------------------------------
    def _trained(self) -> tuple[torch.nn.Module, torch.nn.Module, torch.optim.Optimizer]:
        """(network, its EMA copy, optimiser); nearest-demo replay has none of them."""
        if self.net is None or self.ema is None or self.opt is None:
            raise TrainError(f"a {self.cfg.model} model has no parameters to train")
        return self.net, self.ema, self.opt

    def _loss(self, net: torch.nn.Module, batch_idx: torch.Tensor) -> torch.Tensor:
        u1 = self.train_set.actions[batch_idx].to(self.device)  # (B, N, 3)
        cond = self.train_set.targets[batch_idx].to(self.device)  # (B, 2)
        if self.cfg.kind == "flow":
            return flow_loss(lambda u, tau: net(u, tau, cond), u1, self.cfg.tau, self.gen)
        return torch.mean((net(cond) - u1) ** 2)

    def step(self) -> float:
        net, ema, opt = self._trained()
        if self.weights is None:
            idx = torch.randint(len(self.train_set), (self.cfg.batch,), generator=self.gen)
        else:
            idx = torch.multinomial(self.weights, self.cfg.batch, replacement=True, generator=self.gen)
        net.train()
        loss = self._loss(net, idx)
        opt.zero_grad(set_to_none=True)
        for g in opt.param_groups:  # a function of the step alone, so a resumed run follows the same curve
            g["lr"] = learning_rate(self.cfg, self.state.step)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), self.cfg.grad_clip)
        opt.step()
        with torch.no_grad():
            for pe, p in zip(ema.parameters(), net.parameters(), strict=True):
                pe.lerp_(p, 1.0 - self.cfg.ema)
        self.state.step += 1
        v = float(loss.detach())
        self.smooth_loss = v if math.isnan(self.smooth_loss) else 0.95 * self.smooth_loss + 0.05 * v
        return v

    def validate(self) -> float:
        """Held-out action MSE (normalised units) of seeded samples — deterministic, unlike the flow loss."""
        pol = self.policy()
        v = self.valid_set
        k = self.cfg.val_samples if self.cfg.kind == "flow" else 1
        tg = np.repeat(v.targets.numpy(), k, axis=0)
        lo, hi = np.asarray(self.norm.target_lo), np.asarray(self.norm.target_hi)
        targets = (tg + 1.0) * 0.5 * (hi - lo) + lo  # back to metres for Policy.sample
        s = pol.sample(targets, steps=self.cfg.val_steps, seed=12345)
        pred = np.concatenate([s.forces, np.repeat(s.durations[:, None, None], s.forces.shape[1], axis=1)], axis=-1)
        truth = np.repeat(v.actions.numpy(), k, axis=0)
        return float(np.mean((self.norm.actions(pred) - truth) ** 2))

    # -- checkpoints --------------------------------------------------------------------------------
    def _train_state(self) -> dict[str, Any]:
        if self.net is None:
            return {}
        net, _, opt = self._trained()
        return {
            "model": {k: v.detach().cpu().clone() for k, v in net.state_dict().items()},
            "optimizer": opt.state_dict(),
            "rng": self.gen.get_state(),
            "torch_rng": torch.get_rng_state(),
            "state": {**asdict(self.state), "smooth_loss": self.smooth_loss},
        }

    def save(self, name: str, with_state: bool) -> Path:
        return self.policy().save(self.out / name, {"train_state": self._train_state()} if with_state else None)

    def resume(self, path: str | Path) -> None:
        """Continue from a ``last.pt``: weights, EMA, optimiser, RNG and step counters."""
        try:
            ck = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # noqa: BLE001
            raise TrainError(f"{path}: not a readable checkpoint ({type(e).__name__})") from None
        if not isinstance(ck, dict) or ck.get("kind") not in KINDS:
            raise TrainError(f"{path}: not a spiroflow policy checkpoint")
        mine = {"kind": self.cfg.kind, "model_config": self.cfg.model_config()}
        if ck["kind"] != mine["kind"] or canonical_config(ck["kind"], ck["model_config"]) != mine["model_config"]:
            raise TrainError(f"{path} is a checkpoint of another model ({ck['kind']}); this run trains {self.cfg.model}")
        ts = ck.get("train_state") or {}
        if self.net is None or not ts:
            raise TrainError(f"{path} holds no training state to resume (use a last.pt)")
        net, ema, opt = self._trained()
        net.load_state_dict(ts["model"])
        ema.load_state_dict(ck["state_dict"])
        opt.load_state_dict(ts["optimizer"])
        self.gen.set_state(ts["rng"])
        torch.set_rng_state(ts["torch_rng"])
        st = dict(ts["state"])
        self.smooth_loss = float(st.pop("smooth_loss"))
        self.state = TrainState(**st)

    # -- the loop ----------------------------------------------------------------------------------
    def run(self, progress: Callable[[Progress], None] | None = None,
            cancel: Callable[[], bool] | None = None) -> TrainState:
        """Train to ``cfg.iters`` steps, validating and checkpointing every ``val_every``."""
        self.out.mkdir(parents=True, exist_ok=True)
        run_config.write(self.run_config, self.out)
        t0 = time.perf_counter() - self.state.wall_s
        if self.net is None:  # the replay kinds: nothing to optimise
            if self.cfg.kind == "basin" and not self.measure_basins(progress, cancel):
                return self.state
            self.state.wall_s = time.perf_counter() - t0
            self.state.best_val = self.validate()
            self.state.best_step = 0
            self.save("best.pt", False)
            self.save("last.pt", False)
            self._log()
            return self.state
        while self.state.step < self.cfg.iters:
            if cancel is not None and cancel():
                break
            self.step()
            s = self.state.step
            val = None
            if s % self.cfg.val_every == 0 or s == self.cfg.iters:
                val = self.validate()
                self.state.history.append({"step": s, "loss": self.smooth_loss, "val": val})
                self.state.wall_s = time.perf_counter() - t0
                if val < self.state.best_val:
                    self.state.best_val, self.state.best_step = val, s
                    self.save("best.pt", False)
                self.save("last.pt", True)
                self._log()
                if self.curves is not None:
                    self.curves.add(s, self.smooth_loss, val)
            if progress is not None:
                progress(Progress(s, self.cfg.iters, self.smooth_loss, val, time.perf_counter() - t0))
        self.state.wall_s = time.perf_counter() - t0
        if self.curves is not None:
            self.curves.close()
        return self.state

    def measure_basins(self, progress: Callable[[Progress], None] | None = None,
                       cancel: Callable[[], bool] | None = None) -> bool:
        """'basin': play every training demo at the offsets around its target (``out/basins.npz``
        keeps them slice by slice, so a killed run goes on). Progress counts rollouts. False if
        cancelled before the end."""
        t0 = time.perf_counter()

        def report(done: int, total: int) -> None:
            if progress is not None:
                progress(Progress(done, total, math.nan, None, time.perf_counter() - t0))

        # A warm start measures only the demos it adds; the parent's rows are joined to them after.
        played, n = ((self.memory, self.n_train) if self.parent is None
                     else (replay_memory(*self.added, self.cfg.mirror), len(self.added[0])))
        fresh = memory_basins(Policy("nearest", None, None, self.norm, self.ds.cfg, played), n,
                              BasinConfig.from_dict(self.cfg.model_config() or {}), self.cfg.mirror,
                              self.out / "basins.npz", report, cancel) if n else None
        if n and fresh is None:
            return False
        if not n:  # nothing to measure: the job shows 0 of 0 rollouts, not the steps it was started with
            report(0, 0)
        if self.parent is None:
            self.basins = fresh
        else:
            self.basins = grow.joined(self.parent, fresh, n) if fresh is not None else self.parent.basins
        return True

    def _log(self) -> None:
        payload = {"config": asdict(self.cfg), "dataset": self.data_path, "params": self.policy().num_params(),
                   "n_train_demos": self.n_train, "n_valid_demos": self.n_valid, **asdict(self.state)}
        (self.out / "log.json").write_text(json.dumps(payload, indent=1, default=float))


def train_to(data: str | Path, cfg: TrainConfig, out: str | Path, init: Policy | None = None,
             progress: Callable[[Progress], None] | None = None, device: str = "cpu") -> Trainer:
    """Train into ``out`` up to ``cfg.iters`` steps, resuming from ``out/last.pt`` when an interrupted
    run left one (``init``: fine-tune from those weights). Returns the trainer (its ``state`` and
    ``policy()``); ``out/last.pt`` exists afterwards even for ``iters`` = 0."""
    out = Path(out)
    trainer = Trainer(data, cfg, out, init=init, device=device)
    if (out / "last.pt").is_file() and trainer.net is not None:  # a replay kind redoes its cheap run (basins are cached)
        trainer.resume(out / "last.pt")
    trainer.run(progress)
    if not (out / "last.pt").is_file():  # iters = 0: the loop saved nothing
        trainer.save("last.pt", True)
    return trainer
