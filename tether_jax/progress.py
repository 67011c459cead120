"""Progress of long runs, reported from the host between compiled calls (never from inside
a compiled program: a host callback would keep JAX from caching the program).

A retrieval reports its progress as the share of the retrieval done, measured in
ln(L_initial / L): the exponential schedules reel in at a constant rate in that measure,
so the share grows evenly with simulated time, and the bar shows the length itself
beside it.  On a terminal this is one `tqdm` bar per retrieval (or per sweep); when the
stream is not a terminal (a log file, CI) it is a few plain lines instead: at 25, 50 and
75 % and at the end.
"""

from __future__ import annotations

import math
import sys
import time

MARKS = (25, 50, 75)  # percent at which a plain-line report prints a line


def format_length(L_m: float) -> str:
    """A length for people: '12.3 km' above 10 km... '250 m' below 1 km.

    Args:
        L_m: the length [m].

    Returns:
        The text ('n/a' for a non-finite length).
    """
    if not math.isfinite(L_m):
        return "n/a"
    if L_m >= 10e3:
        return f"{L_m / 1e3:.1f} km"
    if L_m >= 1e3:
        return f"{L_m / 1e3:.2f} km"
    return f"{L_m:.0f} m"


def _is_tty(stream) -> bool:
    isatty = getattr(stream, "isatty", None)
    try:
        return bool(isatty()) if isatty is not None else False
    except (ValueError, OSError):  # a closed stream
        return False


