"""Where the networks run: ``cpu`` (the default everywhere, and what every test uses), ``cuda``, or
``auto`` (CUDA when this torch build sees a GPU).

Random draws stay on the CPU generator whichever device computes (the noise is moved to the
device), so a seeded run draws the same numbers on both; on the CPU path results are exactly
those of a run without a device choice.
"""

from __future__ import annotations

import torch

from sim.errors import SpiroflowError
from sim.limits import DEVICES


class DeviceError(SpiroflowError):
    """A device that is unknown or not there."""


def resolve(name: str | torch.device = "cpu") -> torch.device:
    """The torch device for ``name`` (auto|cpu|cuda); DeviceError when CUDA is asked for and absent."""
    if isinstance(name, torch.device):
        return name
    if name not in DEVICES:
        raise DeviceError(f"device must be one of {', '.join(DEVICES)}, got {name!r}")
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise DeviceError(f"no CUDA device: this torch {torch.__version__} build sees no GPU (the pinned wheel is the "
                          "CPU one; the README says how to install a CUDA build), or use --device cpu")
    return torch.device(name)
