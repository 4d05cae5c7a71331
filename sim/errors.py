"""The one exception type of the simulator package."""


class SimError(ValueError):
    """Bad input to the simulator: the message says what was wrong and what is allowed."""
