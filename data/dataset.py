"""The HDF5 demonstration dataset (robomimic-compatible; the schema is below and in docs/data.md).

Every change writes a complete new file beside the old one and atomically renames it into place
(after an fsync), under an exclusive lock. A process killed at any moment therefore leaves either the
old file or the new one, never a half-written dataset: earlier demos are never lost.

Layout::

    /data                attrs: total, env_args (JSON), schema_version, created_by, f_max_n,
                                action_map, num_demos
    /data/demo_<i>       attrs: num_samples, target, duration_s, object (JSON), source, success,
                                seed, created_at, grasp (JSON)
        actions            (n, 2) float32  forces mapped from [0, F_max] N to [-1, 1]
        action_dict/forces (n, 2) float32  forces [N]
        t                  (n,)   float64  [s]
        obs/target         (n, 2) float64  [m]
        obs/qpos           (n, j) float32  [rad]
        states             (n, s) float64  Env.get_state(sim.model.PHYSICS_STATE) at each sample
        rewards, dones     (n,)            zeros; dones[-1] = 1
    /mask/train, /mask/valid               byte strings of demo names
"""

from __future__ import annotations

import contextlib
import csv
import fcntl
import json
import math
import os
import re
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from data.curves import CurveError
from data.demo import SOURCES, Demo, DemoError
from sim.config import ObjectSpec, SimConfig
from sim.errors import SimError, SpiroflowError

SCHEMA_VERSION = 1
ENV_NAME = "SpiRobGrasp"
ENV_TYPE = 2
"""robomimic's EnvType for gym-like environments (not robosuite)."""
CREATED_BY = "spiroflow 0.1.0"
DEMO_RE = re.compile(r"^demo_(\d+)$")
MASKS = ("train", "valid")
FORCE_TOLERANCE_N = 1e-4
"""Float32 rounding of stored forces."""


DEFAULT_DATASET = Path(__file__).parent / "assets" / "default_demos.h5"
"""The shipped 30-demo expert dataset (``spiroflow demos generate --n 30 --region train --seed 0``)."""


class DatasetError(SpiroflowError):
    """A file that is not a valid spiroflow dataset, or a bad edit; names the demo and field."""


@dataclass(frozen=True)
class Dataset:
    """A dataset read into memory.

    Attributes:
        path: Where it was read from.
        cfg: The simulator configuration the demos were made with.
        demos: Demos in numeric order of their names.
        masks: Filter keys (e.g. 'train', 'valid') → demo names.
        created_by: Writer version.
    """

    path: Path
    cfg: SimConfig
    demos: tuple[Demo, ...]
    masks: dict[str, tuple[str, ...]] = field(default_factory=dict)
    created_by: str = CREATED_BY

    @property
    def names(self) -> list[str]:
        return [d.name for d in self.demos]

    def __len__(self) -> int:
        return len(self.demos)

    def subset(self, mask: str) -> list[Demo]:
        """Demos listed under a filter key."""
        if mask not in self.masks:
            raise DatasetError(f"no mask {mask!r} in {self.path}; masks: {', '.join(self.masks) or 'none'}")
        keep = set(self.masks[mask])
        return [d for d in self.demos if d.name in keep]


# -- names and the action map ------------------------------------------------------------------
def demo_index(name: str) -> int:
    m = DEMO_RE.match(name)
    if not m:
        raise DatasetError(f"{name}: demo groups must be named demo_<int>")
    return int(m.group(1))


def to_actions(forces: np.ndarray, f_max_n: float) -> np.ndarray:
    """Forces [0, F_max] N → robomimic actions in [-1, 1]."""
    return (2.0 * np.asarray(forces) / f_max_n - 1.0).astype(np.float32)


def from_actions(actions: np.ndarray, f_max_n: float) -> np.ndarray:
    """Inverse of :func:`to_actions`: actions in [-1, 1] → forces [N]."""
    return (np.asarray(actions, dtype=float) + 1.0) * 0.5 * f_max_n


