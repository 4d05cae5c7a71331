"""Which of a dataset's demos train a policy and which are held out to validate it."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from data import dataset
from data.dataset import DatasetError
from sim.errors import SpiroflowError

MIN_DEMOS = 2


class TrainError(SpiroflowError):
    """Bad training input: unusable dataset, too few demos, an incompatible checkpoint."""


def load_demos(path: str | Path, max_demos: int = 0,
               exclude_quality: tuple[str, ...] = ()) -> tuple[dataset.Dataset, list, list]:
    """(dataset, train demos, held-out demos); the 'valid' mask is held out, or 10 % when it is empty.
    Demos labelled with a quality in ``exclude_quality`` are left out of both."""
    try:
        ds = dataset.read(path)
    except DatasetError as e:
        raise TrainError(f"cannot train on {path}: {e}") from None
    if exclude_quality:
        ds = replace(ds, demos=tuple(d for d in ds.demos if d.quality not in set(exclude_quality)))
    if len(ds) < MIN_DEMOS:
        raise TrainError(f"{path} has {len(ds)} demos; training needs at least {MIN_DEMOS}")
    valid_names = set(ds.masks.get("valid", ()))
    if not valid_names and len(ds) >= 5:
        perm = np.random.default_rng(0).permutation(len(ds))
        valid_names = {ds.demos[i].name for i in perm[: max(1, len(ds) // 10)]}
    train = [d for d in ds.demos if d.name not in valid_names]
    valid = [d for d in ds.demos if d.name in valid_names] or train[:1]
    if max_demos:
        train = train[:max_demos]
    if len(train) < MIN_DEMOS - 1:
        raise TrainError(f"{path} leaves {len(train)} training demos after holding out {len(valid)}")
    return ds, train, valid
