"""The outputs of a retrieval, named once: the summary's keys with their units (the sweep's
Parquet columns and their `units` metadata), the history's rows, the step counters, and
the JSON form of a summary (`summary_to_json`: the CLI, summary.json, the report)."""

from __future__ import annotations

import numpy as np

from ._status import Status

# summary keys (SI) and their units, in the order of a sweep's Parquet columns
SUMMARY_UNITS = {
    "retrieval_time_s": "s",
    "retrieval_angle_rad": "rad",
    "orbits": "-",
    "final_length_m": "m",
    "impulse_alpha_Ns": "N s",
    "impulse_gamma_Ns": "N s",
    "impulse_c_Ns": "N s",
    "impulse_total_Ns": "N s",
    "min_tension_N": "N",
    "min_tension_length_m": "m",
    "min_tension_below_3km_N": "N",
    "mean_tension_below_3km_N": "N",
    "slack_length_m": "m",
    "max_abs_alpha_minus_pi_rad": "rad",
    "max_abs_gamma_rad": "rad",
    "max_A_amplitude": "-",
    "max_B_amplitude": "-",
    "final_abs_alpha_minus_pi_rad": "rad",
    "final_abs_gamma_rad": "rad",
    "final_rate_norm": "1/rad",
    "max_tension_below_3km_N": "N",
    "handover_length_m": "m",  # the quasi-static model's two-phase solve only
}


STEP_COLUMNS = ("num_steps", "num_accepted_steps", "num_rejected_steps")


_MODES = ("A1", "A2", "B1", "B2", "C1", "C2")


_OUTPUT_ROWS = (
    "L",
    "T_alpha",
    "T_gamma",
    "T_c",
    "tension_shuttle",
    "tension_subsatellite",
    "tension_swing_shuttle",
    "tension_swing_subsatellite",
)


# the rows of Result.history, in order (also sizes the sweep's memory estimate)
HISTORY_NAMES = ("theta", "t", "L", "alpha_minus_pi", "gamma", *_MODES, *_OUTPUT_ROWS[1:])
# their units (history.csv's header)
HISTORY_UNITS = {
    "theta": "rad",
    "t": "s",
    "L": "m",
    "alpha_minus_pi": "rad",
    "gamma": "rad",
    **{n: "-" for n in _MODES},
    **{n: "N" for n in _OUTPUT_ROWS[1:]},
}
assert tuple(HISTORY_UNITS) == HISTORY_NAMES


def summary_to_json(result) -> dict:
    """The summary of a single (unbatched) `Result` as plain JSON-ready values.

    SI; angles in degrees where the key says so.  Non-finite values (e.g. after a solver
    failure, or no sample below 3 km, `_monitor.FLOOR_REGION_M`) become None (JSON null).

    Args:
        result: an unbatched `Result`.

    Returns:
        A dict of floats, None, ints, the status key and the nested "impulse_Ns" dict.
    """
    nan_to_none = lambda x: x if np.isfinite(x) else None  # noqa: E731
    s = {k: nan_to_none(float(np.asarray(v))) for k, v in result.summary.items()}
    deg = lambda x: None if x is None else float(np.degrees(x))  # noqa: E731
    status = Status(int(np.asarray(result.status)))
    return {
        "status": status.name.lower(),
        "retrieval_time_s": s["retrieval_time_s"],
        "orbits": s["orbits"],
        "impulse_Ns": {
            "alpha": s["impulse_alpha_Ns"],
            "gamma": s["impulse_gamma_Ns"],
            "c": s["impulse_c_Ns"],
            "total": s["impulse_total_Ns"],
        },
        "min_tension_N": s["min_tension_N"],
        "min_tension_length_m": s["min_tension_length_m"],
        "min_tension_below_3km_N": s["min_tension_below_3km_N"],
        "mean_tension_below_3km_N": s["mean_tension_below_3km_N"],
        "max_tension_below_3km_N": s["max_tension_below_3km_N"],
        "slack_length_m": s["slack_length_m"],
        "max_abs_alpha_minus_pi_deg": deg(s["max_abs_alpha_minus_pi_rad"]),
        "max_abs_gamma_deg": deg(s["max_abs_gamma_rad"]),
        "final_abs_alpha_minus_pi_deg": deg(s["final_abs_alpha_minus_pi_rad"]),
        "final_abs_gamma_deg": deg(s["final_abs_gamma_rad"]),
        "final_length_m": s["final_length_m"],
        "steps": int(np.asarray(result.stats["num_steps"])),
    }
