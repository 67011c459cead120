"""Gradient-based tuning of the thruster gains (and, optionally, schedule parameters).

Objective (per retrieval, all SI; `Objective`, `LossWeights`):

    J = w_I  * sum_i int (sqrt(T_i^2 + delta^2) - delta) dt          [N s]   impulse
      + w_T  * tau * log(1 + int (e^{z_0} + e^{z_1}) dtheta / W)     [N]     tension
      + w_R  * ((alpha - pi)^2 + gamma^2 + alpha'^2 + gamma'^2)_end  [rad^2] rotations
      + w_V  * (A1^2 + A2^2 + B1^2 + B2^2)_end                       [-]     vibrations
      + w_t  * t_end                                                 [s]     time
      + w_L  * ln(L_end / L_final)                                   [-]     incomplete

with z_j = (T_floor - tension_j) / tau (softly capped at 30) at the shuttle (j = 0) and
subsatellite (j = 1) ends.  The tension term is tau softplus((T_floor - T_soft) / tau) of the
log-sum-exp soft minimum T_soft = T_floor - tau log(int (e^{z_0} + e^{z_1}) dtheta / W)
of both end tensions over the whole run: zero while the tension stays a few tau above
the floor, and about (T_floor - min tension) + tau log(duration below / W) once it dips
under it.  The last term (zero for a completed retrieval) keeps a run that stops early
(slack event) from looking cheap.

Differentiable solve (`GradConfig`, `solve_case`): the state of `system.vector_field` is
integrated in s = -eta = ln(L_initial / L) instead of the true anomaly theta (theta
becomes a state; d/ds = -(1/eta') d/dtheta; eta' < 0 throughout a retrieval), with four
integrand states appended: the smooth impulse of each thruster and the tension integral
(all under the step-size control).  The acceleration solve of A1-A8 is differentiated by
the implicit function theorem (`dynamics.implicit_solution`, inside
`system.vector_field`).
The terminal condition L = L_final is then the fixed end point s = ln(L_i / L_f): no
terminal event, its sensitivity is exact, and every diffrax adjoint applies.  The slack
event (`GradConfig.slack_event`) is a diffrax `Event` whose root is found by Newton's
method and differentiated by the implicit function theorem.  Saturation and the L_on
switch are made smooth (`ThrustLimit(sharpness=...)`, `Control(gate_width=...)`).

Tuning (`tune`): optax Adam (or SGD) with a warm-up cosine schedule and gradient clipping
on normalized coordinates x (value = initial + scale * x); after every step the gains are
projected back into the paper's stability region (`StabilityRegion`), the schedule
parameters into their boxes.  The loss is the mean (or the CVaR of the worst fraction)
over a batch of dispersed cases drawn from a sweep spec.  Each iteration is checkpointed
to JSON (values, optimizer state, history) and `tune(..., resume=True)` continues from it.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .control import _GAIN_NAMES, ThrustLimit
from .dynamics import end_strains
from .monitor import resolve_root_finder_tols
from .params import K_CONST, Params, _is_concrete, orbit_at
from .scenarios import Scenario
from .simulation import slack_measure
from .store import write_json
from .system import (
    ETA,
    IMPULSE,
    N_STATE,
    TIME,
    System,
    initial_state,
    physical_state,
    vector_field,
    vector_field_and_thrusts,
)

# ---- the objective -------------------------------------------------------------------

_Z_MAX = 30.0  # soft cap of (floor - tension) / tau inside exp (keeps the integral finite)


class LossWeights(eqx.Module):
    """Weights of the objective's terms (SI).  impulse and tension must be > 0, the
    others >= 0 (see the module docstring for each term).

    impulse [1/(N s)], tension [1/N], rotation [1/rad^2], vibration [-], time [1/s],
    incomplete [-] (per unit of ln(L_end / L_final))."""

    impulse: float = 1e-4
    tension: float = 10.0
    rotation: float = 10.0
    vibration: float = 1e6
    time: float = 1e-5
    incomplete: float = 10.0


_REQUIRED_POSITIVE = ("impulse", "tension")


class Objective(eqx.Module):
    """The differentiable loss of one retrieval: weights and smoothing scales (SI).

    tension_floor [N]: the floor the end tensions should stay above.
    tension_temperature tau [N]: width of the soft minimum and of the hinge.
    tension_window W [rad of orbit]: the duration below the floor that counts as "one
        sample" of the soft minimum.
    impulse_smoothing delta [N]: |T| is replaced by sqrt(T^2 + delta^2) - delta."""

    weights: LossWeights = LossWeights()
    tension_floor: float = 0.2
    tension_temperature: float = 0.02
    tension_window: float = 1e-3
    impulse_smoothing: float = 1e-3

    def __check_init__(self):
        validate_objective(self)


def validate_objective(obj: Objective) -> None:
    """`ValueError` naming the first weight or scale out of range (concrete values only)."""
    w = obj.weights
    for name in dataclasses.fields(w):
        v = getattr(w, name.name)
        if not _is_concrete(v):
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
        if _is_concrete(v) and not float(np.asarray(v)) > 0:
            raise ValueError(f"Objective.{name} must be > 0, got {v!r}")
    v = obj.tension_floor
    if _is_concrete(v) and not math.isfinite(float(np.asarray(v))):
        raise ValueError(f"Objective.tension_floor must be finite, got {v!r}")


# ---- the differentiable solve ----------------------------------------------------------

ADJOINTS = ("checkpoint", "direct", "backsolve", "forward")
N_EXTRA = 5  # theta, smooth impulse (3), tension integral
THETA = N_STATE
IMP_SMOOTH = slice(N_STATE + 1, N_STATE + 4)
TENSION_INT = N_STATE + 4
_MIN_RATE = 1e-6  # |eta'| guard [1/rad]: a schedule that stalls would divide by zero


class GradConfig(eqx.Module):
    """Integrator and adjoint of the differentiable solve.

    adjoint:
        "checkpoint"  diffrax.RecursiveCheckpointAdjoint(checkpoints): backpropagation
                      through the solver with online binomial checkpointing.  Exact
                      gradient of the discrete solution; memory O(checkpoints),
                      recomputation grows as the number of steps outgrows the
                      checkpoints (None: diffrax's default ~sqrt(2 max_steps)).
        "direct"      diffrax.DirectAdjoint: backpropagation that stores every step of a
                      bounded loop (memory O(max_steps); also forward-differentiable).
        "backsolve"   diffrax.BacksolveAdjoint: continuous adjoint ODE solved backwards;
                      memory O(1) in the number of steps, gradient accurate only to the
                      tolerance; incompatible with events (slack_event must be False).
        "forward"     diffrax.ForwardMode + jax.jacfwd: one tangent per tuned parameter;
                      memory O(1) in the steps, cost grows with the number of parameters.
    clip_sharpness, gate_width: the smooth saturation (`ThrustLimit(sharpness)`, default
        20) and the smooth switch-on at L_on [m] (`Control(gate_width)`, default None)
        used while differentiating; None keeps the scenario's own (the paper's hard clip
        and step).  The switch-on needs a width only when L_on itself is tuned (directly
        or through schedule.L1): the gains do not move the time at which L crosses L_on,
        and a smoothed switch-on excites the tether less than the paper's hard one (a
        gain set tuned with a 100 m ramp went slack in held-out runs with the step).
    implicit_solve: differentiate the acceleration solve of A1-A8 by the implicit
        function theorem (`system.vector_field_and_thrusts(..., implicit=True)`, what
        `vector_field` does; full model only) instead of through the forward-mode
        assembly of the mass matrix and the elimination: same numbers, a VJP ~10x
        cheaper.  The quasi-static model always uses the implicit derivative.
    """

    solver: Any = diffrax.Dopri8()
    rtol: float = 1e-6
    atol: float = 1e-8
    max_steps: int = eqx.field(static=True, default=100_000)
    adjoint: str = eqx.field(static=True, default="checkpoint")
    checkpoints: int | None = eqx.field(static=True, default=None)
    slack_event: bool = eqx.field(static=True, default=True)
    clip_sharpness: float | None = eqx.field(static=True, default=20.0)
    gate_width: float | None = eqx.field(static=True, default=None)
    implicit_solve: bool = eqx.field(static=True, default=True)

    def __check_init__(self):
        for name in ("rtol", "atol"):
            v = getattr(self, name)
            if _is_concrete(v) and not float(np.asarray(v)) > 0:
                raise ValueError(f"GradConfig.{name} must be > 0, got {v!r}")
        if self.max_steps < 1:
            raise ValueError(f"GradConfig.max_steps must be >= 1, got {self.max_steps!r}")
        if self.adjoint not in ADJOINTS:
            raise ValueError(
                f"GradConfig.adjoint must be one of {', '.join(ADJOINTS)}, got {self.adjoint!r}"
            )
        if self.adjoint == "backsolve" and self.slack_event:
            raise ValueError(
                "GradConfig: adjoint 'backsolve' does not support events; "
                "set slack_event=False (slack is then penalized, not stopped)"
            )
        if self.checkpoints is not None and self.checkpoints < 1:
            raise ValueError(
                f"GradConfig.checkpoints must be None or >= 1, got {self.checkpoints!r}"
            )
        if self.clip_sharpness is not None and not self.clip_sharpness > 0:
            raise ValueError(
                f"GradConfig.clip_sharpness must be None or > 0, got {self.clip_sharpness!r}"
            )
        if self.gate_width is not None and not self.gate_width > 0:
            raise ValueError(
                f"GradConfig.gate_width must be None or > 0 m, got {self.gate_width!r}"
            )

    def diffrax_adjoint(self):
        if self.adjoint == "checkpoint":
            return diffrax.RecursiveCheckpointAdjoint(checkpoints=self.checkpoints)
        if self.adjoint == "direct":
            return diffrax.DirectAdjoint()
        if self.adjoint == "backsolve":
            controller = diffrax.PIDController(rtol=self.rtol, atol=self.atol)
            return diffrax.BacksolveAdjoint(stepsize_controller=controller)
        return diffrax.ForwardMode()


def smooth_scenario(
    scenario: Scenario, clip_sharpness: float | None, gate_width: float | None
) -> Scenario:
    """The scenario with a smooth saturation and L_on switch (None: keep its own)."""
    ctl = scenario.control
    limit = ctl.limit if clip_sharpness is None else ThrustLimit(sharpness=clip_sharpness)
    width = ctl.gate_width if gate_width is None else gate_width
    control = dataclasses.replace(ctl, limit=limit, gate_width=width)
    return eqx.tree_at(lambda s: s.control, scenario, control)


def _tensions(sys: System, theta, y):
    """(2,) end tensions [N] at the shuttle and subsatellite ends (the lower envelope of
    the fast-mode swing in the quasi-static model)."""
    q, _, _, swing = physical_state(sys, theta, y)
    eps0, eps1 = end_strains(q)
    return sys.params.EA * (jnp.stack([eps0, eps1]) - swing)


def _tension_rate(sys: System, theta, y, obj: Objective):
    """(e^{z0} + e^{z1}): the integrand of the tension soft minimum, per rad."""
    z = (obj.tension_floor - _tensions(sys, theta, y)) / obj.tension_temperature
    z = _Z_MAX - jax.nn.softplus(_Z_MAX - z)  # smooth min(z, 30): finite, never flat
    return jnp.sum(jnp.exp(z))


def _rates(sys: System, theta, y, obj: Objective, implicit: bool):
    """(dy/dtheta, d(smooth impulse)/dtheta (3,) [N s/rad]).  Full model: the smooth
    |T| ~ sqrt(T^2 + delta^2) - delta per thruster (`implicit`: the implicit-function
    derivative of the acceleration solve); quasi-static model: its own vector field and
    phase average of |T|."""
    if sys.options.longitudinal != "full":
        f = vector_field(theta, y, sys)
        return f, f[IMPULSE]
    f, T = vector_field_and_thrusts(theta, y, sys, implicit)
    delta = obj.impulse_smoothing
    return f, (jnp.sqrt(T**2 + delta**2) - delta) * f[TIME]  # f[TIME] = dt/dtheta


def _field(s, Y, args):
    """dY/ds with s = -eta: the physical field over -eta', plus the integrands."""
    sys, obj, implicit = args
    y, theta = Y[:N_STATE], Y[THETA]
    f, impulse_rate = _rates(sys, theta, y, obj, implicit)
    dtheta_ds = -1.0 / jnp.minimum(f[ETA], -_MIN_RATE)
    extra = jnp.concatenate(
        [
            jnp.ones((1,), f.dtype),
            impulse_rate,
            jnp.reshape(_tension_rate(sys, theta, y, obj), (1,)),
        ]
    )
    return jnp.concatenate([f, extra]) * dtheta_ds