class RetrievalProgress:
    """Progress of one retrieval from L_initial to L_final [m].

    Args:
        label: what runs (e.g. the scenario name).
        L_initial: the retrieval's first length [m].
        L_final: the retrieval's last length [m].
        enabled: False makes every method a no-op.
        stream: where to write (default: standard error).
        tty: force the terminal (True) or plain-line (False) form; default: ask the
            stream.
    """

    def __init__(
        self,
        label: str,
        L_initial: float,
        L_final: float,
        *,
        enabled: bool = True,
        stream=None,
        tty: bool | None = None,
    ):
        self.label = label
        self.enabled = enabled
        self.stream = sys.stderr if stream is None else stream
        self.tty = _is_tty(self.stream) if tty is None else tty
        self.L_initial, self.L_final = float(L_initial), float(L_final)
        self._span = math.log(self.L_initial / self.L_final)
        self._t0 = time.perf_counter()
        self._marks = list(MARKS)
        self._last = (self.L_initial, 0.0, 0)
        self._bar = None
        if enabled and self.tty:
            from tqdm import tqdm

            self._bar = tqdm(
                total=100.0,
                file=self.stream,
                desc=label,
                leave=True,
                bar_format="{desc}: {percentage:3.0f}%|{bar}| {postfix} [{elapsed}<{remaining}]",
            )
            self._bar.set_postfix_str("compiling or loading the program", refresh=True)

    def percent(self, L_m: float) -> float:
        """Share of the retrieval done at a length, measured in ln(L_initial / L).

        Args:
            L_m: the length [m].

        Returns:
            The share [%], clipped to [0, 100] (0 for a non-finite or non-positive L).
        """
        if not (math.isfinite(L_m) and L_m > 0):
            return 0.0
        return 100.0 * min(max(math.log(self.L_initial / L_m) / self._span, 0.0), 1.0)

    def _describe(self, L_m: float, t_s: float, steps: int) -> str:
        elapsed = time.perf_counter() - self._t0
        rate = f", {steps / elapsed:,.0f} steps/s" if elapsed > 0 else ""
        return f"L {format_length(L_m)}, t {t_s / 3600:.2f} h simulated, {steps:,} steps{rate}"

    def update(self, L_m: float, t_s: float, steps: int) -> None:
        """Report the state reached.

        Args:
            L_m: length [m].
            t_s: simulated time [s].
            steps: solver steps so far.
        """
        if not self.enabled:
            return
        self._last = (L_m, t_s, steps)
        pct = self.percent(L_m)
        if self._bar is not None:
            self._bar.n = round(pct, 1)
            self._bar.set_postfix_str(self._describe(L_m, t_s, steps), refresh=True)
            return
        crossed = []  # one line for the highest mark crossed (a segment may cross two)
        while self._marks and pct >= self._marks[0]:
            crossed.append(self._marks.pop(0))
        if crossed:
            self._line(f"{crossed[-1]} % ({self._describe(L_m, t_s, steps)})")

    def close(self, outcome: str | None = None) -> None:
        """End the report.

        Args:
            outcome: goes on the last line (e.g. the status name).
        """
        if not self.enabled:
            return
        L_m, t_s, steps = self._last
        end = f"{outcome}: " if outcome else ""
        if self._bar is not None:
            self._bar.set_postfix_str(f"{end}{self._describe(L_m, t_s, steps)}", refresh=True)
            self._bar.close()
            self._bar = None
            return
        elapsed = time.perf_counter() - self._t0
        self._line(f"{end}{self._describe(L_m, t_s, steps)}, {elapsed:.1f} s")

    def _line(self, text: str) -> None:
        print(f"{self.label}: {text}", file=self.stream, flush=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self._bar is not None:
            self._bar.close()
            self._bar = None


class CountProgress:
    """Progress over a count (e.g. the samples of a sweep).

    A `tqdm` bar on a terminal, else a plain line at each 10 % and at the end.

    Args:
        label: what runs.
        total: the count to reach.
        initial: already done.
        unit: the counted thing ('sample').
        enabled: as `RetrievalProgress`.
        stream: as `RetrievalProgress`.
        tty: as `RetrievalProgress`.
    """

    def __init__(
        self,
        label: str,
        total: int,
        initial: int = 0,
        *,
        unit: str = "sample",
        enabled: bool = True,
        stream=None,
        tty: bool | None = None,
    ):
        self.label, self.total, self.n, self.unit = label, int(total), int(initial), unit
        self.enabled = enabled
        self.stream = sys.stderr if stream is None else stream
        self.tty = _is_tty(self.stream) if tty is None else tty
        self._t0 = time.perf_counter()
        self._next = self._next_mark(self.n)
        self._note = ""
        self._bar = None
        if enabled and self.tty:
            from tqdm import tqdm

            self._bar = tqdm(
                total=self.total,
                initial=self.n,
                file=self.stream,
                desc=label,
                unit=unit,
                dynamic_ncols=True,
                smoothing=0.3,
            )

    def _next_mark(self, n: int) -> int:
        step = max(self.total // 10, 1)
        return (n // step + 1) * step

    def note(self, text: str) -> None:
        """Show a short status beside the count.

        Args:
            text: e.g. 'compiling', the status counts.
        """
        self._note = text
        if self._bar is not None:
            self._bar.set_postfix_str(text, refresh=True)

    def update(self, k: int) -> None:
        """Count more done.

        Args:
            k: how many more.
        """
        if not self.enabled:
            return
        self.n += int(k)
        if self._bar is not None:
            self._bar.update(k)
            return
        if self.n >= self._next and self.n < self.total:
            self._line()
            self._next = self._next_mark(self.n)

    def close(self) -> None:
        """End the report (the bar closed, or the last plain line printed)."""
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        else:
            self._line()

    def _line(self) -> None:
        elapsed = time.perf_counter() - self._t0
        note = f"; {self._note}" if self._note else ""
        print(
            f"{self.label}: {self.n:,}/{self.total:,} {self.unit}s ({elapsed:.1f} s{note})",
            file=self.stream,
            flush=True,
        )


def iteration_reporter(progress, format_entry):
    """What an optimization loop calls with each iteration's entry (a dict).

    Args:
        progress: True (one line per iteration to standard error), False (nothing), or a
            callable given each entry.
        format_entry: entry -> the line (True only).

    Returns:
        The callable.
    """
    if callable(progress):
        return progress
    if not progress:
        return lambda e: None
    return lambda e: print(format_entry(e), file=sys.stderr, flush=True)
