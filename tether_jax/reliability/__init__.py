"""Rare failures: the probability that a retrieval goes slack or below the tension floor,
by FORM and importance sampling with gradients through the solve (docs/reliability.md).

The margin of one retrieval (`soft_margin`, `exact_margins`): g = min over the run of
both end tensions - T_floor [N]; g < 0 is a failure (slack counts as g = -T_floor).  The
gradient uses the log-sum-exp soft minimum of the tuning's differentiable solve
(`tuning.soft_min_tension`); every reported probability uses the hard minimum of the
forward simulation, as the sweeps do.

The inputs are the random dispersions of a sweep spec, as independent standard-normal
coordinates u (`StandardSpace`: each law's exact transform x = F^-1(Phi(u))).

FORM (`form`, improved HL-RF) finds the design point u* = argmin |u| subject to
g(u) = 0 from several starts at once, giving beta = |u*|, P_FORM = Phi(-beta) and the
direction cosines alpha (which inputs drive the failure).  Importance sampling then
draws u from a mixture of unit normals centred at the design points (a sweep spec with
`importance`, run by the sweep machinery: chunks, Parquet store, resume) and weights
each failure by phi(u) / h(u): an unbiased estimate whatever the accuracy of FORM, with
a 95 % interval (`importance`).  Subset simulation (`subset_simulation`: nested levels
g <= b_k by Markov chains, no gradient) estimates P where FORM finds no failure region,
or bounds it from above when no level reaches g <= 0.  `analyze` runs them (and plain
Monte Carlo on request) into a folder; `tether-jax reliability` is its command.
"""

from ._analysis import (
    RAY_FACTORS,
    RESULT_FORMAT,
    SEARCH_RADII,
    ReliabilitySettings,
    analyze,
    code_fingerprint,
    estimate_from_store,
    importance_spec,
    run_form,
    run_subset,
    start_points,
)
from ._form import FormPoint, FormSettings, distinct_points, form, hlrf_direction
from ._margin import (
    DEFINITE,
    exact_margins,
    failure_indicator,
    margin_and_gradient,
    soft_margin,
)
from ._space import StandardSpace, standard_space
from ._stats import (
    Estimate,
    importance,
    log_mixture_pdf,
    log_std_normal_pdf,
    monte_carlo,
    monte_carlo_equivalent,
    std_normal_sf,
)
from ._subset import (
    SubsetResult,
    SubsetSettings,
    chain_correlation,
    log_normal_interval,
    subset_simulation,
)

__all__ = [
    "DEFINITE",
    "RAY_FACTORS",
    "RESULT_FORMAT",
    "SEARCH_RADII",
    "Estimate",
    "FormPoint",
    "FormSettings",
    "ReliabilitySettings",
    "StandardSpace",
    "SubsetResult",
    "SubsetSettings",
    "analyze",
    "chain_correlation",
    "code_fingerprint",
    "distinct_points",
    "estimate_from_store",
    "exact_margins",
    "failure_indicator",
    "form",
    "hlrf_direction",
    "importance",
    "importance_spec",
    "log_mixture_pdf",
    "log_normal_interval",
    "log_std_normal_pdf",
    "margin_and_gradient",
    "monte_carlo",
    "monte_carlo_equivalent",
    "run_form",
    "run_subset",
    "soft_margin",
    "standard_space",
    "start_points",
    "std_normal_sf",
    "subset_simulation",
]
