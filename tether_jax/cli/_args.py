"""Argument types and helpers shared by the command-line verbs (one copy each)."""

from __future__ import annotations

import argparse
import math

import jax


class CLIError(Exception):
    """A user error: printed as one line, exit code 2."""


def finite_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"not a finite number: {text!r}")
    return v


def positive_float(text: str) -> float:
    v = finite_float(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return v


def positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text!r}")
    return v


class Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, no usage dump
        raise CLIError(message)


def nonneg_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return v


def optional_positive(text: str) -> float | None:
    return None if text.lower() == "none" else positive_float(text)


def set_cpu_devices(n):
    """Split the CPU into `n` JAX devices (None: leave it); `ValueError` once JAX started."""
    if n is None:
        return

    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:
        raise ValueError(
            "--cpu-devices must be given before JAX starts; set "
            "XLA_FLAGS=--xla_force_host_platform_device_count=N "
            "instead"
        ) from None
