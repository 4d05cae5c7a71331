"""Argument types that check a number's range while parsing, so a bad value is one argparse line (exit 2).

Every numeric option of the ``spiroflow`` command goes through one of these: a value that would
reach a config unchecked (a patch of 0, a NaN learning rate, a negative seed) is refused with the
option's name and the allowed range before any work starts.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
from collections.abc import Callable
from pathlib import Path

from sim.config import MOUNTS, SimConfig

SEED_MAX = 2**31 - 1
"""Seeds are 31-bit so every generator (NumPy, torch, MuJoCo's reset) accepts them."""


def int_in(lo: int, hi: int) -> Callable[[str], int]:
    """An argparse ``type``: an integer in [lo, hi]."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer in {lo}..{hi}, got {text!r}") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"must be in {lo}..{hi}, got {value}")
        return value

    parse.__name__ = "integer"  # argparse names the type in its message
    return parse


def float_in(lo: float, hi: float, lo_open: bool = False) -> Callable[[str], float]:
    """An argparse ``type``: a finite number in [lo, hi] (or (lo, hi] with ``lo_open``)."""
    shown = f"{'(' if lo_open else '['}{lo:g}, {hi:g}]"

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number in {shown}, got {text!r}") from None
        ok = math.isfinite(value) and (lo < value if lo_open else lo <= value) and value <= hi
        if not ok:
            raise argparse.ArgumentTypeError(f"must be a number in {shown}, got {text}")
        return value

    parse.__name__ = "number"
    return parse


def finite(text: str) -> float:
    """An argparse ``type``: any finite number (targets: the workspace check says where they may be)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text}")
    return value


seed_int = int_in(0, SEED_MAX)
"""An argparse ``type`` for every ``--seed``."""


DEFAULT_POLICY_NAME = "default"
"""``--policy default`` names the policy shipped with the package."""


def default_policy_path() -> Path:
    """Where the shipped policy lives, found without importing the policy package (and torch)."""
    spec = importlib.util.find_spec("policy")
    assert spec is not None and spec.origin is not None
    return Path(spec.origin).parent / "assets" / "default.pt"


def policy_arg(text: str) -> Path:
    """An argparse ``type`` for ``--policy``: ``default`` (the shipped policy) or an existing checkpoint file."""
    path = default_policy_path() if text == DEFAULT_POLICY_NAME else Path(text)
    if not path.is_file():
        what = "the shipped default policy is missing" if text == DEFAULT_POLICY_NAME else "no such checkpoint file"
        raise argparse.ArgumentTypeError(f"{what}: {path}")
    return path


def mount_arg(sp: argparse.ArgumentParser, default: str | None = SimConfig.mount, what: str = "") -> None:
    """``--mount block|face``: what the base unit is hinged to (``SimConfig.mount``)."""
    said = f"default {default}" if default else "default: the physics the plans were found in"
    sp.add_argument("--mount", default=default, choices=MOUNTS,
                    help=f"{what}block: the box that stops the base hinge at ~3°; face: the base turns to its "
                         f"joint limit ({said})")
