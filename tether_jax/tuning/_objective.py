"""The objective of gain tuning (per retrieval, SI; module docstring of
`tether_jax.tuning`): weights, smoothing scales, and the weighted terms."""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ..model import is_concrete

_Z_MAX = 30.0  # soft cap of (floor - tension) / tau inside exp (keeps the integral finite)


class LossWeights(eqx.Module):
    """Weights of the objective's terms (SI).

    impulse and tension must be > 0, the others >= 0 (the module docstring of
    `tether_jax.tuning` describes each term); `Objective` checks them.

    Attributes:
        impulse: [1/(N s)].
        tension: [1/N].
        rotation: [1/rad^2].
        vibration: [-].
        time: [1/s].
        incomplete: [-] (per unit of ln(L_end / L_final)).
    """

    impulse: float = 1e-4
    tension: float = 10.0
    rotation: float = 10.0
    vibration: float = 1e6
    time: float = 1e-5
    incomplete: float = 10.0


_REQUIRED_POSITIVE = ("impulse", "tension")


class Objective(eqx.Module):
    """The differentiable loss of one retrieval: weights and smoothing scales (SI).

    Attributes:
        weights: the `LossWeights`.
        tension_floor: the floor [N] the end tensions should stay above.
        tension_temperature: tau [N], width of the soft minimum and of the hinge.
        tension_window: W [rad of orbit], the duration below the floor that counts as
            "one sample" of the soft minimum.
        impulse_smoothing: delta [N]: |T| is replaced by sqrt(T^2 + delta^2) - delta.

    Raises:
        ValueError: a weight or scale out of range (`validate_objective`).
    """

    weights: LossWeights = LossWeights()
    tension_floor: float = 0.2
    tension_temperature: float = 0.02
    tension_window: float = 1e-3
    impulse_smoothing: float = 1e-3

    def __check_init__(self):
        validate_objective(self)


def validate_objective(obj: Objective) -> None:
    """Check the weights and scales of an objective (concrete values only).

    Every weight finite and >= 0 (impulse and tension > 0), the temperature, window and
    smoothing > 0, the floor finite.

    Args:
        obj: the `Objective`.

    Raises:
        ValueError: naming the first weight or scale out of range.
    """
    w = obj.weights
    for name in dataclasses.fields(w):
        v = getattr(w, name.name)
        if not is_concrete(v):
            continue
        a = float(np.asarray(v))
        if not math.isfinite(a):
            raise ValueError(f"LossWeights.{name.name} must be finite, got {v!r}")
        if name.name in _REQUIRED_POSITIVE and not a > 0:
            raise ValueError(f"LossWeights.{name.name} must be > 0, got {v!r}")
        if not a >= 0:
            raise ValueError(f"LossWeights.{name.name} must be >= 0, got {v!r}")
    for name in ("tension_temperature", "tension_window", "impulse_smoothing"):
        v = getattr(obj, name)
        if is_concrete(v) and not float(np.asarray(v)) > 0:
            raise ValueError(f"Objective.{name} must be > 0, got {v!r}")
    v = obj.tension_floor
    if is_concrete(v) and not math.isfinite(float(np.asarray(v))):
        raise ValueError(f"Objective.tension_floor must be finite, got {v!r}")


TERMS = ("impulse", "tension", "rotation", "vibration", "time", "incomplete")


def loss_terms(m: dict, objective: Objective) -> dict:
    """The weighted terms of J (and "total") from `solve_case`'s output.

    Args:
        m: the dict that `solve_case` returns.
        objective: the `Objective`.

    Returns:
        {term: value} for each of `TERMS` and "total" (their sum), dimensionless.
    """
    w = objective.weights
    q, qd = m["final_q"], m["final_qd"]
    tau = objective.tension_temperature
    rot = (q[0] - jnp.pi) ** 2 + q[1] ** 2 + qd[0] ** 2 + qd[1] ** 2
    vib = q[2] ** 2 + q[3] ** 2 + q[4] ** 2 + q[5] ** 2
    terms = {
        "impulse": w.impulse * m["impulse_Ns"],
        "tension": w.tension
        * tau
        * jnp.log1p(m["tension_integral_rad"] / objective.tension_window),
        "rotation": w.rotation * rot,
        "vibration": w.vibration * vib,
        "time": w.time * m["time_s"],
        "incomplete": w.incomplete * jnp.maximum(m["s_final"] - m["s_end"], 0.0),
    }
    terms["total"] = sum(terms[k] for k in TERMS)
    return terms


def soft_min_tension(m: dict, objective: Objective):
    """The log-sum-exp soft minimum of both end tensions over the run.

    Args:
        m: the dict that `solve_case` returns.
        objective: the `Objective`.

    Returns:
        T_soft [N].
    """
    tau = objective.tension_temperature
    return objective.tension_floor - tau * jnp.log(
        m["tension_integral_rad"] / objective.tension_window
    )
