"""The paper's retrieval scenarios as data (initial state, schedule, control, options)."""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._control import Control, eq18_gains, fig2_gains, fig4_gains
from ._options import ModelOptions
from ._validate import is_concrete
from .schedules import AbstractSchedule, Exponential, LengthRateLaw, Mixed

DEG = math.pi / 180.0

# Fig. 2 initial generalized displacements (notes sec. 5): alpha - pi = 15 deg,
# gamma = 1 deg, A1 = 0.5e-4, A2 = -0.5e-4, B1 = 0.5e-4, B2 = -0.5e-4,
# C1 = 0.47e-2, C2 = -0.19e-3; all generalized velocities zero.
FIG2_Q0 = (math.pi + 15 * DEG, 1 * DEG, 0.5e-4, -0.5e-4, 0.5e-4, -0.5e-4, 0.47e-2, -0.19e-3)


class Scenario(eqx.Module):
    """A retrieval to simulate: initial state, length schedule, thruster control, options.

    Physical parameters are passed separately to `simulate` (`Params`).

    Attributes:
        name: the scenario's name (static).
        q0: (8,) initial (alpha, gamma, A1, A2, B1, B2, C1, C2), angles in rad [rad and -].
        qd0: (8,) their theta-derivatives [rad/rad or 1/rad].
        schedule: the length schedule (`AbstractSchedule`).
        control: the thruster `Control`.
        options: the `ModelOptions` (default: the corrected model).

    Raises:
        ValueError: a concrete q0 or qd0 does not have 8 entries in its last axis, or is
            not finite.
    """

    name: str = eqx.field(static=True)
    q0: jax.Array  # (8,) [rad and -]
    qd0: jax.Array  # (8,) d/dtheta
    schedule: AbstractSchedule
    control: Control
    options: ModelOptions = ModelOptions()

    def __check_init__(self):
        for field in ("q0", "qd0"):
            v = getattr(self, field)
            if is_concrete(v):
                a = np.asarray(v, float)
                if a.shape[-1:] != (8,):
                    raise ValueError(f"Scenario.{field} must have 8 entries, got shape {a.shape}")
                if not np.all(np.isfinite(a)):
                    raise ValueError(f"Scenario.{field} must be finite")


def fig2(options: ModelOptions | None = None, c_tilde: float = -0.36) -> Scenario:
    """Fig. 2: thrusters alone (Eqs. 13, 15, 16) from the start, exponential retrieval.

    Args:
        options: `ModelOptions` (default: the corrected model).
        c_tilde: c~ of the exponential schedule (eta' = c~).

    Returns:
        The `Scenario` "fig2".
    """
    return Scenario(
        name="fig2",
        q0=jnp.asarray(FIG2_Q0),
        qd0=jnp.zeros(8),
        schedule=Exponential(c_tilde=c_tilde),
        control=Control(gains=fig2_gains()),
        options=options or ModelOptions(),
    )


# Mixed-strategy section: "The initial conditions are also identical except that
# C2 = -0.25e-3" (the fixed-length equilibrium, docs/model.md).
MIXED_Q0 = FIG2_Q0[:7] + (-0.25e-3,)


def _mixed(name, gains, options, c_tilde, L1, L2):
    schedule = Mixed(
        law=LengthRateLaw(c_tilde=c_tilde, K_B1=5e3 / c_tilde, B1_initial=MIXED_Q0[4]),
        L1=L1,
        L2=L2,
    )
    return Scenario(
        name=name,
        q0=jnp.asarray(MIXED_Q0),
        qd0=jnp.zeros(8),
        schedule=schedule,
        control=Control(gains=gains, L_on=L1),  # thrusters only below L1
        options=options or ModelOptions(),
    )


def fig3(
    options: ModelOptions | None = None, c_tilde: float = -0.36, L1: float = 20e3, L2: float = 10e3
) -> Scenario:
    """Fig. 3: mixed strategy, Eq. 17 above L1, then thrusters with Eq. 18.

    No transverse-vibration feedback.  The paper stops "when L is about 6 km, C1 becomes
    zero": by default this scenario uses that criterion (slack_criterion="c1");
    docs/reproduction.md also reports the end-strain criterion.

    Args:
        options: `ModelOptions` (default: the corrected model with slack_criterion="c1").
        c_tilde: c~ of the Eq. 17 law.
        L1: length [m] below which the thrusters fire (and Eq. 17 stops).
        L2: length [m] below which the retrieval is uniform.

    Returns:
        The `Scenario` "fig3".
    """
    options = options or ModelOptions(slack_criterion="c1")
    return _mixed("fig3", eq18_gains(), options, c_tilde, L1, L2)


def fig4(
    options: ModelOptions | None = None, c_tilde: float = -0.36, L1: float = 20e3, L2: float = 10e3
) -> Scenario:
    """Fig. 4: mixed strategy with Eqs. 13/15/16 below L1 (transverse feedback).

    Eq. 17 above L1, uniform retrieval below L2.

    Args:
        options: `ModelOptions` (default: the corrected model).
        c_tilde: c~ of the Eq. 17 law.
        L1: length [m] below which the thrusters fire (and Eq. 17 stops).
        L2: length [m] below which the retrieval is uniform.

    Returns:
        The `Scenario` "fig4".
    """
    return _mixed("fig4", fig4_gains(), options, c_tilde, L1, L2)


def fig2_eq18(options: ModelOptions | None = None, c_tilde: float = -0.36) -> Scenario:
    """Thrusters alone with Eq. 18 from the start.

    The paper, after Fig. 3: 'the rotations will be stable ... no vibration measurement is
    then needed'.  Fig. 2's initial state and exponential retrieval.

    Args:
        options: `ModelOptions` (default: the corrected model).
        c_tilde: c~ of the exponential schedule.

    Returns:
        The `Scenario` "fig2-eq18".
    """
    sc = fig2(options, c_tilde)
    return Scenario(
        name="fig2-eq18",
        q0=sc.q0,
        qd0=sc.qd0,
        schedule=sc.schedule,
        control=Control(gains=eq18_gains()),
        options=sc.options,
    )


SCENARIOS = {"fig2": fig2, "fig3": fig3, "fig4": fig4, "fig2-eq18": fig2_eq18}


def get_scenario(name: str, **kwargs) -> Scenario:
    """A scenario preset by name.

    Args:
        name: one of `SCENARIOS` ("fig2", "fig3", "fig4", "fig2-eq18").
        **kwargs: passed to the preset's factory (options, c_tilde, L1, L2).

    Returns:
        The `Scenario`.

    Raises:
        ValueError: an unknown name (listing the known names).
    """
    try:
        factory = SCENARIOS[name]
    except KeyError:
        known = ", ".join(sorted(SCENARIOS))
        raise ValueError(f"unknown scenario {name!r}; known scenarios: {known}") from None
    return factory(**kwargs)
