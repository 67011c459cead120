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

Differentiable solve (`GradConfig`, `solve_case`): the state of `model.vector_field` is
integrated in s = -eta = ln(L_initial / L) instead of the true anomaly theta (theta
becomes a state; d/ds = -(1/eta') d/dtheta; eta' < 0 throughout a retrieval), with four
integrand states appended: the smooth impulse of each thruster and the tension integral
(all under the step-size control).  The acceleration solve of A1-A8 is differentiated by
the implicit function theorem (`model.implicit_solution`, inside
`model.vector_field`).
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

from ._batch import (
    HOLDOUT_OFFSET,
    CaseBatch,
    aggregate,
    batch_loss,
    case_batch,
    loss_only,
    value_and_grad,
)
from ._evaluate import evaluate, holdout_indices, summarize
from ._loop import (
    CHECKPOINT_FORMAT,
    OPTIMIZERS,
    TuneResult,
    TuneSettings,
    describe,
    read_checkpoint,
    tune,
)
from ._loop import _load_spec as as_spec
from ._objective import (
    TERMS,
    LossWeights,
    Objective,
    loss_terms,
    soft_min_tension,
    validate_objective,
)
from ._solve import (
    ADJOINTS,
    IMP_SMOOTH,
    N_EXTRA,
    TENSION_INT,
    THETA,
    GradConfig,
    case_loss,
    slack_event,
    smooth_scenario,
    solve_case,
)
from ._stability import STABILITY_BOUNDS, StabilityRegion, check_stability, project
from ._tunables import GAIN_FIELDS, GAIN_TERMS, TIES, Tunables, schedule_fields, tunables

__all__ = [
    "ADJOINTS",
    "CHECKPOINT_FORMAT",
    "GAIN_FIELDS",
    "GAIN_TERMS",
    "HOLDOUT_OFFSET",
    "IMP_SMOOTH",
    "N_EXTRA",
    "OPTIMIZERS",
    "STABILITY_BOUNDS",
    "TENSION_INT",
    "TERMS",
    "THETA",
    "TIES",
    "CaseBatch",
    "GradConfig",
    "LossWeights",
    "Objective",
    "StabilityRegion",
    "TuneResult",
    "TuneSettings",
    "Tunables",
    "aggregate",
    "as_spec",
    "batch_loss",
    "case_batch",
    "case_loss",
    "check_stability",
    "describe",
    "evaluate",
    "holdout_indices",
    "loss_only",
    "loss_terms",
    "project",
    "read_checkpoint",
    "schedule_fields",
    "slack_event",
    "smooth_scenario",
    "soft_min_tension",
    "solve_case",
    "summarize",
    "tune",
    "tunables",
    "validate_objective",
    "value_and_grad",
]
