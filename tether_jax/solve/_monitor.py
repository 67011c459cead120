"""Running extrema over every accepted step, carried in the state at O(1) memory.

The tension at 250 m oscillates with the stiff C2 mode (period ~1e-4 rad): a saved
grid cannot see its extremes, and saving every step costs O(steps) memory per
trajectory (prohibitive in a batch).  `MonitoredSolver` wraps any adaptive diffrax
solver and, after each step, replaces the monitor entries of y1 by
min/max(monitor(y0), value(y)) over y at the step end and at the interior points
`SUBSAMPLES` of the solver's dense output (the interpolant of Dopri5/8 and Tsit5 is of
high order, so this resolves an oscillation whose period spans a few steps; how closely
is checked by runs with different step sequences agreeing on the sampled minimum
tension: tests/test_simulation.py, `test_vmap_batch_equals_python_loop`, and
tests/test_sweep.py, `test_batched_matches_unbatched_simulate`).  The quasi-static
model, with no fast oscillation left in its state, samples the step ends only
(`resolves_fast_mode`).  Their vector field is zero and their error estimate is zero,
so they neither drive the step size nor perturb FSAL stages.
"""

from __future__ import annotations

from collections.abc import Callable

import diffrax
import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ..model import N_STATE, System, length, model_for, physical_state, strain_envelope

MONITOR_NAMES = (
    "min_tension",
    "min_tension_length",
    "min_tension_below_3km",
    "max_tension_below_3km",
    "max_abs_alpha_minus_pi",
    "max_abs_gamma",
    "max_A_amplitude",
    "max_B_amplitude",
)


N_MONITOR = len(MONITOR_NAMES)


FLOOR_REGION_M = 3000.0  # the paper's "tension below 3 km" window


SUBSAMPLES = (0.25, 0.5, 0.75)  # dense-output samples per step, besides its end


NONE = 1e30  # finite sentinel for "no sample yet" (inf would trip finiteness checks)


def _values(sys: System, theta, y):
    q, _, eta, swing = physical_state(sys, theta, y)
    low, high = strain_envelope(q, swing)
    EA = sys.params.EA
    return EA * jnp.min(low), EA * jnp.max(high), length(sys.params, eta), q


def monitor_values(sys: System, theta, y):
    """The monitored quantities at one state (also the initial monitor values).

    Args:
        sys: the `System`.
        theta: true anomaly [rad].
        y: the physical state.

    Returns:
        (N_MONITOR,) values in the order of `MONITOR_NAMES` (SI: N, m, rad, -); the
        below-`FLOOR_REGION_M` entries are +-NONE above that length.
    """
    tension, high, L, q = _values(sys, theta, y)
    below = L < FLOOR_REGION_M
    return jnp.stack(
        [
            tension,
            L,
            jnp.where(below, tension, NONE),
            jnp.where(below, high, -NONE),
            jnp.abs(q[0] - jnp.pi),
            jnp.abs(q[1]),
            jnp.sqrt(q[2] ** 2 + q[3] ** 2),
            jnp.sqrt(q[4] ** 2 + q[5] ** 2),
        ]
    )


# running minimum (True) or maximum (False) per entry of MONITOR_NAMES; entry 1, the
# length at the minimum tension, follows entry 0 instead
_IS_MIN = np.array([True, False, True, False, False, False, False, False])


def monitor_update(sys: System, m, theta, y):
    """Fold one state into the running monitors.

    Args:
        sys: the `System`.
        m: the running monitors (N_MONITOR,).
        theta: true anomaly [rad].
        y: the physical state.

    Returns:
        The updated monitors: running min or max per entry; the length at the minimum
        tension follows the minimum tension.
    """
    new = monitor_values(sys, theta, y)
    out = jnp.where(_IS_MIN, jnp.minimum(m, new), jnp.maximum(m, new))
    return out.at[1].set(jnp.where(new[0] < m[0], new[1], m[1]))


