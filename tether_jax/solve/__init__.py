"""Integrating the model with diffrax: `simulate` (one retrieval, with progress),
`simulate_batch` (vmapped), the pure `solve`, and what they report: `Result`, `Status`,
the summary and history schemas (docs/architecture.md); `simulate_assumed_modes`, a
retrieval with the assumed-modes tether of any number of modes."""

from ._assumed_modes import (
    AM_MONITOR_NAMES,
    ASSUMED_MODES_EVENT_ROOT_TOL,
    ASSUMED_MODES_SUMMARY_NAMES,
    AssumedModesBatch,
    AssumedModesRun,
    assumed_modes_state_at,
    simulate_assumed_modes,
    simulate_assumed_modes_batch,
)
from ._diffrax_compat import resolve_root_finder_tols
from ._events import make_event, retrieval_events, root_tol_for
from ._exported import exported_jit, exports_folder
from ._monitor import (
    FLOOR_REGION_M,
    MONITOR_NAMES,
    N_MONITOR,
    MonitoredSolver,
    RecordingController,
    monitor_values,
    state_norm,
)
from ._schema import HISTORY_NAMES, HISTORY_UNITS, STEP_COLUMNS, SUMMARY_UNITS, summary_to_json
from ._simulate import (
    Carry,
    Result,
    Segment,
    SolverConfig,
    float_leaves_as_arrays,
    inputs_valid,
    simulate,
    simulate_batch,
    solve,
    stack,
)
from ._solvers import GRAD_SOLVERS, SOLVERS, LoopedDopri5, LoopedDopri8, LoopedTsit5, as_solver
from ._status import Status

__all__ = [
    "ASSUMED_MODES_EVENT_ROOT_TOL",
    "ASSUMED_MODES_SUMMARY_NAMES",
    "AM_MONITOR_NAMES",
    "AssumedModesBatch",
    "AssumedModesRun",
    "Carry",
    "FLOOR_REGION_M",
    "GRAD_SOLVERS",
    "HISTORY_NAMES",
    "HISTORY_UNITS",
    "LoopedDopri5",
    "LoopedDopri8",
    "LoopedTsit5",
    "MONITOR_NAMES",
    "MonitoredSolver",
    "N_MONITOR",
    "RecordingController",
    "Result",
    "SOLVERS",
    "STEP_COLUMNS",
    "SUMMARY_UNITS",
    "Segment",
    "SolverConfig",
    "Status",
    "as_solver",
    "assumed_modes_state_at",
    "exported_jit",
    "exports_folder",
    "float_leaves_as_arrays",
    "inputs_valid",
    "make_event",
    "monitor_values",
    "resolve_root_finder_tols",
    "retrieval_events",
    "root_tol_for",
    "simulate",
    "simulate_assumed_modes",
    "simulate_assumed_modes_batch",
    "simulate_batch",
    "solve",
    "stack",
    "state_norm",
    "summary_to_json",
]