def _slack_event():
    def slack(t, y, args, **kw):
        return slack_measure(args[0], y[THETA], y[:N_STATE])

    return diffrax.Event(cond_fn=slack, root_finder=optx.Newton(rtol=1e-10, atol=1e-12))


def solve_case(
    params: Params, scenario: Scenario, objective: Objective, config: GradConfig
) -> dict:
    """One differentiable retrieval.  Pure and jit/vmap/grad-safe.

    Returns a dict of scalars (SI): impulse_{alpha,gamma,c}_Ns (smooth), impulse_Ns (sum),
    tension_integral_rad (int (e^{z0} + e^{z1}) dtheta), s_end, s_final (ln(L_i/L) reached
    and targeted), theta_end [rad], time_s, final_q, final_qd (8,) (the physical
    coordinates), slack (bool: the slack event fired), ok (the solve succeeded),
    num_steps."""
    scenario = smooth_scenario(scenario, config.clip_sharpness, config.gate_width)
    sys = System(params, scenario.control, scenario.schedule, scenario.options)
    y0 = initial_state(scenario.q0, scenario.qd0)
    if scenario.options.longitudinal != "full":
        from .fast_mode import reduce_initial_state

        y0 = reduce_initial_state(sys, y0)
    Y0 = jnp.concatenate([y0, jnp.zeros((N_EXTRA,), y0.dtype)])
    s_final = -params.eta_final
    solver = resolve_root_finder_tols(config.solver, config.rtol, config.atol)
    adjoint = config.diffrax_adjoint()
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(_field),
        solver,
        t0=0.0,
        t1=s_final,
        dt0=None,
        y0=Y0,
        args=(sys, objective, config.implicit_solve),
        saveat=diffrax.SaveAt(t1=True),
        # error control over every state, the integrands included: the tension integrand
        # grows like e^{(floor - tension)/tau} where the tension dips, and an
        # uncontrolled step across such a rise can return a wrong (even negative) integral
        stepsize_controller=diffrax.PIDController(rtol=config.rtol, atol=config.atol),
        event=_slack_event() if config.slack_event else None,
        max_steps=config.max_steps,
        throw=False,
        adjoint=adjoint,
    )
    Y, s_end = sol.ys[-1], sol.ts[-1]
    slack = jnp.asarray(False) if sol.event_mask is None else jnp.asarray(sol.event_mask)
    imp = Y[IMP_SMOOTH]
    q_end, qd_end, _, _ = physical_state(sys, Y[THETA], Y[:N_STATE])
    return {
        "impulse_alpha_Ns": imp[0],
        "impulse_gamma_Ns": imp[1],
        "impulse_c_Ns": imp[2],
        "impulse_Ns": jnp.sum(imp),
        "tension_integral_rad": Y[TENSION_INT],
        "s_end": s_end,
        "s_final": s_final,
        "theta_end": Y[THETA],
        "time_s": Y[TIME],
        "final_q": q_end,
        "final_qd": qd_end,
        "slack": slack,
        "ok": diffrax.is_okay(sol.result) & jnp.all(jnp.isfinite(Y)),
        "num_steps": sol.stats["num_steps"],
    }