class MonitoredSolver(diffrax.AbstractAdaptiveSolver, diffrax.AbstractWrappedSolver):
    """Wrap an adaptive solver; update the monitors after each step.

    The diffrax solver interface forwards to `solver`.  The state is the physical state
    (its first `n_state` entries) followed by the monitors.

    Attributes:
        solver: the wrapped diffrax solver.
        n_state: the size of the physical state (static; A1-A8's `N_STATE` by default).
        update: (args, monitors, theta, physical state) -> monitors, folding one state
            in (static; A1-A8's `monitor_update` by default).
        step_ends_only: sample the step ends only (static).  False (the default, for
            A1-A8): also the dense-output points `SUBSAMPLES` where the model resolves
            the fast mode (`resolves_fast_mode`).
    """

    solver: diffrax.AbstractSolver
    n_state: int = eqx.field(static=True, default=N_STATE)
    update: Callable = eqx.field(static=True, default=monitor_update)
    step_ends_only: bool = eqx.field(static=True, default=False)

    @property
    def term_structure(self):
        return self.solver.term_structure

    @property
    def interpolation_cls(self):  # pyright: ignore
        return self.solver.interpolation_cls

    @property
    def term_compatible_contr_kwargs(self):
        return self.solver.term_compatible_contr_kwargs

    @property
    def root_finder(self):  # implicit solvers: diffrax reads it through the wrapper
        return self.solver.root_finder

    @property
    def root_find_max_steps(self):
        return self.solver.root_find_max_steps

    def order(self, terms):
        return self.solver.order(terms)

    def error_order(self, terms):
        return self.solver.error_order(terms)

    def init(self, terms, t0, t1, y0, args):
        return self.solver.init(terms, t0, t1, y0, args)

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        y1, y_error, dense_info, solver_state, result = self.solver.step(
            terms, t0, t1, y0, args, solver_state, made_jump
        )
        n = self.n_state
        m1 = y0[n:]
        interp = self.solver.interpolation_cls(t0=t0, t1=t1, **dense_info)
        # dense output inside the step, then the step end; the quasi-static model has no
        # fast oscillation left in its state (its swing is an envelope): step ends suffice
        inside = not self.step_ends_only and model_for(args.options).resolves_fast_mode
        for frac in SUBSAMPLES if inside else ():
            t_mid = t0 + frac * (t1 - t0)
            m1 = self.update(args, m1, t_mid, interp.evaluate(t_mid)[:n])
        m1 = self.update(args, m1, t1, y1[:n])
        y1 = jnp.concatenate([y1[:n], m1])
        if y_error is not None:
            y_error = y_error.at[n:].set(0.0)
        return y1, y_error, dense_info, solver_state, result

    def func(self, terms, t0, y0, args):
        return self.solver.func(terms, t0, y0, args)


def state_norm(x):
    """RMS norm over the physical state only (monitors carry no error).

    Args:
        x: a state, or an error estimate, with the monitors after N_STATE.

    Returns:
        The RMS of x[:N_STATE].
    """
    x = x[:N_STATE]
    return jnp.sqrt(jnp.mean(x**2))


class RecordingController(diffrax.AbstractAdaptiveStepSizeController):
    """A step-size controller that behaves exactly as `inner` and also keeps the size of
    the step it proposes next in its state: (inner state, dt_next).

    A solve saved with `SaveAt(controller_state=True, solver_state=True,
    made_jump=True)` can then be continued by a second `diffeqsolve` from its end with
    `dt0=dt_next` and the same states, and takes exactly the steps the single solve would
    have taken (how `simulate` splits one retrieval into segments to report its
    progress without a host callback in the compiled program).

    Attributes:
        inner: the step-size controller it behaves as.
    """

    inner: diffrax.AbstractAdaptiveStepSizeController

    @property
    def rtol(self):
        return self.inner.rtol

    @property
    def atol(self):
        return self.inner.atol

    @property
    def norm(self):
        return self.inner.norm

    def wrap(self, direction):
        return RecordingController(self.inner.wrap(direction))

    def init(self, terms, t0, t1, y0, dt0, args, func, error_order):
        tnext, state = self.inner.init(terms, t0, t1, y0, dt0, args, func, error_order)
        return tnext, (state, tnext - t0)

    def adapt_step_size(
        self, t0, t1, y0, y1_candidate, args, y_error, error_order, controller_state
    ):
        keep, next_t0, next_t1, jump, state, result = self.inner.adapt_step_size(
            t0, t1, y0, y1_candidate, args, y_error, error_order, controller_state[0]
        )
        return keep, next_t0, next_t1, jump, (state, next_t1 - next_t0), result
