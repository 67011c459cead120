"""The best any thrust history could do: optimal open-loop thrust for one retrieval.

The thrusts T_alpha, T_gamma, T_c are continuous piecewise-linear functions of
s = ln(L_i / L) on a grid of knots (`model.ThrustHistory`, added to the feedback thrusts
before saturation; with zero gains it is the whole thrust).  The knot values minimize the
impulse sum_i int |T_i| dt (|T| smoothed by sqrt(T^2 + delta^2) - delta, delta lowered
to 1e-3 N) subject to (`constraints`, feasible <= 0):

    |T_i| <= T_max                     the knots projected onto the box (exact: a
                                       piecewise-linear history stays inside it)
    tension above the floor            log1p(int (e^{z0} + e^{z1}) dtheta / W) <= eps,
                                       z = (floor + margin - tension) / tau
    the retrieval completes            (s_final - s_end) / s_final <= 0 (no slack event)
    the end state held                 x / bound - 1 <= 0 for |alpha - pi|, |gamma|,
                                       |alpha'|, |gamma'| and the transverse amplitudes,
                                       bounds: the feedback law's own end state
                                       (at least `END_FLOORS`)

by the augmented Lagrangian (`augmented_lagrangian`, `update_multipliers`) minimized
with optax Adam (`optimize`), gradients through the diffrax solve of
`tuning.solve_case`.  `run_study` runs several starts and grids and re-simulates each
optimum with the exact model (`resimulate`: `simulate`, |T| exact, the hard clip);
`tether-jax optimal` is its command and docs/optimal.md its report.
"""

from ._loop import (
    CHECKPOINT_FORMAT,
    FEASIBILITY_TOL,
    OptimalResult,
    OptimalSettings,
    lagrangian_value_and_grad,
    optimize,
    read_checkpoint,
)
from ._problem import (
    CONSTRAINTS,
    END_FLOORS,
    END_NAMES,
    END_UNITS,
    Problem,
    augmented_lagrangian,
    constraints,
    end_bounds,
    end_values,
    evaluate,
    history_on_knots,
    knots_uniform_in_time,
    lagrangian_value,
    mode_rates,
    open_loop_scenario,
    problem,
    reference_run,
    resimulate,
    update_multipliers,
)
from ._study import (
    FLOOR_N,
    GRIDS,
    STARTS,
    STUDY_FORMAT,
    StudySettings,
    requirements_met,
    run_study,
    start_values,
    thrust_history,
)

__all__ = [
    "CHECKPOINT_FORMAT",
    "CONSTRAINTS",
    "END_FLOORS",
    "END_NAMES",
    "END_UNITS",
    "FEASIBILITY_TOL",
    "FLOOR_N",
    "GRIDS",
    "OptimalResult",
    "OptimalSettings",
    "Problem",
    "STARTS",
    "STUDY_FORMAT",
    "StudySettings",
    "augmented_lagrangian",
    "constraints",
    "end_bounds",
    "end_values",
    "evaluate",
    "history_on_knots",
    "knots_uniform_in_time",
    "lagrangian_value",
    "lagrangian_value_and_grad",
    "mode_rates",
    "open_loop_scenario",
    "optimize",
    "problem",
    "read_checkpoint",
    "reference_run",
    "requirements_met",
    "resimulate",
    "run_study",
    "start_values",
    "thrust_history",
    "update_multipliers",
]
