"""The HDF5 demonstration dataset (robomimic-compatible; docs/data.md): read, validate and edit it.

Every change writes a complete new file beside the old one and atomically renames it into place
(after an fsync), under an exclusive lock. A process killed at any moment therefore leaves either the
old file or the new one, never a half-written dataset: earlier demos are never lost.

The file layout (robomimic's, with spiroflow's attributes) is in :mod:`data.schema`.
"""

from __future__ import annotations

import contextlib
import csv
import fcntl
import json
import os
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import h5py
import numpy as np

from data.curves import CurveError
from data.demo import Demo, DemoError
from data.schema import (
    CREATED_BY,
    ENV_NAME,
    ENV_TYPE,
    FORCE_TOLERANCE_N,
    MASKS,
    SCHEMA_VERSION,
    DatasetError,
    attr,
    check_members,
    demo_index,
    read_config,
    read_demo,
    write_demo,
)
from sim.config import SimConfig
from sim.errors import SimError

DEFAULT_DATASET = Path(__file__).parent / "assets" / "default_demos.h5"
"""The shipped 30-demo expert dataset (``spiroflow demos generate --n 30 --region train --seed 0``)."""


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
                write_demo(data, d, cfg.f_max_n)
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
    check_members(f)  # links, mapped and filtered storage: refused before any value is read
    cfg = read_config(f, path)
    names = sorted(f["data"].keys(), key=demo_index)
    demos = tuple(read_demo(f["data"][n], n, cfg) for n in names)
    total = int(attr(f["data"], "total", "/data"))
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


def label(path: str | Path, name: str, quality: str | None = None, add_tags: Sequence[str] = (),
          remove_tags: Sequence[str] = (), note: str | None = None) -> Demo:
    """Set a demo's quality, add or remove tags, or replace its note (None / empty: unchanged);
    writes a new file renamed into place and returns the labelled demo. A bad label or an unknown
    demo is an error and nothing is written."""
    path = Path(path)
    with _locked(path):
        old = read(path)
        if name not in old.names:
            raise DatasetError(f"{path}: no such demo {name}; it has {_name_range(old.names)}")
        d = next(x for x in old.demos if x.name == name)
        tags = tuple(t for t in d.tags if t not in set(remove_tags)) + tuple(t for t in add_tags if t not in d.tags)
        try:
            new = replace(d, quality=d.quality if quality is None else quality, tags=tuple(dict.fromkeys(tags)),
                          note=d.note if note is None else note)
        except DemoError as e:
            raise DatasetError(f"{name}: {e}") from None
        demos = [new if x.name == name else x for x in old.demos]
        with h5py.File(path, "r") as src:
            _commit(path, old.cfg, demos, old.masks, {x.name: src["data"][x.name] for x in old.demos if x.name != name})
        return new


def _same_demo(a: Demo, b: Demo) -> bool:
    return a.target == b.target and a.forces.shape == b.forces.shape and bool(np.array_equal(a.forces, b.forces))


def merge(paths: Sequence[str | Path], out: str | Path, unique: bool = False) -> list[str]:
    """Concatenate datasets made with the same configuration into a new file; masks carry over.
    ``unique``: a demo equal to one already taken (same target and forces) is left out, so a
    dataset merged with one that holds it counts it once."""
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
        keep = [d for d in s.demos if not (unique and any(_same_demo(d, o) for o in demos))]
        renamed = _named(keep, len(demos))
        rename = {d.name: r.name for d, r in zip(keep, renamed, strict=True)}
        for k, v in s.masks.items():
            masks.setdefault(k, []).extend(rename[n] for n in v if n in rename)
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