TERMS = ("impulse", "tension", "rotation", "vibration", "time", "incomplete")


def loss_terms(m: dict, objective: Objective) -> dict:
    """The weighted terms of J (and "total") from `solve_case`'s output."""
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
    """T_soft [N]: the log-sum-exp soft minimum of both end tensions over the run."""
    tau = objective.tension_temperature
    return objective.tension_floor - tau * jnp.log(
        m["tension_integral_rad"] / objective.tension_window
    )


def case_loss(params: Params, scenario: Scenario, objective: Objective, config: GradConfig):
    """(J, (terms, metrics)) of one retrieval."""
    m = solve_case(params, scenario, objective, config)
    terms = loss_terms(m, objective)
    return terms["total"], (terms, m)


# ---- what is tuned ---------------------------------------------------------------------

GAIN_TERMS = ("const", "per_nu", "per_inv_eta")
GAIN_FIELDS = tuple(f"gains.{g}.{t}" for g in _GAIN_NAMES for t in GAIN_TERMS) + (
    "gains.K_c",
    "gains.L_T",
)
# schedule parameters offered per schedule type (opt-in: `schedule=True`)
SCHEDULE_FIELDS = {
    "Exponential": ("schedule.c_tilde",),
    "Uniform": ("schedule.c_tilde",),
    "LengthRateLaw": (
        "schedule.c_tilde",
        "schedule.K_alpha",
        "schedule.K_gamma",
        "schedule.K_c_coeff",
        "schedule.K_B1",
    ),
    "Mixed": (
        "schedule.L1",
        "schedule.L2",
        "schedule.law.c_tilde",
        "schedule.law.K_alpha",
        "schedule.law.K_gamma",
        "schedule.law.K_c_coeff",
        "schedule.law.K_B1",
    ),
}
# a tuned field that moves another with it when the two are equal in the preset
TIES = {"schedule.L1": ("control.L_on",)}
_TUNABLE_ROOTS = ("gains.", "control.", "schedule.")


