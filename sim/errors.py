"""The project's one error family: bad input or a refused request, said in one line.

Every layer raises a subclass of :class:`SpiroflowError` for input it refuses (a target outside
R_val, a damaged dataset, a checkpoint of another simulator, a job that is already running). The
CLI catches the base once (one stderr line, exit code 2), the API has one handler (a 4xx with the
message as its JSON ``detail`` and the error's ``status``), the page turns it into a notification.
It lives in ``sim`` because that package imports nothing of the project's, so every layer can.
"""

from __future__ import annotations


class SpiroflowError(ValueError):
    """Bad input or a refused request: the message says what was wrong and what is allowed.

    Attributes:
        status: The HTTP status the API answers with (422 unless the subclass or the raiser says otherwise:
            404 for something unknown, 409 for a conflict with the app's state, 413 for a too large upload).
    """

    status: int = 422

    def __init__(self, message: str = "", status: int | None = None) -> None:
        super().__init__(message)
        if status is not None:
            self.status = int(status)

    @property
    def detail(self) -> str:
        """The message, as the API's JSON ``detail`` and the page's notification say it."""
        return str(self)


class SimError(SpiroflowError):
    """Bad input to the simulator."""


class UsageError(SpiroflowError):
    """A bad combination of command-line arguments (argparse catches single bad values itself)."""
