"""The differentiable solve of one retrieval (module docstring of `tether_jax.tuning`):
integrated in s = ln(L_i / L), with the smooth impulse and the tension integral as extra
states; the slack event's time is differentiated by the implicit function theorem."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from ..model import (
    ETA,
    N_STATE,
    TIME,
    Params,
    Scenario,
    System,
    ThrustLimit,
    end_strain_envelope,
    initial_state,
    is_concrete,
    model_for,
    physical_state,
    slack_measure,
)
from ..model import assumed_modes as am
from ..model import assumed_modes_system as ams
from ..solve import (
    ASSUMED_MODES_EVENT_ROOT_TOL,
    as_solver,
    make_event,
    resolve_root_finder_tols,
    root_tol_for,
    state_norm,
)
from ._objective import _Z_MAX, Objective, loss_terms

ADJOINTS = ("checkpoint", "direct", "backsolve", "forward")


N_EXTRA = 5  # theta, smooth impulse (3), tension integral


# where the extra states sit after the A1-A8 state (after `_Layout.size` for any model)
THETA = N_STATE


IMP_SMOOTH = slice(N_STATE + 1, N_STATE + 4)


TENSION_INT = N_STATE + 4


_MIN_RATE = 1e-6  # |eta'| guard [1/rad]: a schedule that stalls would divide by zero


class GradConfig(eqx.Module):
    """Integrator and adjoint of the differentiable solve.

    Attributes:
        solver: a diffrax solver or a name of `solve.GRAD_SOLVERS` (default
            `diffrax.Dopri8()`: diffrax's own steps; a looped solver of `SOLVERS` is
            replaced by the diffrax solver of its tableau:
            `solve.as_solver(..., differentiable=True)` says why).
        rtol: the PID step-size controller's relative tolerance (> 0), over every state,
            the integrands included.
        atol: its absolute tolerance (> 0).
        max_steps: the step budget (static, >= 1).
        adjoint: one of `ADJOINTS` (static):

            "checkpoint"  diffrax.RecursiveCheckpointAdjoint(checkpoints):
                          backpropagation through the solver with online binomial
                          checkpointing.  Exact gradient of the discrete solution;
                          memory O(checkpoints), recomputation grows as the number of
                          steps outgrows the checkpoints.
            "direct"      diffrax.DirectAdjoint: backpropagation that stores every step
                          of a bounded loop (memory O(max_steps); also
                          forward-differentiable).
            "backsolve"   diffrax.BacksolveAdjoint: continuous adjoint ODE solved
                          backwards; memory O(1) in the number of steps, gradient
                          accurate only to the tolerance; incompatible with events
                          (slack_event must be False).
            "forward"     diffrax.ForwardMode + jax.jacfwd: one tangent per tuned
                          parameter; memory O(1) in the steps, cost grows with the
                          number of parameters.
        checkpoints: the checkpoints of "checkpoint" (static, None or >= 1; None:
            diffrax's default ~sqrt(2 max_steps)).
        slack_event: stop at the slack event (`slack_event`) (static); False: slack is
            penalized, not stopped.
        clip_sharpness: the smooth saturation used while differentiating
            (`ThrustLimit(sharpness)`, static, None or > 0); None keeps the scenario's own
            (the paper's hard clip).
        gate_width: the smooth switch-on at L_on [m] used while differentiating
            (`Control(gate_width)`, static, None or > 0); None keeps the scenario's own
            (the paper's step).  The switch-on needs a width only when L_on itself is
            tuned (directly or through schedule.L1): the gains do not move the time at
            which L crosses L_on, and a smoothed switch-on excites the tether less than
            the paper's hard one (a gain set tuned with a 100 m ramp went slack in
            held-out runs with the step).
        implicit_solve: differentiate the acceleration solve of A1-A8 by the implicit
            function theorem (`model.vector_field_and_thrusts(..., implicit=True)`, what
            `vector_field` does; full model only) instead of through the forward-mode
            assembly of the mass matrix and the elimination: same numbers, a cheaper VJP
            (measured in docs/tuning.md, "Gradients").  The quasi-static model always
            uses the implicit derivative.

    Raises:
        ValueError: at construction, an unknown solver name, a concrete rtol or atol
            <= 0, max_steps < 1, an unknown adjoint, "backsolve" with slack_event,
            checkpoints < 1, or clip_sharpness or gate_width <= 0.
    """

    solver: Any = eqx.field(
        default_factory=diffrax.Dopri8,
        converter=lambda s: as_solver(s, differentiable=True),
    )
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
            if is_concrete(v) and not float(np.asarray(v)) > 0:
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
        """The diffrax adjoint of `adjoint`.

        Returns:
            A `diffrax.AbstractAdjoint` ("backsolve": with a PID controller of rtol and
            atol for the backward solve).
        """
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
    """The scenario with a smooth saturation and L_on switch.

    Args:
        scenario: the scenario.
        clip_sharpness: the `ThrustLimit` sharpness (None: keep its own limit).
        gate_width: the `Control` gate width at L_on [m] (None: keep its own).

    Returns:
        The scenario with its control replaced.
    """
    ctl = scenario.control
    limit = ctl.limit if clip_sharpness is None else ThrustLimit(sharpness=clip_sharpness)
    width = ctl.gate_width if gate_width is None else gate_width
    control = dataclasses.replace(ctl, limit=limit, gate_width=width)
    return eqx.tree_at(lambda s: s.control, scenario, control)


class _Layout(NamedTuple):
    """What the differentiable solve needs of a tether model's state (static).

    A1-A8 (`_a1_a8_layout`, the default) or the assumed-modes tether of a
    `ModeCounts` (`_assumed_modes_layout`; the sweep spec's `modes`, carried by the
    `CaseBatch`).

    Attributes:
        size: the model's state size; the extra states (theta, smooth impulse (3),
            tension integral) follow it.
        eta: the index of eta in the state.
        time: the index of the time [s].
        initial: (sys, scenario) -> the model's initial state.
        rates: (theta, y, sys, delta, implicit) -> (dy/dtheta, smooth impulse rates
            (3,) [N s/rad]).
        tensions: (sys, theta, y) -> (2,) end tensions [N] (shuttle, subsatellite).
        slack: (sys, theta, y) -> the slack measure (> 0 while taut).
        paper_state: (sys, theta, y) -> (q, q') (8,) each, the paper's coordinates.
        root_tol: the slack event's time tolerances.
    """

    size: int
    eta: int
    time: int
    initial: Callable
    rates: Callable
    tensions: Callable
    slack: Callable
    paper_state: Callable
    root_tol: tuple


def _a1_a8_layout(options) -> _Layout:
    def initial(sys, scenario):
        y0 = initial_state(scenario.q0, scenario.qd0)
        return model_for(scenario.options).initial_state(sys, y0)

    def rates(theta, y, sys, delta, implicit):
        # full model: the smooth |T| ~ sqrt(T^2 + delta^2) - delta per thruster
        # (`implicit`: the implicit-function derivative of the acceleration solve);
        # quasi-static model: its own vector field and phase average of |T|
        return model_for(sys.options).smooth_impulse_rates(theta, y, sys, delta, implicit)

    def tensions(sys, theta, y):
        # the lower envelope of the fast-mode swing in the quasi-static model
        return sys.params.EA * end_strain_envelope(sys, theta, y)[0]

    def paper_state(sys, theta, y):
        q, qd, _, _ = physical_state(sys, theta, y)
        return q, qd

    return _Layout(
        N_STATE,
        ETA,
        TIME,
        initial,
        rates,
        tensions,
        slack_measure,
        paper_state,
        root_tol_for(options),
    )


def _assumed_modes_layout(modes: am.ModeCounts) -> _Layout:
    s = modes.size

    def initial(sys, scenario):
        return ams.initial_state(scenario.q0, scenario.qd0, modes)

    def rates(theta, y, sys, delta, implicit):
        # the acceleration solve is differentiated through (a dense (size, size) solve)
        f, T = ams.vector_field_and_thrusts(theta, y, sys, modes)
        return f, (jnp.sqrt(T**2 + delta**2) - delta) * f[2 * s + 1]  # dt/dtheta

    def tensions(sys, theta, y):
        return sys.params.EA * jnp.stack(ams.end_strains(y[:s], modes))

    def slack(sys, theta, y):
        return ams.slack_measure(y[:s], modes, sys.options)

    def paper_state(sys, theta, y):
        return ams.paper_view(y[:s], modes), ams.paper_view(y[s : 2 * s], modes)

    return _Layout(
        ams.state_size(modes),
        2 * s,
        2 * s + 1,
        initial,
        rates,
        tensions,
        slack,
        paper_state,
        ASSUMED_MODES_EVENT_ROOT_TOL,
    )


def _layout(options, modes: am.ModeCounts | None) -> _Layout:
    return _a1_a8_layout(options) if modes is None else _assumed_modes_layout(modes)


def _tension_rate(tensions, obj: Objective):
    """(e^{z0} + e^{z1}): the integrand of the tension soft minimum, per rad."""
    z = (obj.tension_floor - tensions) / obj.tension_temperature
    z = _Z_MAX - jax.nn.softplus(_Z_MAX - z)  # smooth min(z, 30): finite, never flat
    return jnp.sum(jnp.exp(z))


def _field_of(lay: _Layout):
    """dY/ds with s = -eta: the physical field over -eta', plus the integrands."""
    n = lay.size

    def field(s, Y, args):
        sys, obj, implicit = args
        y, theta = Y[:n], Y[n]
        f, impulse_rate = lay.rates(theta, y, sys, obj.impulse_smoothing, implicit)
        dtheta_ds = -1.0 / jnp.minimum(f[lay.eta], -_MIN_RATE)
        extra = jnp.concatenate(
            [
                jnp.ones((1,), f.dtype),
                impulse_rate,
                jnp.reshape(_tension_rate(lay.tensions(sys, theta, y), obj), (1,)),
            ]
        )
        return jnp.concatenate([f, extra]) * dtheta_ds

    return field


def slack_event(options, modes: am.ModeCounts | None = None) -> diffrax.Event:
    """The slack event of the differentiable solve (its state: theta appended).

    Args:
        options: the scenario's `ModelOptions`; the event-time tolerance is its
            longitudinal model's (`root_tol_for`), as in `simulate`.
        modes: None (A1-A8) or the assumed-modes `ModeCounts`.

    Returns:
        The `diffrax.Event`.
    """
    lay = _layout(options, modes)

    def slack(t, y, args, **kw):
        return lay.slack(args[0], y[lay.size], y[: lay.size])

    return make_event(slack, lay.root_tol)


def solve_case(
    params: Params,
    scenario: Scenario,
    objective: Objective,
    config: GradConfig,
    modes: am.ModeCounts | None = None,
) -> dict:
    """One differentiable retrieval.  Pure and jit/vmap/grad-safe.

    Args:
        params: the physical parameters.
        scenario: the scenario (smoothed by `smooth_scenario` with the config's
            clip_sharpness and gate_width).
        objective: the `Objective` (the impulse smoothing and the tension scales).
        config: the `GradConfig`.
        modes: None (A1-A8, the default) or the `assumed_modes.ModeCounts` of the
            assumed-modes tether (static; what it does not model is refused with a
            `ValueError` by `assumed_modes_system.check_supported`).

    Returns:
        A dict of scalars (SI): impulse_{alpha,gamma,c}_Ns (smooth), impulse_Ns (sum),
        tension_integral_rad (int (e^{z0} + e^{z1}) dtheta), s_end, s_final (ln(L_i/L)
        reached and targeted), theta_end [rad], time_s, final_q, final_qd (8,) (the
        paper's coordinates; with assumed modes their `paper_view`), slack (bool: the
        slack event fired), ok (the solve succeeded and the state is finite), num_steps.
    """
    scenario = smooth_scenario(scenario, config.clip_sharpness, config.gate_width)
    sys = System(params, scenario.control, scenario.schedule, scenario.options)
    if modes is not None:
        ams.check_supported(sys)  # options are static; a concrete eccentricity is checked
    lay = _layout(scenario.options, modes)
    n = lay.size
    y0 = lay.initial(sys, scenario)
    Y0 = jnp.concatenate([y0, jnp.zeros((N_EXTRA,), y0.dtype)])
    s_final = -params.eta_final

    def norm(x):  # an implicit solver's root finder: over the model's state only
        return state_norm(x) if modes is None else optx.rms_norm(x[:n])

    solver = resolve_root_finder_tols(config.solver, config.rtol, config.atol, norm)
    adjoint = config.diffrax_adjoint()
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(_field_of(lay)),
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
        event=slack_event(scenario.options, modes) if config.slack_event else None,
        max_steps=config.max_steps,
        throw=False,
        adjoint=adjoint,
    )
    Y, s_end = sol.ys[-1], sol.ts[-1]
    slack = jnp.asarray(False) if sol.event_mask is None else jnp.asarray(sol.event_mask)
    imp = Y[n + 1 : n + 4]
    q_end, qd_end = lay.paper_state(sys, Y[n], Y[:n])
    return {
        "impulse_alpha_Ns": imp[0],
        "impulse_gamma_Ns": imp[1],
        "impulse_c_Ns": imp[2],
        "impulse_Ns": jnp.sum(imp),
        "tension_integral_rad": Y[n + 4],
        "s_end": s_end,
        "s_final": s_final,
        "theta_end": Y[n],
        "time_s": Y[lay.time],
        "final_q": q_end,
        "final_qd": qd_end,
        "slack": slack,
        "ok": diffrax.is_okay(sol.result) & jnp.all(jnp.isfinite(Y)),
        "num_steps": sol.stats["num_steps"],
    }


def case_loss(
    params: Params,
    scenario: Scenario,
    objective: Objective,
    config: GradConfig,
    modes: am.ModeCounts | None = None,
):
    """The loss of one retrieval.

    Args:
        params: the physical parameters.
        scenario: the scenario.
        objective: the `Objective`.
        config: the `GradConfig`.
        modes: as in `solve_case`.

    Returns:
        (J, (terms, metrics)): the total loss, the weighted terms (`loss_terms`) and the
        dict of `solve_case`.
    """
    m = solve_case(params, scenario, objective, config, modes)
    terms = loss_terms(m, objective)
    return terms["total"], (terms, m)