class Tunables(eqx.Module):
    """The tuned fields (sweep field paths, SI) and their normalized coordinates x:
    value = initial + scale * x (scale = |initial|, at least 1 for gain terms).  `ties`
    lists, per field, the fields that take the same value.  Build with `tunables`."""

    names: tuple[str, ...] = eqx.field(static=True)
    targets: tuple = eqx.field(static=True)  # sweep.Target per name
    tied: tuple = eqx.field(static=True)  # per name: tuple of tied Targets
    initial: jax.Array
    scales: jax.Array

    @property
    def size(self) -> int:
        return len(self.names)

    def values(self, x):
        return self.initial + self.scales * x

    def coordinates(self, values):
        return (jnp.asarray(values) - self.initial) / self.scales

    def apply(self, values, inputs):
        """(params, scenario) with every tuned (and tied) field set to `values` (n,)."""
        nodes, vals = [], []
        for i, (t, tied) in enumerate(zip(self.targets, self.tied, strict=True)):
            for target in (t, *tied):
                nodes.append(target)
                vals.append(values[i])
        return eqx.tree_at(
            lambda tree: tuple(n.node(tree) for n in nodes), inputs, replace=tuple(vals)
        )

    def as_dict(self, values) -> dict[str, float]:
        """{field: value} including tied fields (JSON-ready floats)."""
        v = np.asarray(values, dtype=np.float64)
        out = {}
        for i, (t, tied) in enumerate(zip(self.targets, self.tied, strict=True)):
            for target in (t, *tied):
                out[target.path] = float(v[i])
        return out


def tunables(base, fields: Sequence[str] | None = None, *, schedule: bool = False) -> Tunables:
    """Tunables over (params, scenario) `base` (e.g. `sweep.base_inputs(spec)`).

    fields: sweep field paths under gains., control. or schedule. (default: `GAIN_FIELDS`,
    the three terms of the seven gains, K_c and L_T); schedule=True adds the schedule's
    own parameters (`SCHEDULE_FIELDS`: c~, L1, L2, the Eq. 17 gains)."""
    from .sweep import resolve_field

    names = list(GAIN_FIELDS if fields is None else fields)
    if schedule:
        kind = type(base[1].schedule).__name__
        if kind not in SCHEDULE_FIELDS:
            raise ValueError(f"no schedule parameters known for a {kind} schedule")
        names += [f for f in SCHEDULE_FIELDS[kind] if f not in names]
    if not names:
        raise ValueError("tunables: no fields to tune")
    if len(set(names)) != len(names):
        raise ValueError(f"tunables: a field is listed twice in {names}")
    targets, tied, init, scales = [], [], [], []
    for name in names:
        if not name.startswith(_TUNABLE_ROOTS):
            raise ValueError(
                f"cannot tune {name!r}: tunable fields start with {', '.join(_TUNABLE_ROOTS)}"
            )
        t = resolve_field(name, base)
        v0 = float(t.get(base))
        ties = []
        for other in TIES.get(name, ()):
            o = resolve_field(other, base)
            if float(o.get(base)) == v0 and other not in names:
                ties.append(o)
        floor = 1.0 if name.startswith("gains.K") else 0.0
        scale = max(abs(v0), floor)
        if scale == 0.0:
            raise ValueError(f"cannot tune {name!r} from 0 (no scale); give it a value")
        targets.append(t)
        tied.append(tuple(ties))
        init.append(v0)
        scales.append(scale)
    return Tunables(
        tuple(names),
        tuple(targets),
        tuple(tied),
        jnp.asarray(init, dtype=jnp.float64),
        jnp.asarray(scales, dtype=jnp.float64),
    )


# ---- the paper's stability region -------------------------------------------------------

# diagonal-damping conditions (docs/model.md, `linear.closed_loop`): K > bound
STABILITY_BOUNDS = {
    "K_gamma": 2.0,
    "K_alpha": 2.0,
    "K_A1": 3.0 / K_CONST,
    "K_B1": 3.0 / K_CONST,
    "K_A2": 6.0 / K_CONST,
    "K_B2": 6.0 / K_CONST,
}


@dataclasses.dataclass(frozen=True)
class StabilityRegion:
    """The paper's gain conditions along the nominal retrieval, where the thrusters fire.

    On a grid of lengths L in [L_final, min(L_initial, L_on)] with the nominal eta'(L)
    (the schedule at the undisturbed state) and nu(L), omega_c(L): each bounded gain must
    satisfy K(nu, eta') >= (1 + margin) bound (K_gamma, K_alpha > 2, K_A1, K_B1 > 3/k,
    K_A2, K_B2 > 6/k; gains at gamma = 0) and K_c omega_c + 2 eta' >= margin omega_c
    at every grid point.  K_0 (a feed-forward bias) has no condition."""

    L: np.ndarray
    nu: np.ndarray
    eta_p: np.ndarray
    omega_c: np.ndarray
    margin: float = 1e-3

    @classmethod
    def along(
        cls, params: Params, scenario: Scenario, *, margin: float = 1e-3, n: int = 257
    ) -> StabilityRegion:
        p = jax.tree.map(lambda a: float(np.asarray(a)), params)
        L_hi = min(float(p.L_initial), float(np.asarray(scenario.control.L_on)))
        L = np.geomspace(float(p.L_final), max(L_hi, float(p.L_final)), n)
        thetadot = float(orbit_at(p, 0.0).thetadot)
        nu = np.asarray(p.rho_t) * L / p.m_s
        omega_c2 = np.asarray(p.EA) / (p.m_s * L * thetadot**2)
        eta = np.log(L / p.L_initial)

        def eta_prime(eta_i, c1s):
            q = jnp.zeros(8).at[0].set(jnp.pi).at[6].set(c1s)
            return scenario.schedule.eta_prime(p, 0.0, q, jnp.zeros(8), eta_i)

        eta_p = np.asarray(jax.vmap(eta_prime)(jnp.asarray(eta), jnp.asarray(3.0 / omega_c2)))
        return cls(L=L, nu=nu, eta_p=eta_p, omega_c=np.sqrt(omega_c2), margin=margin)

    def gain_values(self, gain) -> np.ndarray:
        """K(nu(L), eta'(L)) at gamma = 0 over the grid."""
        return np.asarray(
            jax.vmap(lambda nu, e: gain(nu, e, 0.0))(jnp.asarray(self.nu), jnp.asarray(self.eta_p))
        )

    def deficits(self, gains) -> dict[str, float]:
        """Per condition, how far the gains are below it (<= 0: satisfied): the bounded
        gains in units of K, "K_c" in units of K_c."""
        out = {}
        for name, bound in STABILITY_BOUNDS.items():
            out[name] = float(
                (1.0 + self.margin) * bound - np.min(self.gain_values(getattr(gains, name)))
            )
        need = np.max((-2.0 * self.eta_p + self.margin * self.omega_c) / self.omega_c)
        out["K_c"] = float(need - float(np.asarray(gains.K_c)))
        return out

    def violations(self, gains) -> list[str]:
        msgs = []
        for name, d in self.deficits(gains).items():
            if d > 0:
                if name == "K_c":
                    msgs.append(
                        f"K_c = {float(np.asarray(gains.K_c)):.4g} violates "
                        f"K_c omega_c + 2 eta' > 0 (needs K_c >= "
                        f"{float(np.asarray(gains.K_c)) + d:.4g})"
                    )
                else:
                    bound = STABILITY_BOUNDS[name]
                    msgs.append(
                        f"{name} falls to {(1 + self.margin) * bound - d:.4g} "
                        f"<= {bound:.4g} along the retrieval"
                    )
        return msgs


