"""tether_jax: differentiable, batched simulation of a tethered subsatellite retrieved
to a shuttle under thruster-augmented active control (Banerjee-type thruster laws with
the paper's nonlinear model A1-A8).  SI units at every public boundary; float64."""

from . import _runtime

_runtime.configure()  # float64, EQX_ON_ERROR=nan, the persistent compilation cache

from . import linear, measurements, scenarios, schedules  # noqa: E402, F401
from ._runtime import compilation_cache_dir, enable_compilation_cache  # noqa: E402
from .control import Gain, Gains, ThrustLimit, eq18_gains, fig2_gains, fig4_gains  # noqa: E402
from .options import ModelOptions  # noqa: E402
from .params import Params, nd_groups_at_length, paper_params  # noqa: E402
from .scenarios import SCENARIOS, Scenario, get_scenario  # noqa: E402
from .simulation import (  # noqa: E402
    Result,
    SolverConfig,
    Status,
    simulate,
    simulate_batch,
    stack,
    summary_to_json,
)
from .system import Control, System, vector_field  # noqa: E402
from .tuning import tune  # noqa: E402  (issue 5: tether_jax.tune(spec, ...))

__version__ = "0.1.0"

__all__ = [
    "Control",
    "Gain",
    "Gains",
    "ModelOptions",
    "Params",
    "Result",
    "SCENARIOS",
    "Scenario",
    "SolverConfig",
    "Status",
    "System",
    "ThrustLimit",
    "eq18_gains",
    "fig2_gains",
    "fig4_gains",
    "get_scenario",
    "nd_groups_at_length",
    "paper_params",
    "simulate",
    "simulate_batch",
    "stack",
    "summary_to_json",
    "tune",
    "vector_field",
    "compilation_cache_dir",
    "enable_compilation_cache",
    "__version__",
]