# -- atomic, locked commits --------------------------------------------------------------------
@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    """Exclusive advisory lock for writers of ``path`` (readers never block)."""
    lock = path.with_name(f".{path.name}.lock")
    with open(lock, "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _commit(path: Path, cfg: SimConfig, demos: Sequence[Demo], masks: Mapping[str, Sequence[str]],
            sources: dict[str, h5py.Group] | None = None) -> None:
    """Write a whole dataset to a temporary file, fsync it, and rename it over ``path``.

    ``sources`` maps new demo names to existing HDF5 groups that are copied as they are (cheap
    appends); every other demo is written from its arrays.
    """
    tmp = path.with_name(f".{path.name}.partial")
    with h5py.File(tmp, "w") as f:
        data = f.create_group("data")
        total = 0
        for d in demos:
            src = (sources or {}).get(d.name)
            if src is not None:
                f.copy(src, data, name=d.name)
            else:
                _write_demo(data, d, cfg.f_max_n)
            total += d.num_samples
        data.attrs["total"] = total
        data.attrs["num_demos"] = len(demos)
        data.attrs["env_args"] = json.dumps({"env_name": ENV_NAME, "type": ENV_TYPE, "env_kwargs": cfg.to_dict()})
        data.attrs["schema_version"] = SCHEMA_VERSION
        data.attrs["created_by"] = CREATED_BY
        data.attrs["f_max_n"] = cfg.f_max_n
        data.attrs["action_map"] = "forces_N = (actions + 1) / 2 * f_max_n"
        mask = f.create_group("mask")
        for key, names in masks.items():
            mask.create_dataset(key, data=np.array([n.encode() for n in names], dtype="S"))
    _fsync(tmp)
    os.replace(tmp, path)
    _fsync(path.parent)


def _write_demo(parent: h5py.Group, d: Demo, f_max_n: float) -> None:
    g = parent.create_group(d.name)
    n = d.num_samples
    forces = np.asarray(d.forces, dtype=np.float32)
    g.create_dataset("actions", data=to_actions(forces, f_max_n))
    g.create_dataset("action_dict/forces", data=forces)
    g.create_dataset("t", data=np.asarray(d.t, dtype=np.float64))
    g.create_dataset("obs/target", data=np.repeat(np.array([d.target], dtype=np.float64), n, axis=0))
    g.create_dataset("obs/qpos", data=np.asarray(d.qpos, dtype=np.float32))
    g.create_dataset("states", data=np.asarray(d.states, dtype=np.float64))
    g.create_dataset("rewards", data=np.zeros(n))
    dones = np.zeros(n, dtype=np.int64)
    dones[-1] = 1
    g.create_dataset("dones", data=dones)
    g.attrs["num_samples"] = n
    g.attrs["target"] = np.array(d.target, dtype=np.float64)
    g.attrs["duration_s"] = float(d.duration_s)
    g.attrs["object"] = json.dumps(d.obj.to_dict())
    g.attrs["source"] = d.source
    g.attrs["success"] = bool(d.success)
    g.attrs["seed"] = int(d.seed)
    g.attrs["created_at"] = d.created_at
    g.attrs["grasp"] = json.dumps(d.grasp)


# -- reading and validation ----------------------------------------------------------------------
def _attr(g: h5py.Group, key: str, where: str) -> Any:
    if key not in g.attrs:
        raise DatasetError(f"{where}: missing attribute {key!r}")
    v = g.attrs[key]
    return v.decode() if isinstance(v, bytes) else v


