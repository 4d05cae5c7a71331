"""The app's working dataset: the one HDF5 file the page and the API read and write.

It holds the file, a cached summary of its demos, the stopped recording waiting for Save, and the
uploads that replace it. Every write goes through ``data.dataset`` (atomic and fsynced, so a crash
leaves the old file or the new one), under one lock, and then tells the app that the data changed.
"""

from __future__ import annotations

import os
import shutil
import threading
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from app.checks import MAX_DEMO_SAMPLES, MAX_UPLOAD_BYTES, RequestError, check_float, check_target
from data import dataset
from data.dataset import DEFAULT_DATASET, DatasetError
from data.demo import RECORD_RATE_HZ, Demo
from sim.config import ObjectSpec, SimConfig
from sim.controls import validate_forces
from sim.errors import SimError
from sim.metrics import GraspResult


class WorkingDataset:
    """The dataset one running app works on.

    Args:
        path: The dataset file; ``None`` copies the shipped default into ``workdir`` first (the
            package's own file is never written).
        workdir: Where the working dataset and the uploads it replaced go.
        on_change: Called after every change of the file (the page refreshes its table).
        obj: The live object, whose shape a recorded demo keeps.
    """

    def __init__(self, path: Path | None, workdir: Path, on_change: Callable[[], None],
                 obj: Callable[[], ObjectSpec], cfg: SimConfig | None = None) -> None:
        self.workdir = Path(workdir)
        if path is None:
            path = self.workdir / "demos.h5"
            if not path.exists():
                shutil.copyfile(DEFAULT_DATASET, path)
        self.dataset_path = Path(path)
        if self.dataset_path.exists():
            ds = dataset.validate(self.dataset_path)  # refuse to start on a broken file
            cfg = cfg or ds.cfg
        self.cfg = cfg or SimConfig()
        self._changed = on_change
        self._obj = obj
        self._pending: tuple[Demo, GraspResult] | None = None  # the stopped recording, under _lock
        self._lock = threading.RLock()
        self._uploads = 0
        self._summary: list[dict[str, Any]] | None = None

    def append(self, demos: list[Demo]) -> None:
        """Append demos a background job made (extend, refine) and tell the app."""
        with self._lock:
            dataset.append(self.dataset_path, demos, cfg=self.cfg)
            self._summary = None
        self._changed()

    def demo_summaries(self) -> list[dict[str, Any]]:
        """One row per demo of the current dataset (cached until the file changes through the app)."""
        with self._lock:
            if self._summary is None:
                if not self.dataset_path.exists():
                    self._summary = []
                else:
                    ds = dataset.read(self.dataset_path)
                    valid = set(ds.masks.get("valid", ()))
                    self._summary = [
                        {"name": d.name, "source": d.source, "target": list(d.target), "duration_s": d.duration_s,
                         "object": d.obj.to_dict(), "success": d.success, "num_samples": d.num_samples,
                         "mask": "valid" if d.name in valid else "train", "created_at": d.created_at,
                         "quality": d.quality, "tags": list(d.tags), "note": d.note}
                        for d in ds.demos
                    ]
            return list(self._summary)

    def num_demos(self) -> int:
        return len(self.demo_summaries())

    def demo(self, name: str) -> Demo:
        with self._lock:
            names = [d["name"] for d in self.demo_summaries()]
            if name not in names:
                raise RequestError(f"no demo {name!r} in the dataset", 404)
            return next(d for d in dataset.read(self.dataset_path).demos if d.name == name)

    @property
    def pending(self) -> tuple[Demo, GraspResult] | None:
        """The stopped recording waiting for Save or Discard (None when there is none)."""
        with self._lock:
            return self._pending

    def set_pending(self, recording: tuple[Demo, GraspResult] | None) -> None:
        """Keep a stopped recording for Save (None discards it)."""
        with self._lock:
            self._pending = recording

    def save_pending(self) -> tuple[str, int]:
        """Write the stopped recording to the dataset; returns (its name, the new demo count)."""
        with self._lock:
            if self._pending is None:
                raise RequestError("nothing to save: record a demonstration and stop it first", 409)
            demo, _ = self._pending
            try:
                (name,) = dataset.append(self.dataset_path, [demo], cfg=self.cfg)
            except DatasetError as e:
                raise RequestError(f"could not save the demo: {e}", 409) from None
            self._pending = None
            self._summary = None
            count = self.num_demos()
        self._changed()
        return name, count

    def delete_demo(self, name: str) -> int:
        """Remove one demo; returns the new count."""
        with self._lock:
            if not isinstance(name, str) or name not in {d["name"] for d in self.demo_summaries()}:
                raise RequestError(f"no demo {name!r} in the dataset", 404)
            dataset.delete(self.dataset_path, [name])
            self._summary = None
            count = self.num_demos()
        self._changed()
        return count

    def label_demo(self, name: str, quality: str | None = None, tags: list[str] | None = None,
                   note: str | None = None) -> Demo:
        """Set one demo's quality, replace its tags (None: unchanged) or its note; returns it."""
        with self._lock:
            old = self.demo(name)  # 404 for an unknown demo
            try:
                demo = dataset.label(self.dataset_path, name, quality, tags or (), old.tags if tags is not None else (), note)
            except DatasetError as e:
                raise RequestError(str(e), 422) from None
            self._summary = None
        self._changed()
        return demo

    def dataset_bytes(self) -> bytes:
        with self._lock:
            if not self.dataset_path.exists():
                raise RequestError("the dataset is empty: save a demo first", 404)
            return self.dataset_path.read_bytes()

    def dataset_lerobot_zip(self) -> bytes:
        """The dataset as a zipped LeRobotDataset v3.0 folder (data/lerobot.py)."""
        from data.lerobot import export_zip

        with self._lock:
            if not self.dataset_path.exists():
                raise RequestError("the dataset is empty: save a demo first", 404)
            return export_zip(self.dataset_path, self.dataset_path.stem + "_lerobot")

    def upload(self, content: bytes, filename: str = "upload.h5") -> int:
        """Validate an uploaded dataset and make it the working one.

        The validated file is renamed over the working dataset in one step (so a restart opens it
        too, and a crash leaves the old or the new file, never a mix); the file it replaces is kept
        as ``uploads/replaced-<n>.h5``.
        """
        if len(content) > MAX_UPLOAD_BYTES:
            raise RequestError(f"upload is {len(content)} bytes; the limit is {MAX_UPLOAD_BYTES}", 413)
        if not content:
            raise RequestError("upload is empty", 400)
        with self._lock:
            self._uploads += 1
            up = self.workdir / "uploads"
            up.mkdir(exist_ok=True)
            # Our own names, in the working dataset's folder so the rename is atomic: the client's
            # file name is never a path.
            tmp = self.dataset_path.with_name(f".{self.dataset_path.name}.upload-{self._uploads}.partial")
            with open(tmp, "wb") as f:
                f.write(content)
                f.flush()
                os.fsync(f.fileno())
            try:
                ds = dataset.validate(tmp)
            except (DatasetError, OSError) as e:
                tmp.unlink(missing_ok=True)
                why = str(e).replace(f"{tmp}: ", "").replace(str(tmp), "the file")  # no server path in the reply
                raise RequestError(f"{Path(str(filename)).name or 'upload'} arrived but is not a valid spiroflow dataset "
                                   f"({why}); the current dataset is unchanged", 422) from None
            if self.dataset_path.exists():
                shutil.copyfile(self.dataset_path, up / f"replaced-{self._uploads}.h5")
            tmp.replace(self.dataset_path)
            self._summary = None
            count = len(ds)
        self._changed()
        return count

    def record_demo(self, target: Any, forces: Any, rate_hz: Any = RECORD_RATE_HZ) -> tuple[str, int, GraspResult]:
        """Execute forces sampled at ``rate_hz`` from rest at ``target`` (the live object), record the
        demonstration as teleoperation does and append it. Returns (its name, the new count, verdict).

        The reply comes only once the demo is on disk (the dataset's atomic, fsynced append).
        """
        from data.curves import fit
        from data.demo import record_demo

        o = check_target(self.cfg, target)
        rate = check_float(rate_hz, "rate_hz", 1.0, 1000.0)
        try:
            f = validate_forces(np.asarray(forces, dtype=float), self.cfg)
        except (SimError, TypeError, ValueError) as e:
            raise RequestError(f"forces: {e}", 422) from None
        if f.ndim != 2 or not 4 <= len(f) <= MAX_DEMO_SAMPLES:
            raise RequestError(f"forces must be 4..{MAX_DEMO_SAMPLES} rows of (left, right) tensions in N", 422)
        t = np.arange(len(f)) / rate
        if t[-1] > MAX_DEMO_SAMPLES / RECORD_RATE_HZ:
            raise RequestError(f"a demonstration lasts at most {MAX_DEMO_SAMPLES / RECORD_RATE_HZ:.0f} s; "
                               f"{len(f)} samples at {rate:g} Hz are {t[-1]:.1f} s", 422)
        curve = fit(t, f, float(t[-1]), self.cfg.f_max_n)
        demo, result = record_demo(curve, float(t[-1]), o, self.cfg, self._obj(), source="teleop")
        if not demo.success:  # a teleop demo that did not grasp is kept, labelled bad (relabel to train on it)
            demo = replace(demo, quality="bad")
        with self._lock:
            try:
                (name,) = dataset.append(self.dataset_path, [demo], cfg=self.cfg)
            except DatasetError as e:
                raise RequestError(f"could not save the demo: {e}", 409) from None
            self._summary = None
            count = self.num_demos()
        self._changed()
        return name, count, result
