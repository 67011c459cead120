"""The status vocabulary: one enumeration, with a message, a short label and a plot colour
per status, used by `simulate`, the sweep rows, the sweep reports and the tuning
statistics alike."""

from __future__ import annotations

import enum


class Status(enum.IntEnum):
    """Per-trajectory outcome (an integer array inside jit; never raises).

    Attributes:
        REACHED_FINAL_LENGTH: the retrieval reached the final length.
        SLACK: an end tension reached zero (the slack criterion fired): the run stops.
        SOLVER_FAILURE: max_steps reached, step size collapsed or a non-finite state.
        INCOMPLETE: the integration reached t1 before the final length or slack.
        INVALID_INPUT: non-finite or non-physical inputs: nothing was integrated.
    """

    REACHED_FINAL_LENGTH = 0
    SLACK = 1
    SOLVER_FAILURE = 2
    INCOMPLETE = 3
    INVALID_INPUT = 4

    @property
    def key(self) -> str:
        """The lower-case name used in files and JSON ('reached_final_length', ...)."""
        return self.name.lower()

    @property
    def label(self) -> str:
        """A short label for tables and progress lines ('ok', 'slack', ...)."""
        return _LABELS[self]

    @property
    def message(self) -> str:
        """What the status means, in a sentence."""
        return _MESSAGES[self]

    @property
    def color(self) -> str:
        """The matplotlib colour of this status in the sweep reports' plots."""
        return _COLORS[self]

    @classmethod
    def from_key(cls, key: str) -> Status:
        """The status of a key.

        Args:
            key: a `Status.key` ('slack' -> Status.SLACK); case-insensitive.

        Returns:
            The `Status`.

        Raises:
            KeyError: an unknown key.
        """
        return cls[key.upper()]


_LABELS = {
    Status.REACHED_FINAL_LENGTH: "ok",
    Status.SLACK: "slack",
    Status.SOLVER_FAILURE: "failed",
    Status.INCOMPLETE: "incomplete",
    Status.INVALID_INPUT: "invalid",
}
_MESSAGES = {
    Status.REACHED_FINAL_LENGTH: "the retrieval reached the final length",
    Status.SLACK: "an end tension reached zero (the slack criterion fired): the run stops",
    Status.SOLVER_FAILURE: "the solver failed: max_steps reached, step size collapsed or a "
    "non-finite state",
    Status.INCOMPLETE: "the integration reached t1 before the final length or slack",
    Status.INVALID_INPUT: "non-finite or non-physical inputs: nothing was integrated",
}
_COLORS = {
    Status.REACHED_FINAL_LENGTH: "tab:blue",
    Status.SLACK: "tab:red",
    Status.SOLVER_FAILURE: "black",
    Status.INCOMPLETE: "tab:orange",
    Status.INVALID_INPUT: "tab:gray",
}