def _nominal(base):
    """(params, scenario) of the first member of a (possibly batched) numpy tree."""
    return jax.tree.map(lambda a: a[0] if isinstance(a, np.ndarray) and a.ndim else a, base)


def _boxes(name: str, p: Params, values: Mapping[str, float]) -> tuple[float, float]:
    """Bounds [lo, hi] of a non-gain tunable (SI), given the current values."""
    L_i, L_f = float(np.asarray(p.L_initial)), float(np.asarray(p.L_final))
    if name.endswith("c_tilde"):
        return -2.0, -0.05
    if name == "gains.L_T":
        return 0.0, L_i
    if name == "control.L_on":
        return L_f, 1e12
    if name == "schedule.L1":
        return values.get("schedule.L2", L_f) + 1e3, 0.95 * L_i
    if name == "schedule.L2":
        return 2.0 * L_f, values.get("schedule.L1", L_i) - 1e3
    if name.endswith(("K_alpha", "K_gamma", "K_c_coeff")) and name.startswith("schedule"):
        return 0.0, math.inf
    return -math.inf, math.inf


def project(values, tset: Tunables, base, *, margin: float = 1e-3) -> np.ndarray:
    """Values moved back into the feasible set (numpy, SI): schedule parameters and L_T
    clipped to their boxes; then every bounded gain below the stability region raised
    by its deficit through its tuned const term (or its 1/(-eta') term, or K_c itself),
    on the region along the nominal retrieval with the current schedule."""
    v = np.array(values, dtype=np.float64)
    params0, scenario0 = _nominal(base)
    current = dict(zip(tset.names, v.tolist(), strict=True))
    for i, name in enumerate(tset.names):
        if not name.startswith("gains.K"):
            lo, hi = _boxes(name, params0, current)
            v[i] = min(max(v[i], lo), hi)
            current[name] = v[i]
    params, scenario = tset.apply(jnp.asarray(v), (params0, scenario0))
    region = StabilityRegion.along(params, scenario, margin=margin)
    index = {n: i for i, n in enumerate(tset.names)}
    for gain, d in region.deficits(scenario.control.gains).items():
        if d <= 0:
            continue
        if gain == "K_c" and "gains.K_c" in index:
            v[index["gains.K_c"]] += d
        elif f"gains.{gain}.const" in index:
            v[index[f"gains.{gain}.const"]] += d
        elif f"gains.{gain}.per_inv_eta" in index:
            v[index[f"gains.{gain}.per_inv_eta"]] += d * float(np.max(-region.eta_p))
    return v


def check_stability(params: Params, scenario: Scenario, *, margin: float = 1e-3) -> None:
    """`ValueError` listing every gain condition the scenario's gains violate."""
    region = StabilityRegion.along(
        _nominal((params, scenario))[0], _nominal((params, scenario))[1], margin=margin
    )
    bad = region.violations(scenario.control.gains)
    if bad:
        raise ValueError(
            "gains outside the paper's stability region (L in "
            f"[{region.L[0]:.0f}, {region.L[-1]:.0f}] m): " + "; ".join(bad)
        )


# ---- batches of dispersed cases ---------------------------------------------------------

HOLDOUT_OFFSET = 1_000_000  # held-out sample indices start here (training: 0, 1, ...)


class CaseBatch(eqx.Module):
    """Batched (params, scenario) with a leading axis, and per tuned field the factor
    and offset of its dispersion: the value a case uses is mult * tuned + off (1, 0 for
    a field that is not dispersed; the draw, 0 for mode "scale"; 1, the draw for mode
    "offset")."""

    inputs: tuple
    mult: jax.Array
    off: jax.Array
    indices: np.ndarray  # the spec's sample indices (int64)

    @property
    def size(self) -> int:
        return int(np.shape(self.indices)[0])


def case_batch(spec, indices, tset: Tunables) -> CaseBatch:
    """The dispersed cases `indices` of a sweep spec (same draws as `tether-jax sweep`),
    prepared for `batch_loss`.  `ValueError` for an empty batch, an index whose draw is
    invalid, or a tuned field dispersed with mode "absolute" (tuning would not reach it)."""
    from .sweep import draw, make_batch

    idx = np.asarray(indices, dtype=np.int64).reshape(-1)
    if idx.size == 0:
        raise ValueError("empty training batch: give at least one sample index")
    batch = make_batch(spec, idx)
    if batch.invalid:
        r, msg = next(iter(batch.invalid.items()))
        raise ValueError(f"sample {int(idx[r])} of the spec is invalid: {msg}")
    x = draw(spec, idx)
    n = len(idx)
    mult = np.ones((n, tset.size))
    off = np.zeros((n, tset.size))
    for i, name in enumerate(tset.names):
        d = spec.dispersions.get(name)
        if d is None:
            continue
        if d.mode == "absolute":
            raise ValueError(
                f"{name!r} is both tuned and dispersed with mode 'absolute'; "
                f"use mode 'scale' or 'offset' (relative to the tuned value)"
            )
        if d.mode == "scale":
            mult[:, i] = x[name]
        else:
            off[:, i] = x[name]
    inputs = jax.tree.map(
        lambda a: jnp.asarray(a) if isinstance(a, np.ndarray) else a, batch.inputs
    )
    return CaseBatch(inputs, jnp.asarray(mult), jnp.asarray(off), idx.copy())