def _array(g: h5py.Group, key: str, where: str, shape: tuple[int | None, ...]) -> np.ndarray:
    if key not in g or not isinstance(g[key], h5py.Dataset):
        raise DatasetError(f"{where}/{key}: missing dataset")
    try:
        arr = g[key][()]
    except (OSError, RuntimeError) as e:  # truncated or corrupt chunk
        raise DatasetError(f"{where}/{key}: unreadable ({e})") from None
    if arr.ndim != len(shape) or any(s is not None and a != s for a, s in zip(arr.shape, shape, strict=True)):
        want = "(" + ", ".join("any" if s is None else str(s) for s in shape) + ")"
        raise DatasetError(f"{where}/{key}: expected shape {want}, got {arr.shape}")
    if not np.issubdtype(arr.dtype, np.number) and arr.dtype != np.bool_:
        raise DatasetError(f"{where}/{key}: expected numbers, got dtype {arr.dtype}")
    if not np.all(np.isfinite(arr)):
        raise DatasetError(f"{where}/{key}: contains NaN or inf")
    return arr


def _read_config(f: h5py.File, path: Path) -> SimConfig:
    if "data" not in f or not isinstance(f["data"], h5py.Group):
        raise DatasetError(f"{path}: not a spiroflow dataset (no /data group)")
    raw = _attr(f["data"], "env_args", "/data")
    try:
        env_args = json.loads(raw)
    except (TypeError, json.JSONDecodeError):
        raise DatasetError("/data attribute env_args: not valid JSON") from None
    if not isinstance(env_args, dict) or env_args.get("env_name") != ENV_NAME:
        name = env_args.get("env_name") if isinstance(env_args, dict) else None
        raise DatasetError(f"{path}: not a spiroflow dataset (env_args.env_name is {name!r}, expected {ENV_NAME!r})")
    version = _attr(f["data"], "schema_version", "/data")
    if int(version) > SCHEMA_VERSION:
        raise DatasetError(f"/data schema_version {version} is newer than this spiroflow ({SCHEMA_VERSION})")
    try:
        return SimConfig.from_dict(env_args.get("env_kwargs", {}))
    except (SimError, TypeError, ValueError) as e:
        raise DatasetError(f"/data attribute env_args.env_kwargs: {e}") from None


def _read_demo(g: h5py.Group, name: str, cfg: SimConfig) -> Demo:
    w = f"/data/{name}"
    n = int(_attr(g, "num_samples", w))
    t = _array(g, "t", w, (n,))
    forces = _array(g, "action_dict/forces", w, (n, 2)).astype(np.float64)
    actions = _array(g, "actions", w, (n, 2))
    target_obs = _array(g, "obs/target", w, (n, 2))
    qpos = _array(g, "obs/qpos", w, (n, None)).astype(np.float64)
    states = _array(g, "states", w, (n, None))
    _array(g, "rewards", w, (n,))
    dones = _array(g, "dones", w, (n,))
    lo, hi = float(forces.min(initial=0)), float(forces.max(initial=0))
    if lo < -FORCE_TOLERANCE_N or hi > cfg.f_max_n + FORCE_TOLERANCE_N:
        raise DatasetError(f"{w}/action_dict/forces: must be in 0..{cfg.f_max_n} N, got {lo:.4g}..{hi:.4g}")
    if np.max(np.abs(from_actions(actions, cfg.f_max_n) - forces), initial=0) > 1e-3:
        raise DatasetError(f"{w}/actions: do not match action_dict/forces under the stored action map")
    if n and dones[-1] != 1:
        raise DatasetError(f"{w}/dones: the last step must be 1")
    target = np.asarray(_attr(g, "target", w), dtype=float).reshape(-1)
    if target.shape != (2,):
        raise DatasetError(f"{w} attribute target: expected (x, z), got shape {target.shape}")
    try:
        target_t = cfg.workspace.validate(target)
    except SimError as e:
        raise DatasetError(f"{w} attribute target: {e}") from None
    if np.max(np.abs(target_obs - target), initial=0) > 1e-9:
        raise DatasetError(f"{w}/obs/target: differs from the target attribute")
    duration = float(_attr(g, "duration_s", w))
    if not (math.isfinite(duration) and duration > 0):
        raise DatasetError(f"{w} attribute duration_s: must be a positive number, got {duration}")
    if np.any(np.diff(t) < 0) or (n and (t[0] < -1e-9 or t[-1] > duration + 1e-6)):
        raise DatasetError(f"{w}/t: time stamps must be non-decreasing and within [0, duration_s = {duration}]")
    try:
        od = json.loads(_attr(g, "object", w))
        obj = ObjectSpec(shape=od["shape"], size_m=float(od["size"]))
    except (json.JSONDecodeError, KeyError, TypeError, SimError, ValueError) as e:
        raise DatasetError(f"{w} attribute object: expected JSON {{shape, size}} of a valid object ({e})") from None
    source = str(_attr(g, "source", w))
    if source not in SOURCES:
        raise DatasetError(f"{w} attribute source: must be one of {', '.join(SOURCES)}, got {source!r}")
    grasp_raw = g.attrs.get("grasp", "null")
    try:
        grasp = json.loads(grasp_raw.decode() if isinstance(grasp_raw, bytes) else grasp_raw)
    except (TypeError, json.JSONDecodeError):
        raise DatasetError(f"{w} attribute grasp: not valid JSON") from None
    try:
        return Demo(
            t=t, forces=forces, target=target_t, duration_s=duration, obj=obj, qpos=qpos, states=states,
            source=source, success=bool(_attr(g, "success", w)), seed=int(_attr(g, "seed", w)),
            created_at=str(_attr(g, "created_at", w)), grasp=grasp, name=name,
        )
    except DemoError as e:
        raise DatasetError(f"{w}/{e}") from None


