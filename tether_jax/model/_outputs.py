"""What a user reads at one instant: lengths, thrusts and end tensions (SI), and the one
end-strain envelope that the running monitors, the slack event and the tuning's tension
term all use."""

from __future__ import annotations

import jax.numpy as jnp

from ._dispatch import physical_state, state_and_thrusts
from ._equations import end_strains
from ._state import C1, C2, length
from ._system import System


def strain_envelope(q, swing):
    """The envelope of the end strains: the strains minus and plus the fast swing.

    Multiply by `Params.EA` for tensions [N].

    Args:
        q: generalized coordinates (8,).
        swing: the amplitude (2,) of the fast longitudinal oscillation at the shuttle and
            subsatellite ends (zero in the full model, whose strains include it).

    Returns:
        (low, high), each (2,): the strain at the shuttle and subsatellite ends minus and
        plus `swing` (nondimensional).
    """
    eps = jnp.stack(end_strains(q))
    return eps - swing, eps + swing


def end_strain_envelope(sys: System, theta, y):
    """`strain_envelope` at a state of either longitudinal model.

    Args:
        sys: the `System`.
        theta: true anomaly [rad].
        y: the state.

    Returns:
        (low, high), each (2,), as `strain_envelope`.
    """
    q, _, _, swing = physical_state(sys, theta, y)
    return strain_envelope(q, swing)


def slack_measure(sys: System, theta, y):
    """A measure that is > 0 while the tether is taut; the slack event fires at its zero.

    `ModelOptions.slack_criterion` chooses it: "end_strain" (the lower envelope of both
    end strains, bowing included), "c1" (C1 minus the shuttle-end swing: the paper's "C1
    becomes zero") or "linear" (min of the linear end strains C1 and C1 + 3 C2, minus the
    swing).

    Args:
        sys: the `System`.
        theta: true anomaly [rad].
        y: the state.

    Returns:
        The slack measure (a strain, nondimensional).
    """
    criterion = sys.options.slack_criterion
    q, _, _, swing = physical_state(sys, theta, y)
    if criterion == "end_strain":
        return jnp.min(strain_envelope(q, swing)[0])
    if criterion == "c1":
        return q[C1] - swing[0]
    return jnp.minimum(q[C1] - swing[0], q[C1] + 3.0 * q[C2] - swing[1])


def outputs_and_q(sys: System, theta, y):
    """The user-facing quantities and the coordinates, from one evaluation.

    Args:
        sys: the `System`.
        theta: true anomaly [rad].
        y: the state.

    Returns:
        (outputs, q): outputs a dict of scalars (SI) — L [m], the end tensions and their
        swings [N], the thrusts [N] — with the instantaneous tensions (full model) or the
        slow, mean ones (quasi-static model); q the coordinates (8,).
    """
    p = sys.params
    q, qd, eta, swing, T = state_and_thrusts(sys, theta, y)
    eps0, eps1 = end_strains(q)
    out = {
        "L": length(p, eta),
        "tension_shuttle": p.EA * eps0,
        "tension_subsatellite": p.EA * eps1,
        "tension_swing_shuttle": p.EA * swing[0],
        "tension_swing_subsatellite": p.EA * swing[1],
        "T_alpha": T[0],
        "T_gamma": T[1],
        "T_c": T[2],
    }
    return out, q


def outputs(sys: System, theta, y):
    """The user-facing quantities of `outputs_and_q` alone.

    Args:
        sys: the `System`.
        theta: true anomaly [rad].
        y: the state.

    Returns:
        The dict of scalars (SI) of `outputs_and_q`.
    """
    return outputs_and_q(sys, theta, y)[0]
