"""What a tab of the page may use of the page: the small interface the tabs are written against.

The tabs (:mod:`app.ui_demos`, :mod:`app.ui_policy`, :mod:`app.ui_guide`, :mod:`app.ui_replay`)
get a :class:`TabHost` instead of the whole ``AppUI``: the app state and the live arm, one way to
notify, one guard for callbacks, and the two things a tab asks of the Teleop panel (hold the end
of a sequence on the sliders, show a target). ``AppUI`` is the one implementation; the tabs never
import :mod:`app.ui`, so the modules form no import circle.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:
    from app.live import LiveSim
    from app.state import AppState

Callback = Callable[[Any], None]
"""A viser event callback (the event has ``client`` and ``client_id``)."""


class TabHost(Protocol):
    """The page as a tab sees it."""

    state: AppState
    sim: LiveSim

    def notify(self, event: Any, title: str, body: str, color: Any = None, seconds: float = 6.0) -> None:
        """A notification to the event's browser (all browsers when ``event`` is None)."""

    def guarded(self, fn: Callback) -> Callback:
        """``fn`` run only for the holder of the controls; a refusal becomes a red notification."""

    def hold_sequence_end(self) -> None:
        """Keep the arm under the sequence's last forces, and show them on the sliders."""

    def show_target(self, target: tuple[float, float]) -> None:
        """Show ``target`` [m] in the Teleop panel's target boxes."""

    def cancel_job(self, event: Any) -> None:
        """Cancel the background job that is running, if any."""
