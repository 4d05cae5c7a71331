"""Training curves as TensorBoard event files (the optional ``tensorboard`` extra)."""

from __future__ import annotations

from pathlib import Path

from sim.errors import SpiroflowError


class TensorBoardError(SpiroflowError):
    """``--tensorboard`` without the tensorboard package."""


class TensorBoardCurves:
    """The training loss and the validation MSE as TensorBoard scalars (``train/loss``, ``val/mse``),
    written at every validation; a resumed run appends to the same folder."""

    def __init__(self, log_dir: Path) -> None:
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:
            raise TensorBoardError("--tensorboard needs the tensorboard package: pip install 'spiroflow[tensorboard]'") from None
        self.writer = SummaryWriter(log_dir=str(log_dir))

    def add(self, step: int, loss: float, val: float) -> None:
        self.writer.add_scalar("train/loss", loss, step)
        self.writer.add_scalar("val/mse", val, step)
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()
