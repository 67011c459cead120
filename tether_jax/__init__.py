"""tether_jax: differentiable, batched simulation of a tethered subsatellite retrieved
to a shuttle under thruster-augmented active control (Banerjee-type thruster laws with
the paper's nonlinear model A1-A8).  SI units at every public boundary; float64.

Layers (docs/architecture.md), each importing only from the ones before it:
`model` (physics) -> `solve` (diffrax) -> `sweep` (Monte Carlo) -> `tuning` (gradients)
-> `optimal` (optimal open-loop thrust) -> `reliability` (rare failures) -> `reports`
(generated documents) -> `cli`; `io`, `plots` and `progress` are leaves.
"""

from . import _runtime

_runtime.configure()  # float64, EQX_ON_ERROR=nan, the persistent compilation cache

from . import _deprecated, solve  # noqa: E402  (solve: the subpackage)
from ._runtime import compilation_cache_dir, enable_compilation_cache  # noqa: E402
from .model import (  # noqa: E402
    SCENARIOS,
    AbstractLongitudinalModel,
    AbstractSchedule,
    Control,
    Gain,
    Gains,
    ModelOptions,
    Params,
    Scenario,
    System,
    ThrustLimit,
    eq18_gains,
    fig2_gains,
    fig4_gains,
    get_scenario,
    linear,
    measurements,
    model_for,
    nd_groups_at_length,
    paper_params,
    scenarios,
    schedules,
    vector_field,
)
from .solve import (  # noqa: E402
    SOLVERS,
    Result,
    SolverConfig,
    Status,
    simulate,
    simulate_batch,
    stack,
    summary_to_json,
)
from .tuning import tune  # noqa: E402
from .version import __version__  # noqa: E402

_deprecated.install()  # tether_jax.params, .simulation, .sweep_store, ... for one release


def __getattr__(name: str):
    """`tether_jax.params` & co. as attributes (deprecated paths; `_deprecated.py`)."""
    if name in _deprecated.ALIASES:
        return _deprecated.alias(name)
    raise AttributeError(f"module 'tether_jax' has no attribute {name!r}")


__all__ = [
    "AbstractLongitudinalModel",
    "AbstractSchedule",
    "Control",
    "Gain",
    "Gains",
    "ModelOptions",
    "Params",
    "Result",
    "SCENARIOS",
    "SOLVERS",
    "Scenario",
    "SolverConfig",
    "Status",
    "System",
    "ThrustLimit",
    "compilation_cache_dir",
    "enable_compilation_cache",
    "eq18_gains",
    "fig2_gains",
    "fig4_gains",
    "get_scenario",
    "linear",
    "measurements",
    "model_for",
    "nd_groups_at_length",
    "paper_params",
    "scenarios",
    "schedules",
    "simulate",
    "simulate_batch",
    "solve",
    "stack",
    "summary_to_json",
    "tune",
    "vector_field",
    "__version__",
]
