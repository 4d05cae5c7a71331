"""The Teleop tab's guidance: a live plot of the forces recorded so far over a ghost of the nearest
saved grasp's forces for the current target (:mod:`app.guide`), and the live contact state.

A panel of the page (:class:`app.tab.TabHost`). It only reads: the frames (on the UI thread, a few times a second),
the dataset's demo list and the running recording's forces.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import numpy as np
from viser import uplot

from app.guide import Ghost, contact_words, ghost_of, guide_columns, nearest
from app.live import Frame
from app.plots import FORCE_RGB

if TYPE_CHECKING:
    from app.tab import TabHost

GUIDE_HZ = 5.0
"""Plot updates per second while recording (each sends the whole plot)."""
GHOST_RGB = ("rgba(200,40,40,0.45)", "rgba(40,90,200,0.45)")


class GuidePanel:
    """The guidance plot and the contact line of the Teleop tab."""

    def __init__(self, ui: TabHost) -> None:
        self.ui, self.state, self.sim = ui, ui.state, ui.sim
        self.ghost: Ghost | None = None
        self._key: tuple[Any, ...] | None = None  # (target, object, dataset file state) the ghost was chosen for
        self._last = 0.0
        self._drawn_samples = -1  # recorded samples in the plot (-1: redraw)

    def build(self, gui: Any) -> None:
        self.contact_md = gui.add_markdown("")
        self.ghost_md = gui.add_markdown("")
        series = (uplot.Series(label="t [s]"),
                  *(uplot.Series(label=f"{side} [N]", stroke=FORCE_RGB[k], width=2) for k, side in enumerate(("left", "right"))),
                  *(uplot.Series(label=f"ghost {side}", stroke=GHOST_RGB[k], width=3, dash=(6, 4))
                    for k, side in enumerate(("left", "right"))))
        self.plot = gui.add_uplot(
            guide_columns(None, np.zeros((0, 2))), series, title="your forces (solid) over the nearest grasp's (dashed)",
            # Fixed axes: uPlot's auto range turns the NaN of a series with no sample yet into no range.
            scales={"x": uplot.Scale(time=False, auto=True), "y": uplot.Scale(auto=False, range=(0.0, self.state.cfg.f_max_n))},
            legend=uplot.Legend(show=True), axes=(uplot.Axis(label="t [s] since Record"), uplot.Axis(label="force [N]", size=50)),
            padding=(14, 12, 0, 0), aspect=1.6)

    def _dataset_key(self) -> tuple[Any, ...]:
        p = self.state.dataset_path
        try:
            st = p.stat()
            return (str(p), st.st_mtime_ns, st.st_size)
        except OSError:
            return (str(p), None, None)

    def _choose_ghost(self, frame: Frame) -> None:
        """Pick the ghost again when the target, the object or the dataset changed."""
        key = (frame.target, frame.obj, self._dataset_key())
        if key == self._key:
            return
        self._key, self._drawn_samples = key, -1
        found = nearest(self.state.data.demo_summaries(), frame.target, frame.obj.to_dict())
        if found is None:
            self.ghost = None
            self.ghost_md.content = "No enclosing demo of this object yet: the plot shows your forces alone."
            return
        name, mirrored, d = found
        self.ghost = ghost_of(self.state.data.demo(name), mirrored, d)
        how = " mirrored (tendons swapped)" if mirrored else ""
        self.ghost_md.content = (f"Ghost: **{name}**{how}, a grasp {1000 * d:.0f} mm from this target. Press Record "
                                 "and follow the dashed lines; slow motion (Speed) makes it easier.")

    def on_frame(self, frame: Frame) -> None:
        now = time.perf_counter()
        if now - self._last < 1.0 / GUIDE_HZ:
            return
        self._last = now
        self.contact_md.content = contact_words(frame.contact_links, frame.winding_deg, frame.enclosed)
        self._choose_ghost(frame)
        recorded = self.sim.recorded_forces() if frame.recording else None
        if recorded is not None and not len(recorded) and not self.sim.recording:
            recorded = None  # a frame from before Stop, drawn after it: its recording has ended
        if recorded is None:
            if self._drawn_samples == -1:  # a new ghost: beside the stopped recording, if one waits, or alone
                pending = self.state.data.pending
                last = np.asarray(pending[0].forces).reshape(-1, 2) if pending is not None else np.zeros((0, 2))
                self.plot.data = guide_columns(self.ghost, last)
                self._drawn_samples = len(last)
            return  # after Stop the last recording stays beside the ghost
        if len(recorded) != self._drawn_samples:
            self.plot.data = guide_columns(self.ghost, recorded)
            self._drawn_samples = len(recorded)
