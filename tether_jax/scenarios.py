"""The paper's retrieval scenarios as data (initial state, schedule, control, options)."""

from __future__ import annotations

import math
from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .control import fig2_gains
from .options import ModelOptions
from .schedules import Exponential
from .system import Control

DEG = math.pi / 180.0

# Fig. 2 initial generalized displacements (notes sec. 5): alpha - pi = 15 deg,
# gamma = 1 deg, A1 = 0.5e-4, A2 = -0.5e-4, B1 = 0.5e-4, B2 = -0.5e-4,
# C1 = 0.47e-2, C2 = -0.19e-3; all generalized velocities zero.
FIG2_Q0 = (math.pi + 15 * DEG, 1 * DEG, 0.5e-4, -0.5e-4, 0.5e-4, -0.5e-4, 0.47e-2, -0.19e-3)


class Scenario(eqx.Module):
    """A retrieval to simulate: initial state, length schedule, thruster control, options.

    q0 holds (alpha, gamma, A1, A2, B1, B2, C1, C2) with angles in rad; qd0 their
    theta-derivatives [rad/rad or 1/rad].  Physical parameters are passed separately
    to `simulate` (`Params`)."""

    name: str = eqx.field(static=True)
    q0: Any
    qd0: Any
    schedule: Any
    control: Control
    options: ModelOptions = ModelOptions()

    def __check_init__(self):
        for field in ("q0", "qd0"):
            v = getattr(self, field)
            if not hasattr(v, "aval"):  # concrete
                a = np.asarray(v, float)
                if a.shape[-1:] != (8,):
                    raise ValueError(f"Scenario.{field} must have 8 entries, got shape {a.shape}")
                if not np.all(np.isfinite(a)):
                    raise ValueError(f"Scenario.{field} must be finite")


def fig2(options: ModelOptions | None = None, c_tilde: float = -0.36) -> Scenario:
    """Fig. 2: thrusters alone (Eqs. 13, 15, 16) from the start, exponential retrieval."""
    return Scenario(
        name="fig2",
        q0=jnp.asarray(FIG2_Q0),
        qd0=jnp.zeros(8),
        schedule=Exponential(c_tilde=c_tilde),
        control=Control(gains=fig2_gains(c_tilde)),
        options=options or ModelOptions(),
    )


SCENARIOS = {"fig2": fig2}


def get_scenario(name: str, **kwargs) -> Scenario:
    """Scenario preset by name; `ValueError` listing the known names otherwise."""
    try:
        factory = SCENARIOS[name]
    except KeyError:
        known = ", ".join(sorted(SCENARIOS))
        raise ValueError(f"unknown scenario {name!r}; known scenarios: {known}") from None
    return factory(**kwargs)
