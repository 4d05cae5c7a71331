"""The Demos tab's replay you can scrub: a timeline slider over the picked demo, Play / Pause,
one recorded frame back and forward, the replay speed, the demo's two forces with a cursor at the
moment shown, and the demo's stats.

A part of :class:`app.ui_demos.DemosTab`. Every widget change is the controls holder's (the
``guarded`` rule); the physics thread's replay clock is the truth, and the timeline and cursor
follow it from the frames, on the UI thread.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import viser
from viser import uplot

from app.live import Frame
from app.plots import demo_stats, links_phrase, replay_data, replay_series
from app.replay import REPLAY_SPEEDS, ReplayClock
from data.demo import RECORD_RATE_HZ, Demo

if TYPE_CHECKING:
    from app.tab import TabHost

SPEED_LABELS = tuple(f"{s:g}×" for s in REPLAY_SPEEDS)
FRAME_BACK, PLAY, PAUSE, FRAME_FORWARD = "◀ frame", "Play", "Pause", "frame ▶"


class ReplayPanel:
    """The scrubbable replay's widgets and callbacks, for the demo picked in the Demos tab."""

    def __init__(self, ui: TabHost, picked: Callable[[], str]) -> None:
        self.ui, self.state, self.sim = ui, ui.state, ui.sim
        self.picked = picked  # the name of the demo picked in the Demos tab
        self.demo: Demo | None = None  # the picked demo, as loaded for the plot and the stats
        self._syncing = False  # True while the panel itself moves the timeline (not a person's drag)
        self._cursor: tuple[str, int] | None = None  # (demo, sample) the plot's cursor was last drawn at
        self._now: tuple[str, int, bool, float] | None = None  # what the time line last said

    def build(self, gui: Any) -> None:
        self.replay_btn = gui.add_button("Replay", icon=viser.Icon.PLAYER_PLAY, hint="play the demo from its start")
        with gui.add_folder("Timeline"):
            self.timeline = gui.add_slider("Time [s]", min=0.0, max=1.0, step=1.0 / RECORD_RATE_HZ, initial_value=0.0,
                                           hint="drag to any moment of the demo (the replay pauses there)")
            self.transport = gui.add_button_group("Replay controls", (FRAME_BACK, PLAY, PAUSE, FRAME_FORWARD))
            self.speed = gui.add_dropdown("Replay speed", SPEED_LABELS, initial_value="1×")
            self.plot = gui.add_uplot(
                replay_data(np.zeros(2), np.zeros((2, 2)), 0), replay_series(), title="the demo's tendon forces",
                # A fixed force axis: uPlot's auto range turns NaN (the cursor columns' gaps) into no range at all.
                scales={"x": uplot.Scale(time=False, auto=True),
                        "y": uplot.Scale(auto=False, range=(0.0, self.state.cfg.f_max_n))},
                legend=uplot.Legend(show=True),
                axes=(uplot.Axis(label="t [s]"), uplot.Axis(label="force [N]", size=50)),
                padding=(14, 12, 0, 0), aspect=1.6)
            self.stats_md = gui.add_markdown("")
            self.now_md = gui.add_markdown("")

    def wire(self) -> None:
        guarded = self.ui.guarded
        self.replay_btn.on_click(guarded(self._replay))
        self.timeline.on_update(self._timeline_moved)
        self.transport.on_click(guarded(self._transport))
        self.speed.on_update(guarded(self._speed))
        self.sim.add_listener(self._frame)

    # -- the picked demo ---------------------------------------------------------------------------
    def show(self, name: str | None) -> None:
        """Load the picked demo into the plot, the stats and the timeline's range (UI thread)."""
        if name is None or name not in {r["name"] for r in self.state.data.demo_summaries()}:
            self.demo, self.stats_md.content = None, ""
            return
        d = self.demo = self.state.data.demo(name)
        self._cursor = self._now = None
        self.stats_md.content = demo_stats(d)
        r = self.sim.frame().replay
        at = r if r is not None and r.demo == name else None  # where a running replay of it stands
        self._set_timeline(0.0 if at is None else at.t_s, d.duration_s)
        self._draw_cursor(0 if at is None else at.k)

    def _set_timeline(self, t_s: float, duration_s: float | None = None) -> None:
        self._syncing = True
        try:
            if duration_s is not None:
                self.timeline.max = max(round(duration_s, 2), 0.02)
            self.timeline.value = round(t_s, 2)
        finally:
            self._syncing = False

    def _draw_cursor(self, k: int) -> None:
        d = self.demo
        if d is None or self._cursor == (d.name, k):
            return
        self._cursor = (d.name, k)
        self.plot.data = replay_data(d.t, d.forces, k)

    # -- controls ----------------------------------------------------------------------------------
    def _running(self) -> bool:
        """The picked demo is the one being replayed."""
        r = self.sim.frame().replay
        return self.demo is not None and r is not None and r.demo == self.demo.name

    def _start(self, t_s: float, paused: bool) -> None:
        """Replay the picked demo from ``t_s`` [s], at the target it was recorded at."""
        d = self.state.data.demo(self.picked())
        if self.demo is None or self.demo.name != d.name:
            self.show(d.name)
        self.sim.replay(d, on_done=lambda: self._done(d.name), t_s=t_s, paused=paused, speed=self._speed_value())
        self.ui.show_target((d.target[0], d.target[1]))

    def _done(self, name: str) -> None:
        if self.demo is not None and self.demo.name == name:
            self._now = None
            self.now_md.content = f"Replay of {name} ended at {self.demo.duration_s:.2f} s; the arm is live again."
        self.ui.hold_sequence_end()
        self.ui.notify(None, "Replay done", f"{name}; the sliders show the forces the arm is now under", seconds=3.0)

    def _replay(self, event: Any) -> None:
        self._start(0.0, paused=False)

    def _timeline_moved(self, event: Any) -> None:
        if self._syncing:
            return
        self.ui.guarded(self._seek)(event)

    def _seek(self, event: Any) -> None:
        t = float(self.timeline.value)
        if self._running():
            self.sim.scrub(lambda c: c.seek(t))
        else:
            self._start(t, paused=True)

    def _transport(self, event: Any) -> None:
        what = event.target.value
        if not self._running():
            self._start(float(self.timeline.value), paused=True)
        if what == PLAY:
            self.sim.scrub(ReplayClock.play)
        elif what == PAUSE:
            self.sim.scrub(lambda c: setattr(c, "paused", True))
        else:
            self.sim.scrub(lambda c: c.step_frames(-1 if what == FRAME_BACK else 1))

    def _speed_value(self) -> float:
        return REPLAY_SPEEDS[SPEED_LABELS.index(str(self.speed.value))]

    def _speed(self, event: Any) -> None:
        s = self._speed_value()
        if self._running():
            self.sim.scrub(lambda c: setattr(c, "speed", s))

    # -- per frame (UI thread) ---------------------------------------------------------------------
    def _frame(self, frame: Frame) -> None:
        r = frame.replay
        if r is None or self.demo is None or r.demo != self.demo.name:
            return
        now = (r.demo, r.k, r.paused, r.speed)
        if now == self._now:
            return
        self._now = now
        self._set_timeline(r.t_s)
        self._draw_cursor(r.k)
        f = self.demo.forces[r.k]
        state = "paused" if r.paused else f"playing at {r.speed:g}×"
        self.now_md.content = (f"t = {r.t_s:.2f} s of {r.duration_s:.2f} s (sample {r.k + 1} of {r.n}, {state}) · "
                               f"F = ({f[0]:.2f}, {f[1]:.2f}) N · {links_phrase(frame.contact_links)} in contact")