def aggregate(losses, cvar: float | None = None):
    """Mean of the per-case losses, or with `cvar` = beta in (0, 1] the conditional value
    at risk: the mean of the worst ceil(beta n) of them."""
    if cvar is None:
        return jnp.mean(losses)
    k = max(1, math.ceil(cvar * losses.shape[0]))
    return jnp.mean(jnp.sort(losses)[-k:])


def batch_loss(
    x,
    tset: Tunables,
    batch: CaseBatch,
    objective: Objective,
    config: GradConfig,
    cvar: float | None = None,
):
    """(J_batch, (losses, terms, metrics)): the aggregated loss over the batch at the
    normalized coordinates x (each case: its dispersed inputs with the tuned values)."""
    values = tset.values(x)

    def one(inputs, mult, off):
        params, scenario = tset.apply(mult * values + off, inputs)
        return case_loss(params, scenario, objective, config)

    losses, (terms, metrics) = jax.vmap(one)(batch.inputs, batch.mult, batch.off)
    return aggregate(losses, cvar), (losses, terms, metrics)


def _value_and_grad(x, tset, batch, objective, config, cvar):
    fn = lambda z: batch_loss(z, tset, batch, objective, config, cvar)  # noqa: E731
    if config.adjoint == "forward":
        grad, aux = jax.jacfwd(fn, has_aux=True)(x)
        return (aggregate(aux[0], cvar), aux), grad
    return jax.value_and_grad(fn, has_aux=True)(x)


_value_and_grad_jit = eqx.filter_jit(_value_and_grad)


def value_and_grad(
    x,
    tset: Tunables,
    batch: CaseBatch,
    objective: Objective,
    config: GradConfig,
    cvar: float | None = None,
):
    """((J, aux), dJ/dx) of `batch_loss`, jitted: reverse mode through the configured
    adjoint, or forward mode (jax.jacfwd) with adjoint "forward"."""
    return _value_and_grad_jit(x, tset, batch, objective, config, cvar)


# ---- the tuning loop -------------------------------------------------------------------

CHECKPOINT_FORMAT = "tether-jax-tune/1"
OPTIMIZERS = ("adam", "sgd")


