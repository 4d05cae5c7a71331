"""Datasets that carry more than their own data: copies of a valid file with one hostile member.

Each edit keeps every value valid, so only the structural check (``data.schema.check_members``)
can refuse the file. Used by the dataset, CLI and upload tests.
"""

import shutil
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np


def _external_link(f: h5py.File, side: Path) -> str:
    f["data/demo_0/passwd"] = h5py.ExternalLink("/etc/passwd", "/")
    return "/data/demo_0/passwd"


def _soft_link_out(f: h5py.File, side: Path) -> str:
    f["data/demo_0/borrowed"] = h5py.SoftLink("/data/demo_1/actions")
    return "/data/demo_0/borrowed"


def _soft_link_up(f: h5py.File, side: Path) -> str:
    f["mask/everything"] = h5py.SoftLink("/data")
    return "/mask/everything"


def _virtual(f: h5py.File, side: Path) -> str:
    # The demo's own actions, but read through another file: the values match, the bytes are foreign.
    actions = f["data/demo_0/actions"][()]
    with h5py.File(side, "w") as s:
        s["actions"] = actions
    layout = h5py.VirtualLayout(shape=actions.shape, dtype=actions.dtype)
    layout[...] = h5py.VirtualSource(str(side), "actions", shape=actions.shape)
    del f["data/demo_0/actions"]
    f["data/demo_0"].create_virtual_dataset("actions", layout)
    return "/data/demo_0/actions"


def _external_storage(f: h5py.File, side: Path) -> str:
    n = f["data/demo_0/rewards"].shape[0]
    side.write_bytes(np.zeros(n).tobytes())
    del f["data/demo_0/rewards"]
    f["data/demo_0"].create_dataset("rewards", shape=(n,), dtype="<f8", external=[(str(side), 0, 8 * n)])
    return "/data/demo_0/rewards"


def _filtered(f: h5py.File, side: Path) -> str:
    n = f["data/demo_0/rewards"].shape[0]
    del f["data/demo_0/rewards"]
    f["data/demo_0"].create_dataset("rewards", data=np.zeros(n), compression="gzip", chunks=True)
    return "/data/demo_0/rewards"


HOSTILE: dict[str, Callable[[h5py.File, Path], str]] = {
    "external link": _external_link,
    "soft link out of the demo": _soft_link_out,
    "soft link outside any demo": _soft_link_up,
    "virtual dataset": _virtual,
    "external raw storage": _external_storage,
    "filter": _filtered,
}


def craft(src: Path, dst: Path, kind: str) -> str:
    """Copy ``src`` to ``dst`` and add the ``kind`` member; returns that member's path."""
    shutil.copy(src, dst)
    with h5py.File(dst, "a") as f:
        return HOSTILE[kind](f, dst.with_name(dst.stem + "_side.bin"))