def _open(path: Path) -> h5py.File:
    if not path.exists():
        raise DatasetError(f"{path}: no such dataset file")
    if not h5py.is_hdf5(path):
        raise DatasetError(f"{path}: not an HDF5 file (or truncated)")
    try:
        return h5py.File(path, "r")
    except OSError as e:
        raise DatasetError(f"{path}: cannot be opened as HDF5 ({e})") from None


def read(path: str | Path) -> Dataset:
    """Read and validate a dataset; raises :class:`DatasetError` naming the first bad demo and field."""
    path = Path(path)
    with _open(path) as f:
        try:
            return _read(f, path)
        except (KeyError, OSError, RuntimeError) as e:  # h5py errors of a damaged file
            raise DatasetError(f"{path}: damaged HDF5 structure ({e})") from None


def _read(f: h5py.File, path: Path) -> Dataset:
    cfg = _read_config(f, path)
    names = sorted(f["data"].keys(), key=demo_index)
    demos = tuple(_read_demo(f["data"][n], n, cfg) for n in names)
    total = int(_attr(f["data"], "total", "/data"))
    if total != sum(d.num_samples for d in demos):
        raise DatasetError(f"/data attribute total: {total} != {sum(d.num_samples for d in demos)} samples in the demos")
    masks: dict[str, tuple[str, ...]] = {}
    if "mask" in f:
        for key in f["mask"]:
            vals = tuple(v.decode() for v in np.atleast_1d(f["mask"][key][()]))
            missing = sorted(set(vals) - set(names))
            if missing:
                raise DatasetError(f"/mask/{key}: names demos that do not exist: {', '.join(missing[:5])}")
            masks[key] = vals
    created_by = str(f["data"].attrs.get("created_by", ""))
    return Dataset(path, cfg, demos, masks, created_by)


def validate(path: str | Path) -> Dataset:
    """Alias of :func:`read`: every field of every demo is checked, nothing is skipped."""
    return read(path)


# -- edits (each one a new file, renamed into place) ---------------------------------------------
def _named(demos: Iterable[Demo], start: int) -> list[Demo]:
    return [replace(d, name=f"demo_{start + i}") for i, d in enumerate(demos)]


