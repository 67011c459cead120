"""Argument types and helpers shared by the command-line verbs (one copy each)."""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path

import jax


class CLIError(Exception):
    """A user error: printed as one line, exit code 2."""


def finite_float(text: str) -> float:
    """The argparse type of a finite number.

    Args:
        text: the argument.

    Returns:
        Its value.

    Raises:
        argparse.ArgumentTypeError: not a number, or not finite.
    """
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"not a finite number: {text!r}")
    return v


def positive_float(text: str) -> float:
    """The argparse type of a finite number > 0.

    Args:
        text: the argument.

    Returns:
        Its value.

    Raises:
        argparse.ArgumentTypeError: not a finite number, or <= 0.
    """
    v = finite_float(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return v


def positive_int(text: str) -> int:
    """The argparse type of an integer > 0.

    Args:
        text: the argument.

    Returns:
        Its value.

    Raises:
        argparse.ArgumentTypeError: not an integer, or <= 0.
    """
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return v


class Parser(argparse.ArgumentParser):
    """An `argparse.ArgumentParser` whose errors are `CLIError`s (one line, exit code 2,
    no usage dump)."""

    def error(self, message):  # one line, exit 2, no usage dump
        """Raise the parse error as a `CLIError`.

        Args:
            message: argparse's message.

        Raises:
            CLIError: always.
        """
        raise CLIError(message)


def nonneg_int(text: str) -> int:
    """The argparse type of an integer >= 0.

    Args:
        text: the argument.

    Returns:
        Its value.

    Raises:
        argparse.ArgumentTypeError: not an integer, or < 0.
    """
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return v


def optional_positive(text: str) -> float | None:
    """The argparse type of a finite number > 0, or "none".

    Args:
        text: the argument.

    Returns:
        None for "none" (any case), else its value.

    Raises:
        argparse.ArgumentTypeError: not "none" and not a finite number > 0.
    """
    return None if text.lower() == "none" else positive_float(text)


# the smallest share of a chunk worth a device of its own: even 8 rows per device beat
# one device of 16 (Fig. 4, chunk 16: measured in docs/sweeps.md, "Execution", with
# benchmarks/sweep_devices.py); below 4 the per-operation overhead dominates
MIN_ROWS_PER_DEVICE = 4


def usable_cpus() -> int:
    """The cores this process may run on.

    Returns:
        The size of its affinity mask (not the machine's count; `os.cpu_count()` where
        there is no affinity mask), at least 1.
    """
    if hasattr(os, "sched_getaffinity"):
        return max(len(os.sched_getaffinity(0)), 1)
    return os.cpu_count() or 1


def default_cpu_devices(chunk: int | None) -> int | None:
    """The CPU device count when `--cpu-devices` is not given.

    Args:
        chunk: the chunk size (None: no limit from the chunk).

    Returns:
        One per usable core (`usable_cpus`), at most one per `MIN_ROWS_PER_DEVICE` rows of
        the chunk (at least 1); None (leave JAX's choice) when XLA_FLAGS already sets a
        count or JAX_PLATFORMS names another platform than cpu first (an accelerator
        found without JAX_PLATFORMS is not detected here).
    """
    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return None
    if os.environ.get("JAX_PLATFORMS", "cpu").split(",")[0] not in ("", "cpu"):
        return None
    n = usable_cpus()
    if chunk is not None:
        n = min(n, max(chunk // MIN_ROWS_PER_DEVICE, 1))
    return n


def add_cpu_devices(parser, use: str) -> None:
    """The `--cpu-devices N` option of `sweep`, `tune` and `reliability`.

    Args:
        parser: the sub-command's parser.
        use: what the devices serve and the default, for the help text.
    """
    parser.add_argument(
        "--cpu-devices",
        type=positive_int,
        default=None,
        dest="cpu_devices",
        metavar="N",
        help=f"split the CPU into N JAX devices ({use})",
    )


def set_cpu_devices(n, *, default: bool = False):
    """Split the CPU into `n` JAX devices.

    Args:
        n: the device count (None: leave it).
        default: `n` is the machine-chosen default (`default_cpu_devices`): once JAX has
            started, the count is then silently left as JAX has it.

    Raises:
        ValueError: JAX has already started and `default` is False.
    """
    if n is None:
        return
    if default and jax.config.jax_num_cpu_devices == n:
        return

    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:
        if default:
            return
        raise ValueError(
            "--cpu-devices must be given before JAX starts; set "
            "XLA_FLAGS=--xla_force_host_platform_device_count=N "
            "instead"
        ) from None


def read_values(path, option: str) -> dict[str, float]:
    """{field: value} from a JSON file: a flat table, or the "tuned" (or "best") table of
    a `tune`/`tune-report` output.

    Args:
        path: the JSON file.
        option: the option that named it (for the messages).

    Returns:
        The field values (SI).

    Raises:
        CLIError: unreadable, or not a table of numbers.
    """
    try:
        d = json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        raise CLIError(f"{option} {path}: cannot read JSON: {e}") from None
    for key in ("tuned", "best"):
        if isinstance(d, dict) and isinstance(d.get(key), dict):
            d = d[key]
            break
    if not isinstance(d, dict) or not all(
        isinstance(v, int | float) and not isinstance(v, bool) for v in d.values()
    ):
        raise CLIError(
            f"{option} {path}: expected a table {{field: number}} (or one under 'tuned')"
        )
    return {str(k): float(v) for k, v in d.items()}


def check_result_files(paths, fmt: str, what: str) -> list:
    """The input files of a `*-report` command, each checked to be a JSON file of the
    expected "format".

    Args:
        paths: the file names given.
        fmt: the expected value of the file's "format" key.
        what: what such a file is, for the message (e.g. "optimal-thrust study").

    Returns:
        The paths as `Path`s.

    Raises:
        CLIError: a missing file, one that is not JSON, or one of another format.
    """
    out = []
    for p in map(Path, paths):
        if not p.is_file():
            raise CLIError(f"{p}: no such {what} file")
        try:
            data = json.loads(p.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise CLIError(f"{p}: not JSON (expected a tether-jax {what})") from None
        if not isinstance(data, dict) or data.get("format") != fmt:
            raise CLIError(f"{p}: not a tether-jax {what}")
        out.append(p)
    return out
