"""The UI thread: one thread that runs every call the physics, the jobs and the HTTP handlers make
toward the browser.

viser's message buffer is not safe to update from arbitrary threads at once: updated from the
physics thread it once raised ``deque mutated during iteration`` and killed that thread mid-grasp.
So no thread but this one (and viser's own handler threads, which viser runs its callbacks on)
touches viser: the physics thread publishes its frames and end-of-sequence events here, jobs and
HTTP handlers post their notifications here, and this thread calls the UI code, guarded.

Frames are coalesced: only the newest waiting frame is drawn, so a slow browser connection makes
the view skip frames instead of building a backlog. Posted calls run in order, none is dropped.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable
from typing import Any

log = logging.getLogger("spiroflow.ui")

_FRAME = object()
"""Queue marker: the newest frame is waiting in the frame slot."""
_STOP = object()


class EventPump:
    """A queue of UI calls and a frame slot, drained by one daemon thread (``spiroflow-ui``).

    Until :meth:`start`, nothing runs by itself: :meth:`drain` runs what is waiting on the caller's
    thread (tests step the physics by hand and drain afterwards).
    """

    def __init__(self) -> None:
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._frame_lock = threading.Lock()
        self._frame: Any = None
        self._frame_queued = False
        self._frame_listeners: list[Callable[[Any], None]] = []
        self._thread: threading.Thread | None = None
        self.errors = 0
        """UI calls that raised (logged, then skipped: the next call runs)."""
        self.frames = 0
        """Frames handed to the frame listeners."""

    # -- what other threads call ---------------------------------------------------------------
    def add_frame_listener(self, fn: Callable[[Any], None]) -> None:
        """``fn(frame)`` runs on the UI thread for the newest published frame."""
        self._frame_listeners.append(fn)

    def publish_frame(self, frame: Any) -> None:
        """Make ``frame`` the newest one; the UI thread draws it unless a newer one comes first."""
        with self._frame_lock:
            self._frame = frame
            if self._frame_queued:
                return
            self._frame_queued = True
        self._queue.put(_FRAME)

    def post(self, fn: Callable[..., Any], *args: Any) -> None:
        """Run ``fn(*args)`` on the UI thread, after everything posted before it."""
        self._queue.put((fn, args))

    # -- the thread ------------------------------------------------------------------------------
    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._loop, name="spiroflow-ui", daemon=True)
            self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        """Finish what is queued, then end the thread."""
        if self._thread is not None:
            self._queue.put(_STOP)
            self._thread.join(timeout=timeout_s)
            self._thread = None

    @property
    def running(self) -> bool:
        return self._thread is not None

    def on_ui_thread(self) -> bool:
        """True when called from the UI thread itself."""
        return self._thread is not None and threading.current_thread() is self._thread

    def _loop(self) -> None:
        while True:
            item = self._queue.get()
            if item is _STOP:
                return
            self._run(item)

    def drain(self) -> int:
        """Run everything waiting now on the caller's thread (only while the thread is not running);
        returns how many items ran."""
        if self._thread is not None:
            raise RuntimeError("the UI thread is running: it drains the queue itself")
        n = 0
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                return n
            if item is not _STOP:
                self._run(item)
                n += 1

    def _run(self, item: Any) -> None:
        if item is _FRAME:
            with self._frame_lock:
                frame, self._frame, self._frame_queued = self._frame, None, False
            self.frames += 1
            for fn in list(self._frame_listeners):
                self._guarded(fn, frame)
        else:
            fn, args = item
            self._guarded(fn, *args)

    def _guarded(self, fn: Callable[..., Any], *args: Any) -> None:
        """Run one UI call; its exception is logged and counted, and the next call runs."""
        try:
            fn(*args)
        except Exception:
            self.errors += 1
            if self.errors <= 3 or self.errors % 1000 == 0:
                log.exception("UI call %r failed (%d so far); the app goes on",
                              getattr(fn, "__qualname__", fn), self.errors)