def _check_cfg(demos: Sequence[Demo], cfg: SimConfig) -> None:
    for i, d in enumerate(demos):
        where = d.name or f"new demo #{i}"
        try:
            cfg.workspace.validate(d.target)
        except SimError as e:
            raise DatasetError(f"{where} target: {e}") from None
        f = np.asarray(d.forces)
        if not np.all(np.isfinite(f)):
            raise DatasetError(f"{where} forces: contain NaN or inf")
        if f.min() < -FORCE_TOLERANCE_N or f.max() > cfg.f_max_n + FORCE_TOLERANCE_N:
            raise DatasetError(f"{where} forces: must be in 0..{cfg.f_max_n} N, got {f.min():.4g}..{f.max():.4g}")


def create(path: str | Path, cfg: SimConfig | None = None, demos: Sequence[Demo] = (),
           valid_names: Sequence[str] = ()) -> list[str]:
    """Write a new dataset (replacing any file at ``path``); returns the demo names.

    Demos are renamed demo_0..demo_{n-1}; those listed in ``valid_names`` (new names) go to the
    'valid' mask, the rest to 'train'.
    """
    path = Path(path)
    cfg = cfg or SimConfig()
    named = _named(demos, 0)
    _check_cfg(named, cfg)
    names = [d.name for d in named]
    valid = [n for n in names if n in set(valid_names)]
    with _locked(path):
        _commit(path, cfg, named, {"train": [n for n in names if n not in set(valid)], "valid": valid})
    return names


def append(path: str | Path, demos: Sequence[Demo], cfg: SimConfig | None = None, mask: str = "train") -> list[str]:
    """Add demos to a dataset (created if missing), listed under ``mask``; returns their new names.

    The existing demos are copied unchanged into a new file that replaces the old one atomically.
    """
    path = Path(path)
    if mask not in MASKS:
        raise DatasetError(f"mask must be one of {', '.join(MASKS)}, got {mask!r}")
    with _locked(path):
        if not path.exists():
            cfg = cfg or SimConfig()
            named = _named(demos, 0)
            _check_cfg(named, cfg)
            masks: dict[str, list[str]] = {"train": [], "valid": []}
            masks[mask] = [d.name for d in named]
            _commit(path, cfg, named, masks)
            return [d.name for d in named]
        old = read(path)
        if cfg is not None and cfg != old.cfg:
            raise DatasetError(f"{path}: was made with a different simulator configuration; merge into a new file instead")
        start = 1 + max((demo_index(n) for n in old.names), default=-1)
        named = _named(demos, start)
        _check_cfg(named, old.cfg)
        masks = {k: list(v) for k, v in old.masks.items()}
        for k in MASKS:
            masks.setdefault(k, [])
        masks[mask] += [d.name for d in named]
        with h5py.File(path, "r") as src:
            sources = {n: src["data"][n] for n in old.names}
            _commit(path, old.cfg, list(old.demos) + named, masks, sources)
        return [d.name for d in named]


def delete(path: str | Path, names: Sequence[str], out: str | Path | None = None) -> list[str]:
    """Remove demos by name; writes ``out`` (default: a new file replacing ``path``). Returns the remaining names.

    Unknown names are an error and nothing is written.
    """
    path = Path(path)
    dest = Path(out) if out is not None else path
    with _locked(dest):
        old = read(path)
        missing = [n for n in names if n not in old.names]
        if missing:
            raise DatasetError(f"{path}: no such demo {', '.join(missing)}; it has {_name_range(old.names)}")
        drop = set(names)
        keep = [d for d in old.demos if d.name not in drop]
        masks = {k: [n for n in v if n not in drop] for k, v in old.masks.items()}
        with h5py.File(path, "r") as src:
            _commit(dest, old.cfg, keep, masks, {d.name: src["data"][d.name] for d in keep})
        return [d.name for d in keep]


