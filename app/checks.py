"""What a request to the app may ask for, and how it is refused: the bounds of the page's and the
API's inputs, the validators both front ends go through, and who holds the controls."""

from __future__ import annotations

import math
import threading
from typing import Any

import numpy as np

from sim.config import SimConfig
from sim.errors import SimError, SpiroflowError

MAX_UPLOAD_BYTES = 64 * 1024 * 1024
"""Largest dataset accepted by upload: ~900 demos with full states; bigger files go through the CLI."""
MAX_SAMPLES = 1000
MAX_STEPS = 1000
MAX_DEMO_SAMPLES = 3000
"""Longest demonstration POST /api/demos takes: 60 s at the teleop rate of 50 Hz."""
MAX_EXTEND = 200
"""Most expert demos one page job adds (about 15 s each on 2 cores)."""


class RequestError(SpiroflowError):
    """Bad input from a client (HTTP 400/404/409/413/422, a UI notification); ``status`` is the HTTP code."""

    status = 400


class Controls:
    """Which browser (viser client id) holds the teleoperation controls; None when free.

    viser calls the handlers of different browsers on different threads: claim and release are
    atomic, so two browsers that click at once never both hold the controls.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._holder: int | None = None

    @property
    def holder(self) -> int | None:
        with self._lock:
            return self._holder

    def claim(self, client_id: int) -> bool:
        """Take the controls if they are free or already ours; False if another browser holds them."""
        with self._lock:
            if self._holder is None:
                self._holder = client_id
            return self._holder == client_id

    def release(self, client_id: int) -> None:
        with self._lock:
            if self._holder == client_id:
                self._holder = None


def check_int(value: Any, name: str, lo: int, hi: int) -> int:
    """An integer in [lo, hi] from a request, or RequestError naming it."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value != int(value):
        raise RequestError(f"{name} must be an integer in {lo}..{hi}, got {value!r}", 422)
    if not lo <= int(value) <= hi:
        raise RequestError(f"{name} must be in {lo}..{hi}, got {int(value)}", 422)
    return int(value)


def check_float(value: Any, name: str, lo: float, hi: float) -> float:
    """A finite number in [lo, hi] from a request, or RequestError naming it."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise RequestError(f"{name} must be a number in {lo}..{hi}, got {value!r}", 422)
    if not lo <= float(value) <= hi:
        raise RequestError(f"{name} must be in {lo}..{hi}, got {value}", 422)
    return float(value)


def check_target(cfg: SimConfig, value: Any) -> tuple[float, float]:
    """A target (x, z) [m] inside ``cfg``'s R_val, or RequestError (422)."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise RequestError(f"target must be two numbers [x, z] in m, got {value!r}", 422) from None
    try:
        return cfg.workspace.validate(arr)
    except SimError as e:
        raise RequestError(str(e), 422) from None
