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
from dataclasses import replace
from pathlib import Path

from sim.config import MOUNTS, PHYSICS_PRESETS, SimConfig, physics_preset
from sim.errors import SimError, UsageError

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
"""``--policy default`` names the package's default policy: the basin replay (``basin.pt``)."""
FLOW_POLICY_NAME = "flow"
"""``--policy flow`` names the shipped flow policy (``default.pt``: the file kept its name from before the
basin replay became the default, so the records and commands that name it still resolve)."""
SHIPPED_FILES = {DEFAULT_POLICY_NAME: "basin.pt", FLOW_POLICY_NAME: "default.pt"}
POLICY_HELP = "a checkpoint, default (the shipped basin replay) or flow (the shipped flow)"
"""The help of every ``--policy`` that takes :func:`policy_arg`."""


def shipped_policy_path(name: str = DEFAULT_POLICY_NAME) -> Path:
    """Where a shipped policy lives (``default`` or ``flow``), found without importing torch."""
    spec = importlib.util.find_spec("policy")
    assert spec is not None and spec.origin is not None
    return Path(spec.origin).parent / "assets" / SHIPPED_FILES[name]


def default_policy_path() -> Path:
    """Where the default policy (the shipped basin replay) lives."""
    return shipped_policy_path(DEFAULT_POLICY_NAME)


def flow_policy_path() -> Path:
    """Where the shipped flow policy lives."""
    return shipped_policy_path(FLOW_POLICY_NAME)


def policy_arg(text: str) -> Path:
    """An argparse ``type`` for ``--policy``: ``default`` (the shipped basin replay), ``flow`` (the shipped
    flow) or an existing checkpoint file."""
    shipped = text in SHIPPED_FILES
    path = shipped_policy_path(text) if shipped else Path(text)
    if not path.is_file():
        what = f"the shipped {text} policy is missing" if shipped else "no such checkpoint file"
        raise argparse.ArgumentTypeError(f"{what}: {path}")
    return path


def physics_args(sp: argparse.ArgumentParser, keep: bool = False) -> None:
    """``--physics NAME``, ``--mount block|face``, ``--tendon-friction MU``, ``--stick-slip``,
    ``--motor-tau S``, ``--stiffness-taper P`` and ``--damping-ratio Z``: the physics options beside the nominal arm. A named physics is applied first,
    and the single options given on top of it.

    With ``keep`` (a command that replays stored plans) an option left out keeps the stored physics.
    """
    stored = "default: as stored"
    said = "default: the physics the plans were found in" if keep else f"default {SimConfig.mount}"
    sp.add_argument("--physics", default=None, choices=tuple(PHYSICS_PRESETS),
                    help="a named physics: nominal (the defaults) or hardware-fit (the stiffness profile and "
                         "damping identified on a printed SpiRob, and a base that turns; docs/design.md)"
                         + (f" ({stored})" if keep else " (default nominal)"))
    sp.add_argument("--mount", default=None, choices=MOUNTS,
                    help=f"what the base hinges on: block, the box that stops the base hinge at ~3°; face, the base "
                         f"turns to its joint limit ({said})")
    sp.add_argument("--motor-tau", type=float_in(0.0, 2.0), default=None,
                    metavar="S", help="time constant [s] of the tendon tension following its command, 0..2 "
                                      f"(0: at once; {stored if keep else 'default 0'})")
    sp.add_argument("--tendon-friction", type=float_in(0.0, 1.0), metavar="MU", default=None,
                    help="capstan friction μ of the cables [1/rad], 0..1 "
                         f"({stored if keep else f'default {SimConfig.tendon_friction:g}'})")
    sp.add_argument("--stick-slip", action=argparse.BooleanOptionalAction, default=None,
                    help="cable friction that sticks and depends on the sliding direction, with memory (needs a "
                         f"tendon friction > 0; {stored if keep else 'default off'})")
    sp.add_argument("--stiffness-taper", type=float_in(0.0, 6.0), default=None, metavar="P",
                    help="hinge stiffness k_base·s^P toward the tip, 0..6 (3: a self-similar unit's bending "
                         f"stiffness; {stored if keep else f'default {SimConfig.k_taper_exp:g}'})")
    sp.add_argument("--damping-ratio", type=float_in(0.0, 10.0), default=None, metavar="Z",
                    help=f"damping ratio ζ of every hinge, 0..10 ({stored if keep else f'default {SimConfig.damping_ratio:g}'})")


def physics_cfg(a: argparse.Namespace, base: SimConfig) -> SimConfig:
    """``base`` with the named physics and then the single physics options that were given (see
    :func:`physics_args`)."""
    changes: dict[str, object] = {}
    if a.tendon_friction is not None:
        changes["tendon_friction"] = a.tendon_friction
    if a.mount is not None:
        changes["mount"] = a.mount
    if a.motor_tau is not None:
        changes["motor_tau_s"] = a.motor_tau
    if a.stick_slip is not None:
        changes["tendon_stick_slip"] = a.stick_slip
    if a.stiffness_taper is not None:
        changes["k_taper_exp"] = a.stiffness_taper
    if a.damping_ratio is not None:
        changes["damping_ratio"] = a.damping_ratio
    try:
        named = physics_preset(a.physics, base) if a.physics is not None else base
        return replace(named, **changes)  # type: ignore[arg-type]
    except SimError as e:
        raise UsageError(str(e)) from None


def device_flag(sp: argparse.ArgumentParser, what: str) -> None:
    """``--device auto|cpu|cuda`` (where the network runs; default cpu)."""
    from sim.limits import DEVICES

    sp.add_argument("--device", default="cpu", choices=DEVICES,
                    help=f"where {what} runs: cpu (default), auto (a GPU when torch sees one) or cuda")