def merge(paths: Sequence[str | Path], out: str | Path) -> list[str]:
    """Concatenate datasets made with the same configuration into a new file; masks carry over."""
    if not paths:
        raise DatasetError("merge needs at least one input dataset")
    sets = [read(p) for p in paths]
    cfg = sets[0].cfg
    for s in sets[1:]:
        if s.cfg != cfg:
            raise DatasetError(f"{s.path}: simulator configuration differs from {sets[0].path}; cannot merge")
    demos: list[Demo] = []
    masks: dict[str, list[str]] = {k: [] for k in MASKS}
    for s in sets:
        renamed = _named(s.demos, len(demos))
        rename = {d.name: r.name for d, r in zip(s.demos, renamed, strict=True)}
        for k, v in s.masks.items():
            masks.setdefault(k, []).extend(rename[n] for n in v)
        demos += renamed
    out = Path(out)
    with _locked(out):
        _commit(out, cfg, demos, masks)
    return [d.name for d in demos]


def split(path: str | Path, valid_ratio: float = 0.1, seed: int = 0) -> dict[str, list[str]]:
    """Rewrite the train/valid masks: a seeded random ``valid_ratio`` of the demos (at least one
    when there are ≥ 2 demos) is held out for validation. Returns the masks."""
    if not (0.0 <= valid_ratio < 1.0):
        raise DatasetError(f"valid_ratio must be in [0, 1), got {valid_ratio}")
    path = Path(path)
    with _locked(path):
        old = read(path)
        names = old.names
        n_valid = max(1, round(valid_ratio * len(names))) if valid_ratio > 0 and len(names) >= 2 else 0
        perm = np.random.default_rng(seed).permutation(len(names))
        valid = sorted((names[i] for i in perm[:n_valid]), key=demo_index)
        masks = {"train": [n for n in names if n not in set(valid)], "valid": valid}
        extra = {k: list(v) for k, v in old.masks.items() if k not in MASKS}
        with h5py.File(path, "r") as src:
            _commit(path, old.cfg, list(old.demos), {**extra, **masks}, {n: src["data"][n] for n in names})
        return masks


def _name_range(names: Sequence[str]) -> str:
    if not names:
        return "no demos"
    return f"{len(names)} demos ({names[0]} .. {names[-1]})"


# -- statistics and export ---------------------------------------------------------------------
def _summary(x: np.ndarray) -> dict[str, list[float]]:
    return {
        "min": np.min(x, axis=0).tolist(),
        "max": np.max(x, axis=0).tolist(),
        "mean": np.mean(x, axis=0).tolist(),
        "std": np.std(x, axis=0).tolist(),
    }


def feature_stats(demos: Sequence[Demo], f_max_n: float) -> dict[str, dict[str, list[float]]]:
    """Per-feature statistics for normalisation: the 80-sample actions (per tendon), targets, durations."""
    if not demos:
        raise DatasetError("statistics need at least one demo")
    try:
        actions = np.concatenate([d.resampled(f_max_n) for d in demos])  # (n·80, 2)
    except CurveError as e:
        raise DatasetError(f"cannot fit a demo's forces: {e}") from None
    targets = np.array([d.target for d in demos])
    durations = np.array([[d.duration_s] for d in demos])
    return {"actions": _summary(actions), "target": _summary(targets), "duration_s": _summary(durations)}


def export_csv(path: str | Path, out_dir: str | Path) -> list[Path]:
    """One CSV per demo (t_s, F_left_N, F_right_N) and an index.csv with targets and outcomes."""
    ds = read(path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = []
    for d in ds.demos:
        p = out / f"{d.name}.csv"
        with open(p, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["t_s", "F_left_N", "F_right_N"])
            for tk, (fl, fr) in zip(d.t, d.forces, strict=True):
                w.writerow([f"{tk:.6f}", f"{fl:.6f}", f"{fr:.6f}"])
        files.append(p)
    idx = out / "index.csv"
    with open(idx, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["demo", "x_m", "z_m", "duration_s", "object", "source", "success", "num_samples"])
        for d in ds.demos:
            w.writerow([d.name, d.target[0], d.target[1], d.duration_s, f"{d.obj.shape}:{d.obj.size_m}",
                        d.source, int(d.success), d.num_samples])
    return [idx, *files]