@dataclasses.dataclass(frozen=True)
class TuneSettings:
    """How a tuning run proceeds (all but `iterations` must match to resume).

    learning_rate: peak step in the normalized coordinates x (0.05 = 5 % of each
    field's initial value per iteration at most, for Adam), reached after `warmup`
    iterations and decayed by a cosine to a tenth at `iterations`; gradients are clipped
    to global norm `clip_norm`.  cvar: None (mean loss over the batch) or beta in
    (0, 1] (mean of the worst ceil(beta n) cases).  margin: relative margin on the
    stability bounds."""

    fields: tuple[str, ...]
    train: tuple[int, ...]
    iterations: int = 30
    learning_rate: float = 0.05
    optimizer: str = "adam"
    warmup: int = 3
    clip_norm: float = 10.0
    cvar: float | None = None
    margin: float = 1e-3

    def __post_init__(self):
        if not self.train:
            raise ValueError("empty training batch: give at least one sample index")
        if any(i < 0 for i in self.train):
            raise ValueError("training sample indices must be >= 0")
        if len(set(self.train)) != len(self.train):
            raise ValueError("training sample indices must be distinct")
        if not (isinstance(self.iterations, int) and self.iterations >= 0):
            raise ValueError(f"iterations must be an integer >= 0, got {self.iterations!r}")
        for name in ("learning_rate", "clip_norm"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0, got {v!r}")
        if self.optimizer not in OPTIMIZERS:
            raise ValueError(
                f"optimizer must be one of {', '.join(OPTIMIZERS)}, got {self.optimizer!r}"
            )
        if not (isinstance(self.warmup, int) and self.warmup >= 0):
            raise ValueError(f"warmup must be an integer >= 0, got {self.warmup!r}")
        if self.cvar is not None and not 0 < self.cvar <= 1:
            raise ValueError(f"cvar must be None or in (0, 1], got {self.cvar!r}")
        if not (math.isfinite(self.margin) and self.margin >= 0):
            raise ValueError(f"margin must be >= 0, got {self.margin!r}")

    def optimizer_chain(self):
        import optax

        end = max(self.iterations, self.warmup + 1)
        schedule = optax.warmup_cosine_decay_schedule(
            init_value=0.1 * self.learning_rate if self.warmup else self.learning_rate,
            peak_value=self.learning_rate,
            warmup_steps=self.warmup,
            decay_steps=end,
            end_value=0.1 * self.learning_rate,
        )
        step = optax.adam(schedule) if self.optimizer == "adam" else optax.sgd(schedule)
        return optax.chain(optax.clip_by_global_norm(self.clip_norm), step)


@dataclasses.dataclass
class TuneResult:
    """What `tune` returns: initial, final and best (lowest batch loss) values per field
    (SI, tied fields included), the per-iteration history and the checkpoint path."""

    scenario: str
    initial: dict[str, float]
    final: dict[str, float]
    best: dict[str, float]
    best_iteration: int
    history: list[dict]
    checkpoint: Path | None
    settings: TuneSettings


def describe(obj) -> Any:
    """A JSON-ready description of an Objective / GradConfig (fields; solvers by name)."""
    if isinstance(obj, diffrax.AbstractSolver):
        return type(obj).__name__
    if isinstance(obj, eqx.Module):
        return {f.name: describe(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, np.ndarray | jax.Array):
        return float(np.asarray(obj))
    return obj


def _entry(k, J, g, aux, tset, x, seconds, skipped) -> dict:
    losses, terms, metrics = aux
    return {
        "iteration": k,
        "loss": float(J),
        "terms": {t: float(np.mean(np.asarray(terms[t]))) for t in TERMS},
        "loss_max_case": float(np.max(np.asarray(losses))),
        "impulse_Ns_mean": float(np.mean(np.asarray(metrics["impulse_Ns"]))),
        "grad_norm": None if g is None else float(np.linalg.norm(np.asarray(g))),
        "slack_cases": int(np.sum(np.asarray(metrics["slack"]))),
        "failed_cases": int(np.sum(~np.asarray(metrics["ok"]))),
        "max_steps": int(np.max(np.asarray(metrics["num_steps"]))),
        "seconds": round(seconds, 3),
        "skipped": skipped,
        "values": tset.as_dict(tset.values(x)),
    }


def _format_entry(e: dict, total: int) -> str:
    t = e["terms"]
    g = "   n/a" if e["grad_norm"] is None else f"{e['grad_norm']:.2e}"
    return (
        f"iter {e['iteration']:3d}/{total}  loss {e['loss']:.5g}  impulse "
        f"{e['impulse_Ns_mean']:.5g} N s  [I {t['impulse']:.3g} T {t['tension']:.3g} "
        f"R {t['rotation']:.3g} V {t['vibration']:.3g} t {t['time']:.3g} "
        f"L {t['incomplete']:.3g}]  |g| {g}  slack {e['slack_cases']}  "
        f"{e['seconds']:.1f} s" + ("  (step skipped: non-finite)" if e["skipped"] else "")
    )


def _identity(spec, settings: TuneSettings, objective, config) -> dict:
    s = dataclasses.asdict(settings)
    del s["iterations"]
    ident = {
        "spec_hash": spec.spec_hash,
        "settings": s,
        "objective": describe(objective),
        "config": describe(config),
    }
    return json.loads(json.dumps(ident))  # as read back from the checkpoint


def _write_checkpoint(path: Path, state: dict) -> None:
    # atomic; NaN/inf allowed: a skipped (non-finite) step records its loss as NaN
    write_json(state, path)


def read_checkpoint(path) -> dict:
    """A tuning checkpoint (JSON); `ValueError` if missing, unreadable or foreign."""
    path = Path(path)
    try:
        state = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: no such checkpoint") from None
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: unreadable checkpoint: {e}") from None
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not a tether-jax tuning checkpoint")
    return state


def _load_spec(spec):
    from .sweep import SweepSpec, load_spec

    if isinstance(spec, SweepSpec):
        return spec
    if isinstance(spec, str | Path):
        return load_spec(spec)
    raise TypeError(f"spec must be a SweepSpec or a path to a TOML spec, got {type(spec)}")


def tune(
    spec,
    *,
    fields: Sequence[str] | None = None,
    schedule: bool = False,
    train: int | Sequence[int] = 8,
    iterations: int = 30,
    learning_rate: float = 0.05,
    optimizer: str = "adam",
    warmup: int = 3,
    clip_norm: float = 10.0,
    cvar: float | None = None,
    margin: float = 1e-3,
    objective: Objective | None = None,
    config: GradConfig | None = None,
    checkpoint=None,
    resume: bool = False,
    progress: bool | Callable[[dict], None] = True,
) -> TuneResult:
    """Tune gains (and optionally schedule parameters) of a sweep spec's scenario.

    Args:
        spec: a `SweepSpec` or the path of a TOML spec: its preset (after `set`) gives the
            initial values, its dispersions the training cases.
        fields: tuned field paths (default `GAIN_FIELDS`); schedule=True adds the
            schedule's parameters (`SCHEDULE_FIELDS`).
        train: number of training cases (sample indices 0..n-1 of the spec) or the
            indices themselves (held-out evaluations use indices >= `HOLDOUT_OFFSET`).
        iterations, learning_rate, optimizer, warmup, clip_norm, cvar, margin: see
            `TuneSettings`.
        objective, config: the loss (`Objective`) and the differentiable solve
            (`GradConfig`).
        checkpoint: JSON path written after every iteration (values, optimizer state,
            history); resume=True continues from it (same spec, settings, objective and
            config; `iterations` may grow).
        progress: print one line per iteration (True), nothing (False), or call a
            function with each history entry.
    Everything is validated before any compute (`ValueError` naming the problem): the
    spec and fields, an empty batch, weights, settings, and the initial gains against the
    paper's stability region.
    """
    import optax

    from .sweep import base_inputs

    spec = _load_spec(spec)
    objective = Objective() if objective is None else objective
    validate_objective(objective)
    config = GradConfig() if config is None else config
    if not isinstance(objective, Objective) or not isinstance(config, GradConfig):
        raise TypeError("objective must be an Objective and config a GradConfig")
    base = base_inputs(spec)
    tset = tunables(base, fields, schedule=schedule)
    idx = tuple(range(train)) if isinstance(train, int) else tuple(int(i) for i in train)
    settings = TuneSettings(
        fields=tset.names,
        train=idx,
        iterations=iterations,
        learning_rate=learning_rate,
        optimizer=optimizer,
        warmup=warmup,
        clip_norm=clip_norm,
        cvar=cvar,
        margin=margin,
    )
    if any(i >= HOLDOUT_OFFSET for i in idx):
        raise ValueError(f"training indices must be < {HOLDOUT_OFFSET} (held-out range)")
    moved = {t.path for ts in tset.tied for t in ts} | set(tset.names)
    if "control.L_on" in moved and config.gate_width is None:
        raise ValueError(
            "tuning control.L_on (or schedule.L1, which moves it) needs a "
            "smooth switch-on: set GradConfig(gate_width=...) (--gate-width)"
        )
    check_stability(*base, margin=margin)
    batch = case_batch(spec, idx, tset)
    opt = settings.optimizer_chain()
    x = jnp.zeros(tset.size)
    opt_state = opt.init(x)
    history: list[dict] = []
    start = 0
    identity = _identity(spec, settings, objective, config)
    path = None if checkpoint is None else Path(checkpoint)
    if resume:
        if path is None:
            raise ValueError("resume=True needs a checkpoint path")
        state = read_checkpoint(path)
        if state["identity"] != identity:
            diff = [k for k in identity if state["identity"].get(k) != identity[k]]
            raise ValueError(
                f"{path}: checkpoint of a different tuning run (differs in: {', '.join(diff)})"
            )
        x = jnp.asarray(state["x"], dtype=jnp.float64)
        leaves, treedef = jax.tree.flatten(opt_state)
        saved = state["opt_state"]
        if len(saved) != len(leaves):
            raise ValueError(f"{path}: optimizer state does not match the settings")
        opt_state = jax.tree.unflatten(
            treedef,
            [
                jnp.asarray(v, dtype=jnp.asarray(t).dtype)
                for v, t in zip(saved, leaves, strict=True)
            ],
        )
        history = state["history"]
        start = state["iteration"]
        if history and history[-1]["grad_norm"] is None:  # a finished run's final entry
            if iterations <= start:
                start = iterations + 1  # nothing left to do
            else:
                history = history[:-1]  # continue: this iterate gets its gradient step
    elif path is not None and path.exists():
        raise ValueError(
            f"{path}: checkpoint exists; pass resume=True (--resume) to "
            f"continue it or choose another path"
        )
    report = _reporter(progress, iterations)
    for k in range(start, iterations + 1):
        t0 = time.perf_counter()
        last = k == iterations
        if last:  # the final iterate: loss only
            J, aux = _loss_only(x, tset, batch, objective, config, cvar)
            g = None
        else:
            (J, aux), g = value_and_grad(x, tset, batch, objective, config, cvar)
        finite = bool(np.isfinite(float(J))) and (g is None or bool(np.all(np.isfinite(g))))
        entry = _entry(k, J, g, aux, tset, x, time.perf_counter() - t0, not finite)
        if not last and finite:
            updates, opt_state = opt.update(g, opt_state, x)
            v = project(tset.values(optax.apply_updates(x, updates)), tset, base, margin=margin)
            x = tset.coordinates(v)
        history.append(entry)
        if path is not None:
            _write_checkpoint(
                path,
                {
                    "format": CHECKPOINT_FORMAT,
                    "scenario": spec.scenario,
                    "identity": identity,
                    "spec": spec.to_dict(),
                    "fields": list(tset.names),
                    "initial": tset.as_dict(tset.initial),
                    "iteration": k + 1 if not last else k,
                    "x": np.asarray(x).tolist(),
                    "values": tset.as_dict(tset.values(x)),
                    "opt_state": [np.asarray(a).tolist() for a in jax.tree.leaves(opt_state)],
                    "history": history,
                },
            )
        report(entry)
    if not history:
        raise ValueError(f"{path}: the checkpoint holds no iterations")
    done = [e for e in history if np.isfinite(e["loss"]) and not e["skipped"]]
    best = min(done, key=lambda e: e["loss"]) if done else history[-1]
    return TuneResult(
        scenario=spec.scenario,
        initial=tset.as_dict(tset.initial),
        final=tset.as_dict(tset.values(x)),
        best=best["values"],
        best_iteration=best["iteration"],
        history=history,
        checkpoint=path,
        settings=settings,
    )


_loss_only = eqx.filter_jit(batch_loss)


def _reporter(progress, total):
    if callable(progress):
        return progress
    if not progress:
        return lambda e: None
    import sys

    return lambda e: print(_format_entry(e, total), file=sys.stderr, flush=True)


# ---- held-out evaluation ---------------------------------------------------------------


def holdout_indices(n: int) -> np.ndarray:
    """n held-out sample indices, disjoint from any training batch."""
    if n < 1:
        raise ValueError(f"the held-out set needs at least 1 case, got {n}")
    return HOLDOUT_OFFSET + np.arange(n, dtype=np.int64)


def evaluate(
    spec,
    values: Mapping[str, float] | None,
    indices,
    *,
    chunk: int | None = None,
    progress: bool = False,
) -> dict:
    """Forward Monte Carlo of the spec's cases `indices` with the tuned `values` set
    (None: the paper's preset), through `sweep.run_samples`: the paper's hard clip and
    switch-on, and the default `SolverConfig` tolerances (Dopri8, rtol 1e-6, atol 1e-8).
    Returns the sweep's result columns."""
    from .sweep import SolverSpec, run_samples

    spec = _load_spec(spec)
    new_set = {**spec.set, **(values or {})}
    ev = dataclasses.replace(
        spec, set=new_set, solver=SolverSpec(), samples=max(spec.samples, int(np.max(indices)) + 1)
    )
    return run_samples(ev, np.asarray(indices), chunk=chunk, progress=progress)


def summarize(cols: Mapping[str, np.ndarray], tension_floor: float) -> dict:
    """Held-out statistics (SI): counts, P(slack), mean/median/p95 total impulse, minimum
    tension (worst case, 1st percentile, median), cases below the floor, retrieval time,
    final rotations."""
    status = np.asarray(cols["status"])
    ok = status == 0
    n = len(status)
    imp = np.asarray(cols["impulse_total_Ns"], dtype=float)
    ten = np.asarray(cols["min_tension_N"], dtype=float)
    t = np.asarray(cols["retrieval_time_s"], dtype=float)
    fa = np.degrees(np.asarray(cols["final_abs_alpha_minus_pi_rad"], dtype=float))
    fg = np.degrees(np.asarray(cols["final_abs_gamma_rad"], dtype=float))

    def q(a, p):
        a = a[ok & np.isfinite(a)]
        return float(np.quantile(a, p)) if a.size else None

    return {
        "cases": n,
        "reached": int(np.sum(ok)),
        "slack": int(np.sum(status == 1)),
        "p_slack": float(np.mean(status == 1)),
        "failed": int(np.sum(status == 2)),
        "incomplete": int(np.sum(status == 3)),
        "impulse_total_Ns_mean": float(np.mean(imp[ok])) if ok.any() else None,
        "impulse_total_Ns_median": q(imp, 0.5),
        "impulse_total_Ns_p95": q(imp, 0.95),
        "min_tension_N_min": float(np.min(ten[ok])) if ok.any() else None,
        "min_tension_N_p01": q(ten, 0.01),
        "min_tension_N_median": q(ten, 0.5),
        "below_floor": int(np.sum(~(ten >= tension_floor))),
        "tension_floor_N": float(tension_floor),
        "retrieval_time_s_mean": float(np.mean(t[ok])) if ok.any() else None,
        "final_abs_alpha_minus_pi_deg_p95": q(fa, 0.95),
        "final_abs_gamma_deg_p95": q(fg, 0.95),
    }
