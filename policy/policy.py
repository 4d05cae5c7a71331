"""A trained policy: network + normalisation + kind, with seeded batched sampling and checkpoints.

Kinds: 'flow' (the rectified-flow DiT), the regressors 'mlp' | 'cnn' | 'transformer', 'nearest'
(replays the demo whose target is closest) and 'basin' (replays the nearby demo whose measured basin
best covers the target, ``policy.basins``). Every kind answers :meth:`Policy.sample` the same way,
so evaluation, the CLI and the app treat them alike.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch

from data.curves import ForceCurve, fit
from policy.actions import MIN_DURATION_S, Normalizer
from policy.baselines import REGRESSORS, RegressorConfig, make_regressor
from policy.basins import BasinConfig, candidates
from policy.device import resolve as resolve_device
from policy.dit import DiTConfig, VelocityDiT
from policy.flow import euler_grid, euler_sample
from sim.config import SimConfig
from sim.errors import SpiroflowError
from sim.limits import MAX_NOISE_SCALE

KINDS = ("flow", *REGRESSORS, "nearest", "basin")
REPLAYS = ("nearest", "basin")
"""The kinds that replay demos from a memory instead of running a network."""
CHECKPOINT_FORMAT = "spiroflow-policy"
CHECKPOINT_VERSION = 1
SAMPLE_CHUNK = 256
"""Sequences per forward pass when sampling many (bounds memory for 1000-target evaluations)."""


TRAINING_KEYS = ("model", "patch", "cond_octaves", "iters", "lr", "lr_schedule", "seed")
"""The training settings a record names a policy by (``Policy.training``)."""


class PolicyError(SpiroflowError):
    """A checkpoint that is not a spiroflow policy, or of another model, or bad sampling input."""


@dataclass(frozen=True)
class Samples:
    """Sampled action sequences.

    Attributes:
        forces: (M, N, 2) tendon tensions [N], within [0, F_max].
        durations: (M,) execution durations T [s].
        seed: The sampling seed.
        steps: Euler steps (flow only; 0 for deterministic kinds).
    """

    forces: np.ndarray
    durations: np.ndarray
    seed: int
    steps: int

    def curve(self, i: int, f_max_n: float) -> ForceCurve:
        """I(Û1) of sample i: the continuous force function to execute."""
        return fit(None, self.forces[i], float(self.durations[i]), f_max_n)


def replayed(actions: np.ndarray, f_max_n: float) -> Samples:
    """Physical demo actions (n, N, 3) as the Samples a policy would have drawn."""
    return Samples(np.clip(actions[..., :2], 0.0, f_max_n), np.maximum(actions[..., 2].mean(-1), MIN_DURATION_S), 0, 0)


def _ranks(inverse: np.ndarray) -> np.ndarray:
    """For rows grouped by ``inverse`` (their distinct-target index): each row's place among its
    group's rows, in row order (0 for a target's first row, 1 for its second, ...)."""
    order = np.argsort(inverse, kind="stable")
    grouped = inverse[order]
    rank = np.empty(len(inverse), dtype=int)
    rank[order] = np.arange(len(inverse)) - np.searchsorted(grouped, grouped)
    return rank


class Policy:
    """A policy ready to sample.

    Args:
        kind: One of KINDS.
        net: The network (None for the replay kinds).
        model_config: DiTConfig, RegressorConfig or BasinConfig as a dict (None for 'nearest').
        norm: The normalisation fitted on the training data.
        sim_config: The simulator configuration the demos came from.
        memory: For the replay kinds: physical (targets (k, 2), actions (k, N, 3)).
        basins: For 'basin': each memory demo's measured offsets (k, P, 2) [m] and outcomes (k, P)
            (1 grasped, 0 missed, NaN not measured).
        meta: Anything else recorded with the checkpoint (training config, step, validation).
        fallback: For 'basin': a flow whose draws are each target's candidates from rank
            ``BasinConfig.flow_from`` on (None: every candidate replays a demo).
    """

    def __init__(
        self,
        kind: str,
        net: torch.nn.Module | None,
        model_config: dict | None,
        norm: Normalizer,
        sim_config: SimConfig,
        memory: tuple[np.ndarray, np.ndarray] | None = None,
        meta: dict | None = None,
        basins: tuple[np.ndarray, np.ndarray] | None = None,
        fallback: Policy | None = None,
    ) -> None:
        if kind not in KINDS:
            raise PolicyError(f"unknown policy kind {kind!r}; choose one of {', '.join(KINDS)}")
        if kind in REPLAYS and memory is None or kind == "basin" and basins is None:
            raise PolicyError(f"a {kind} policy needs its demo memory{' and basins' if kind == 'basin' else ''}")
        if fallback is not None and (kind != "basin" or fallback.kind != "flow"):
            raise PolicyError(f"only a basin policy takes a flow beside it, not a {kind} one a {fallback.kind}")
        if fallback is not None and memory is not None and memory[1].shape[1] != fallback.dit.cfg.n_steps:
            raise PolicyError("the flow beside a basin policy must draw as many steps as its demos hold")
        self.kind: str = kind
        self.net = net.eval() if net is not None else None
        self.model_config = model_config
        self.norm = norm
        self.sim_config = sim_config
        self.memory = memory
        self.basins = basins
        self.meta = meta or {}
        self.fallback: Policy | None = fallback

    @property
    def f_max_n(self) -> float:
        return self.sim_config.f_max_n

    @property
    def dit(self) -> VelocityDiT:
        """The flow's velocity network (only for kind 'flow')."""
        if not isinstance(self.net, VelocityDiT):
            raise PolicyError(f"a {self.kind} policy has no flow network")
        return self.net

    @property
    def device(self) -> torch.device:
        """Where the network runs (the CPU for the replay kinds)."""
        if self.net is None:
            return torch.device("cpu")
        return next(self.net.parameters()).device

    def to(self, device: str | torch.device) -> Policy:
        """This policy with its network on ``device`` (auto|cpu|cuda; see :mod:`policy.device`)."""
        dev = resolve_device(device)
        if self.net is not None:
            self.net = self.net.to(dev)
        if self.fallback is not None:
            self.fallback.to(dev)
        return self

    def with_flow(self, flow: Policy | None, flow_from: int | None = None) -> Policy:
        """This basin policy with ``flow`` beside it (``fallback``; None: without one), its draws from
        rank ``flow_from`` on (None: as its ``BasinConfig`` says)."""
        cfg = self.model_config if flow_from is None else \
            BasinConfig.from_dict({**(self.model_config or {}), "flow_from": flow_from}).to_dict()
        return Policy(self.kind, self.net, cfg, self.norm, self.sim_config, self.memory, self.meta, self.basins, flow)

    def num_params(self) -> int:
        own = 0 if self.net is None else sum(p.numel() for p in self.net.parameters())
        return own + (0 if self.fallback is None else self.fallback.num_params())

    def training(self) -> dict[str, Any]:
        """How these weights were last trained, as a record states it: the settings that tell runs
        apart and the data by file name (the training of a fine-tune, not of its parent)."""
        tc = self.meta.get("train_config") or {}
        out: dict[str, Any] = {k: tc[k] for k in TRAINING_KEYS if k in tc}
        if self.meta.get("dataset"):
            out["data"] = Path(str(self.meta["dataset"])).name
        if "n_train_demos" in self.meta:
            out["n_train_demos"] = int(self.meta["n_train_demos"])
        return out

    # -- sampling ----------------------------------------------------------------------------------
    def sample(self, targets: np.ndarray, steps: int = 30, seed: int = 0, noise_scale: float = 1.0) -> Samples:
        """One action sequence per target row.

        Args:
            targets: (M, 2) [m]; repeat a row to draw several samples for one target.
            steps: Euler steps (flow); ignored by deterministic kinds.
            seed: Seeds the starting noise: the same seed and targets give the same samples,
                however they are chunked.
            noise_scale: Std of the starting noise U0 (flow; 1 = the trained prior). Below 1 the
                samples move toward the typical sequence of the target (a lower "temperature");
                0 gives one deterministic sequence per target.
        """
        o = np.asarray(targets, dtype=float).reshape(-1, 2)
        if not np.all(np.isfinite(o)):
            raise PolicyError("targets must be finite (x, z) pairs in m")
        if self.kind in REPLAYS:
            return self._replay(o, seed) if self.fallback is None else self._with_flow(o, steps, seed, noise_scale)
        assert self.net is not None
        if self.kind == "flow":
            if not (isinstance(steps, int) and 1 <= steps <= 1000):
                raise PolicyError(f"steps must be an integer in 1..1000, got {steps!r}")
            if not (isinstance(noise_scale, (int, float)) and 0.0 <= noise_scale <= MAX_NOISE_SCALE):
                raise PolicyError(f"noise_scale must be a number in 0..2, got {noise_scale!r}")
        if self.kind != "flow" or noise_scale == 0:
            # Deterministic: one sequence per distinct target, repeated. The same input at another
            # batch position can round differently in the last bits, so rows for one target are
            # identical only by construction (and this is cheaper by the number of repeats).
            uniq, inverse = np.unique(o, axis=0, return_inverse=True)
            if len(uniq) < len(o):
                one = self.sample(uniq, steps, seed, noise_scale)
                inverse = inverse.reshape(-1)
                return Samples(one.forces[inverse], one.durations[inverse], one.seed, one.steps)
        dev = self.device
        cond = torch.as_tensor(self.norm.targets(o), dtype=torch.float32).to(dev)  # (M, 2)
        if self.kind == "flow":
            net = self.dit
            cfg = net.cfg
            gen = torch.Generator().manual_seed(int(seed))  # drawn on the CPU whatever the device: same noise
            noise = (noise_scale * torch.randn((len(o), cfg.n_steps, cfg.channels), generator=gen)).to(dev)  # (M, N, C)
            taus = euler_grid(steps).to(dev)
            out = []
            for c0 in range(0, len(o), SAMPLE_CHUNK):
                c, u0 = cond[c0 : c0 + SAMPLE_CHUNK], noise[c0 : c0 + SAMPLE_CHUNK]
                prep = net.prepare(c, taus)
                out.append(euler_sample(partial(net.velocity_at, prep=prep), u0, steps))
            a = torch.cat(out).cpu().numpy()
        else:
            with torch.no_grad():
                a = torch.cat([self.net(cond[c0 : c0 + SAMPLE_CHUNK]) for c0 in range(0, len(o), SAMPLE_CHUNK)]).cpu().numpy()
            steps = 0
        forces, durations = self.norm.unactions(a)
        return Samples(forces, durations, int(seed), int(steps))

    def replay_indices(self, targets: np.ndarray) -> np.ndarray:
        """Replay kinds: the memory demo each target row replays (M,). 'nearest' repeats the nearest
        demo; 'basin' gives a target's rows its candidates in rank order (its first row the open-loop
        choice, the next rows the next best), and -1 for a row the flow beside it draws (``flow_rows``)."""
        if self.memory is None:
            raise PolicyError(f"a {self.kind} policy replays no demos")
        o = np.asarray(targets, dtype=float).reshape(-1, 2)
        mt = self.memory[0]
        if self.kind != "basin" or self.basins is None:
            return np.argmin(((o[:, None, :] - mt[None]) ** 2).sum(-1), axis=1)
        uniq, inverse = np.unique(o, axis=0, return_inverse=True)
        inverse = inverse.reshape(-1)
        rank = _ranks(inverse)
        cand = candidates(uniq, mt, *self.basins, BasinConfig.from_dict(self.model_config or {}),
                          n=int(rank.max()) + 1)  # (U, n)
        return np.where(self.flow_rows(o), -1, cand[inverse, rank])

    def _replay(self, o: np.ndarray, seed: int) -> Samples:
        assert self.memory is not None
        s = replayed(self.memory[1][self.replay_indices(o)], self.f_max_n)
        return Samples(s.forces, s.durations, int(seed), 0)

    def flow_rows(self, targets: np.ndarray) -> np.ndarray:
        """(M,) bool: the rows a basin policy with a flow beside it draws from the flow (a target's
        rows from rank ``flow_from`` on); all False without one."""
        o = np.asarray(targets, dtype=float).reshape(-1, 2)
        if self.fallback is None:
            return np.zeros(len(o), dtype=bool)
        inverse = np.unique(o, axis=0, return_inverse=True)[1].reshape(-1)
        return _ranks(inverse) >= BasinConfig.from_dict(self.model_config or {}).flow_from

    def _with_flow(self, o: np.ndarray, steps: int, seed: int, noise_scale: float) -> Samples:
        """A target's best demos first, then the flow's draws (``flow_rows``)."""
        assert self.fallback is not None
        drawn = self.flow_rows(o)  # (M,)
        forces = np.empty((len(o), self.fallback.dit.cfg.n_steps, 2))  # (M, N, 2) [N]
        durations = np.empty(len(o))  # (M,) [s]
        for rows, s in ((~drawn, self._replay(o[~drawn], seed) if (~drawn).any() else None),
                        (drawn, self.fallback.sample(o[drawn], steps, seed, noise_scale) if drawn.any() else None)):
            if s is not None:
                forces[rows], durations[rows] = s.forces, s.durations
        return Samples(forces, durations, int(seed), int(steps) if drawn.any() else 0)

    # -- checkpoints -----------------------------------------------------------------------------
    def checkpoint(self, extra: dict | None = None) -> dict[str, Any]:
        """A plain dict that ``torch.load(weights_only=True)`` reads (tensors, numbers, strings, lists)."""
        d: dict[str, Any] = {
            "format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "kind": self.kind,
            "model_config": self.model_config, "normalizer": self.norm.to_dict(),
            "sim_config": self.sim_config.to_dict(), "meta": self.meta,
            "state_dict": None if self.net is None else {k: v.detach().cpu().clone() for k, v in self.net.state_dict().items()},
        }
        if self.memory is not None:
            d["memory"] = {"targets": torch.as_tensor(self.memory[0]), "actions": torch.as_tensor(self.memory[1])}
        if self.basins is not None:
            d["basins"] = {"offsets": torch.as_tensor(self.basins[0]), "outcomes": torch.as_tensor(self.basins[1])}
        if self.fallback is not None:
            d["fallback"] = self.fallback.checkpoint()
        if extra:
            d.update(extra)
        return d

    def save(self, path: str | Path, extra: dict | None = None) -> Path:
        """Write the checkpoint atomically (temp file + rename)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.partial")
        torch.save(self.checkpoint(extra), tmp)
        tmp.replace(path)
        return path

    @classmethod
    def from_checkpoint(cls, ck: dict[str, Any]) -> Policy:
        if not isinstance(ck, dict) or ck.get("format") != CHECKPOINT_FORMAT:
            raise PolicyError("not a spiroflow policy checkpoint")
        if int(ck.get("version", 0)) > CHECKPOINT_VERSION:
            raise PolicyError(f"checkpoint version {ck.get('version')} is newer than this spiroflow")
        kind = ck["kind"]
        norm = Normalizer.from_dict(ck["normalizer"])
        sim_cfg = SimConfig.from_dict(ck["sim_config"])
        net = build_net(kind, ck["model_config"])
        if net is not None:
            try:
                net.load_state_dict(ck["state_dict"])
            except RuntimeError as e:
                raise PolicyError(f"checkpoint weights do not fit a {kind} model of its config: {str(e)[:200]}") from None
        memory = None
        if "memory" in ck:
            memory = (ck["memory"]["targets"].numpy(), ck["memory"]["actions"].numpy())
        basins = None
        if "basins" in ck:
            basins = (ck["basins"]["offsets"].numpy(), ck["basins"]["outcomes"].numpy())
        fallback = cls.from_checkpoint(ck["fallback"]) if "fallback" in ck else None
        return cls(kind, net, canonical_config(kind, ck["model_config"]), norm, sim_cfg, memory, ck.get("meta", {}),
                   basins, fallback)


def canonical_config(kind: str, model_config: dict | None) -> dict | None:
    """A flow's model config with every field (a checkpoint written before a field existed holds its
    default), so two configs of one network compare equal."""
    if kind == "flow":
        return DiTConfig(**(model_config or {})).to_dict()
    if kind == "basin":
        return BasinConfig.from_dict(model_config or {}).to_dict()
    return model_config


def build_net(kind: str, model_config: dict | None) -> torch.nn.Module | None:
    """A fresh network of ``kind`` from its config dict."""
    if kind == "flow":
        return VelocityDiT(DiTConfig(**(model_config or {})))
    if kind in REGRESSORS:
        return make_regressor(RegressorConfig(**(model_config or {})))
    if kind in REPLAYS:
        return None
    raise PolicyError(f"unknown policy kind {kind!r}; choose one of {', '.join(KINDS)}")


def load(path: str | Path, device: str | torch.device = "cpu") -> Policy:
    """Load a policy checkpoint (``torch.load(weights_only=True)``: no code runs from the file) onto
    ``device`` (auto|cpu|cuda)."""
    path = Path(path)
    if not path.is_file():
        raise PolicyError(f"{path}: no such checkpoint file")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 — torch raises many types for a non-checkpoint file
        raise PolicyError(f"{path}: not a readable policy checkpoint ({type(e).__name__})") from None
    return Policy.from_checkpoint(ck).to(device)
