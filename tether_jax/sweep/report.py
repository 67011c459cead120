"""Report of a sweep store: outcome statistics, worst cases with their inputs, and plots.

`write_report(store)` writes into `store/_report/` (the "_" keeps it out of the Parquet
dataset): `report.md`, `summary.json`, `histograms.png`, `impulse_vs_min_tension.png`
and `map.png` (two dispersed inputs coloured by an outcome).  Probabilities are over
the simulated samples (INVALID_INPUT excluded) with a Wilson 95 % interval; quantiles of
impulse, time and tension are over the samples that reached the final length.  When more
than `sweep.INVALID_WARN_FRACTION` of the rows are INVALID_INPUT, report.md opens with a
warning saying how many.  A damaged store (a part failing its checksum) is refused with
one line naming the parts (`sweep.store.StoreError`); re-running the sweep repairs it.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..io import write_bytes_atomic
from ..plots import figure_for_file
from ..solve import SUMMARY_UNITS, Status
from ._loop import INVALID_WARN_FRACTION
from .store import read_results, table_metadata

QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95, 0.99)
QUANTITIES = (  # column, label, unit, factor from SI
    ("impulse_total_Ns", "total impulse", "N s", 1.0),
    ("impulse_alpha_Ns", "impulse T_alpha", "N s", 1.0),
    ("impulse_gamma_Ns", "impulse T_gamma", "N s", 1.0),
    ("impulse_c_Ns", "impulse T_c", "N s", 1.0),
    ("retrieval_time_s", "retrieval time", "h", 1 / 3600.0),
    ("min_tension_N", "minimum tension", "N", 1.0),
    ("min_tension_length_m", "length at minimum tension", "m", 1.0),
    ("max_abs_alpha_minus_pi_rad", "peak |alpha - pi|", "deg", 180 / math.pi),
    ("max_abs_gamma_rad", "peak |gamma|", "deg", 180 / math.pi),
    ("max_A_amplitude", "peak out-of-plane amplitude |A|", "-", 1.0),
    ("max_B_amplitude", "peak in-plane amplitude |B|", "-", 1.0),
)
STATUS_COLORS = {s.key: s.color for s in Status}  # the plots' colours (`Status.color`)


class ReportError(ValueError):
    """The results cannot be reported (e.g. an unknown column was asked for)."""


def load(path) -> tuple[dict, dict]:
    """Load the results of a store folder or Parquet file.

    Args:
        path: a store's folder, or a Parquet file.

    Returns:
        (columns, metadata): {name: numpy array} (string columns as object arrays) and
        the sweep metadata (`store.table_metadata`).

    Raises:
        StoreError: the results cannot be read (`store.read_results`).
    """
    import pyarrow as pa

    table = read_results(path)
    meta = table_metadata(table)
    cols = {}
    for name in table.column_names:
        c = table.column(name)
        if pa.types.is_string(c.type):
            cols[name] = np.asarray(c.to_pylist(), dtype=object)
        else:
            cols[name] = c.to_numpy(zero_copy_only=False)
    return cols, meta


def wilson(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion k/n.

    Args:
        k: the successes.
        n: the trials.
        z: the standard normal quantile of the interval (default: 95 %).

    Returns:
        (low, high), clipped to [0, 1] (exactly 0 for k = 0, 1 for k = n); (NaN, NaN)
        for n = 0.
    """
    if n == 0:
        return (math.nan, math.nan)
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (0.0 if k == 0 else max(0.0, c - h), 1.0 if k == n else min(1.0, c + h))


def statistics(cols: dict, inputs: list[str], worst: int = 5) -> dict:
    """The summary statistics of a sweep (JSON-ready; SI unless a unit says otherwise).

    Args:
        cols: the columns, as from `load`.
        inputs: the dispersed fields.
        worst: the rows of each worst-case table.

    Returns:
        A dict: samples, simulated, status_counts, invalid_fraction, p_slack and
        p_failure (over the simulated samples) with their Wilson 95 % intervals
        (p_slack_ci95, p_failure_ci95),
        the `QUANTITIES` quantiles over the samples that reached the final length and
        over all simulated ones, the range of each input, and the worst cases.
    """
    status = np.asarray(cols["status"])
    n = len(status)
    simulated = status != Status.INVALID_INPUT
    n_sim = int(simulated.sum())
    counts = {s.key: int(np.sum(status == s)) for s in Status}
    k_slack = counts["slack"]
    k_fail = counts["solver_failure"] + counts["incomplete"]
    reached = status == Status.REACHED_FINAL_LENGTH
    return {
        "samples": n,
        "simulated": n_sim,
        "status_counts": counts,
        "invalid_fraction": counts["invalid_input"] / n if n else 0.0,
        "p_slack": k_slack / n_sim if n_sim else math.nan,
        "p_slack_ci95": wilson(k_slack, n_sim),
        "p_failure": k_fail / n_sim if n_sim else math.nan,
        "p_failure_ci95": wilson(k_fail, n_sim),
        "quantiles_reached": _quantiles(cols, reached),
        "quantiles_simulated": _quantiles(cols, simulated),
        "inputs": {k: _range(cols[k]) for k in inputs if k in cols},
        "worst": _worst_cases(cols, inputs, worst),
    }


def invalid_note(stats: dict) -> str | None:
    """One line when more than `INVALID_WARN_FRACTION` of the samples are invalid.

    Args:
        stats: the statistics, as from `statistics`.

    Returns:
        The warning, or None.
    """
    fraction = stats.get("invalid_fraction", 0.0)
    if fraction <= INVALID_WARN_FRACTION:
        return None
    k, n = stats["status_counts"]["invalid_input"], stats["samples"]
    return (
        f"{k:,} of {n:,} samples ({fraction:.1%}) are invalid_input (more "
        f"than {INVALID_WARN_FRACTION:.0%}): their drawn values fail validation and were not "
        f"simulated (the 'error' column says why); the statistics cover the "
        f"{stats['simulated']:,} simulated samples only"
    )


def _quantiles(cols, mask):
    out = {}
    for key, label, unit, factor in QUANTITIES:
        if key not in cols:
            continue
        v = np.asarray(cols[key], dtype=float)[mask] * factor
        v = v[np.isfinite(v)]
        row = {"label": label, "unit": unit, "n": int(len(v))}
        if len(v):
            row.update({f"q{round(q * 100):02d}": float(np.quantile(v, q)) for q in QUANTILES})
            row.update(mean=float(v.mean()), min=float(v.min()), max=float(v.max()))
        out[key] = row
    return out


def _range(v):
    v = np.asarray(v, dtype=float)
    v = v[np.isfinite(v)]
    if not len(v):
        return {}
    return {
        "min": float(v.min()),
        "median": float(np.median(v)),
        "max": float(v.max()),
        "mean": float(v.mean()),
        "std": float(v.std()),
    }


def _rows(cols, idx, inputs, extra):
    out = []
    for i in idx:
        r = {"sample": int(cols["sample"][i]), "status": str(cols["status_name"][i])}
        for k in extra + inputs:
            if k not in cols:
                continue
            v = cols[k][i]
            r[k] = (
                None
                if v is None or (isinstance(v, float) and not math.isfinite(v))
                else (v.item() if hasattr(v, "item") else v)
            )
        out.append(r)
    return out


def _worst_cases(cols, inputs, k):
    status = np.asarray(cols["status"])
    imp = np.asarray(cols["impulse_total_Ns"], dtype=float)
    tmin = np.asarray(cols["min_tension_N"], dtype=float)
    reached = np.flatnonzero((status == Status.REACHED_FINAL_LENGTH) & np.isfinite(imp))
    sim = np.flatnonzero(np.isfinite(tmin))
    slack = np.flatnonzero(status == Status.SLACK)
    slack_len = np.asarray(cols["slack_length_m"], dtype=float)
    failed = np.flatnonzero(
        np.isin(
            status,
            [Status.SOLVER_FAILURE, Status.INCOMPLETE, Status.INVALID_INPUT],
        )
    )
    return {
        "highest_impulse": _rows(
            cols,
            reached[np.argsort(-imp[reached], kind="stable")][:k],
            inputs,
            ["impulse_total_Ns", "retrieval_time_s"],
        ),
        "lowest_min_tension": _rows(
            cols,
            sim[np.argsort(tmin[sim], kind="stable")][:k],
            inputs,
            ["min_tension_N", "min_tension_length_m"],
        ),
        "earliest_slack": _rows(
            cols,
            slack[np.argsort(-slack_len[slack], kind="stable")][:k],
            inputs,
            ["slack_length_m"],
        ),
        "failed": _rows(cols, failed[:k], inputs, ["error", "num_steps", "final_length_m"]),
    }


# ---- plots ---------------------------------------------------------------------------


def _status_scatter(ax, x, y, names, **kw):
    for name, color in STATUS_COLORS.items():
        m = (names == name) & np.isfinite(x) & np.isfinite(y)
        if m.any():
            ax.scatter(x[m], y[m], s=12, color=color, label=f"{name} ({m.sum()})", **kw)


def plot_histograms(cols, path):
    """Save four outcome histograms (total impulse, retrieval time, minimum tension, peak
    |alpha - pi|) of the reached and slack samples.

    Args:
        cols: the columns, as from `load`.
        path: the PNG file to write.
    """
    fig = figure_for_file(figsize=(10, 7), layout="constrained")
    axes = fig.subplots(2, 2)
    status = np.asarray(cols["status"])
    panels = (
        ("impulse_total_Ns", "total impulse [N s]", 1.0),
        ("retrieval_time_s", "retrieval time [h]", 1 / 3600.0),
        ("min_tension_N", "minimum tension [N]", 1.0),
        ("max_abs_alpha_minus_pi_rad", r"peak $|\alpha-\pi|$ [deg]", 180 / math.pi),
    )
    for ax, (key, label, f) in zip(axes.flat, panels, strict=True):
        v = np.asarray(cols[key], dtype=float) * f
        groups = [
            ("reached", status == Status.REACHED_FINAL_LENGTH, Status.REACHED_FINAL_LENGTH.color),
            ("slack", status == Status.SLACK, Status.SLACK.color),
        ]
        finite = v[np.isfinite(v)]
        nb = int(np.clip(2 * np.sqrt(len(finite)), 5, 40))
        bins = np.histogram_bin_edges(finite, bins=nb) if len(finite) else 10
        for name, m, color in groups:
            w = v[m & np.isfinite(v)]
            if len(w):
                ax.hist(w, bins=bins, color=color, alpha=0.7, label=f"{name} ({len(w)})")
        ax.set_xlabel(label)
        ax.set_ylabel("samples")
        ax.legend(fontsize=8)
    fig.savefig(path, dpi=110)


def plot_impulse_vs_tension(cols, path):
    """Save the total impulse against the minimum tension, one colour per status.

    Args:
        cols: the columns, as from `load`.
        path: the PNG file to write.
    """
    fig = figure_for_file(figsize=(7, 5), layout="constrained")
    ax = fig.subplots()
    _status_scatter(
        ax,
        np.asarray(cols["min_tension_N"], dtype=float),
        np.asarray(cols["impulse_total_Ns"], dtype=float),
        np.asarray(cols["status_name"]),
    )
    ax.set_xlabel("minimum tension [N]")
    ax.set_ylabel("total impulse [N s]")
    ax.axvline(0.0, color="k", lw=0.8, ls=":")
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=110)


def plot_map(cols, x, y, color, path):
    """Save the samples in the (x, y) plane of two inputs, coloured by an outcome.

    Dots for the samples that reached the final length, crosses for slack ones (their
    value at the slack stop), grey for failed and invalid ones.

    Args:
        cols: the columns, as from `load`.
        x: the column on the horizontal axis.
        y: the column on the vertical axis.
        color: the outcome column colouring the points.
        path: the PNG file to write.
    """
    import matplotlib.colors as mcolors

    fig = figure_for_file(figsize=(7, 5.5), layout="constrained")
    ax = fig.subplots()
    xs, ys = (np.asarray(cols[k], dtype=float) for k in (x, y))
    c = np.asarray(cols[color], dtype=float)
    status = np.asarray(cols["status"])
    ok = (status == Status.REACHED_FINAL_LENGTH) & np.isfinite(c)
    slack = (status == Status.SLACK) & np.isfinite(c)
    shown = ok | slack
    norm = mcolors.Normalize(*(np.nanmin(c[shown]), np.nanmax(c[shown]))) if shown.any() else None
    sc = None
    for m, marker, label in ((ok, "o", "reached"), (slack, "x", "slack")):
        if m.any():
            sc = ax.scatter(
                xs[m],
                ys[m],
                c=c[m],
                norm=norm,
                cmap="viridis",
                s=22,
                marker=marker,
                label=f"{label} ({m.sum()})",
            )
    if sc is not None:
        unit = SUMMARY_UNITS.get(color, "")
        fig.colorbar(sc, ax=ax, label=f"{color} [{unit}]" if unit else color)
    rest = ~shown
    if rest.any():
        ax.scatter(
            xs[rest],
            ys[rest],
            marker=".",
            color="tab:gray",
            s=20,
            label=f"failed/invalid/no value ({rest.sum()})",
        )
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=110)


# ---- Markdown ------------------------------------------------------------------------


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool | np.bool_):
        return str(bool(v))
    if isinstance(v, int | np.integer):
        return f"{int(v):,}"
    if isinstance(v, float | np.floating):
        v = float(v)
        if not math.isfinite(v):
            return "-"
        return f"{v:.4g}"
    return str(v).replace("|", "\\|").replace("\n", " ")


def _table(header, rows) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_fmt(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def _model_line(spec: dict) -> str:
    """Which tether model the samples ran on (the spec's `modes`)."""
    opts = spec.get("options") or {}
    extra = f", options {opts}" if opts else ""
    if spec.get("modes"):
        n, p = spec["modes"].split("x")
        return (
            f"Model: the assumed-modes tether, {n} transverse modes per plane and {p} "
            f'longitudinal (`modes = "{spec["modes"]}"`, docs/modes.md){extra}.'
        )
    return f"Model: the paper's A1-A8{extra}."


def render(stats: dict, meta: dict, figures: dict, inputs: list[str]) -> str:
    """The Markdown of report.md.

    Args:
        stats: the statistics, as from `statistics`.
        meta: the sweep metadata, as from `load`.
        figures: {caption: file name} of the figures to include.
        inputs: the dispersed fields.

    Returns:
        The Markdown text.
    """
    spec = meta.get("spec", {})
    versions = meta.get("versions", {})
    st = stats["status_counts"]
    n, n_sim = stats["samples"], stats["simulated"]
    lo, hi = stats["p_slack_ci95"]
    flo, fhi = stats["p_failure_ci95"]
    out = [
        f"# Sweep report: {spec.get('scenario', '?')}, {n:,} samples",
        "",
        f"Seed {spec.get('seed')}, spec hash `{str(meta.get('spec_hash', ''))[:16]}`, "
        f"tether_jax {versions.get('tether_jax', '?')}, jax {versions.get('jax', '?')}.",
        "",
        _model_line(spec),
        "",
        *([f"> **Warning:** {note}", ""] if (note := invalid_note(stats)) else []),
        "## Outcomes",
        "",
        _table(
            ["status", "samples", "fraction"],
            [[k, v, v / n if n else math.nan] for k, v in st.items()],
        ),
        "",
        f"* P(slack) = {_fmt(stats['p_slack'])} (95 % Wilson interval {_fmt(lo)} - "
        f"{_fmt(hi)}) over {n_sim:,} simulated samples.",
        f"* P(solver failure or incomplete) = {_fmt(stats['p_failure'])} "
        f"({_fmt(flo)} - {_fmt(fhi)}).",
        "",
    ]
    qh = [f"{round(q * 100)} %" for q in QUANTILES]
    for which, title in (
        ("quantiles_reached", "the samples that reached the final length"),
        (
            "quantiles_simulated",
            "all simulated samples (values at their end: slack, failure or final length)",
        ),
    ):
        rows = []
        for key, q in stats[which].items():
            values = [q.get(f"q{round(x * 100):02d}") for x in QUANTILES] + [q.get("max")]
            rows.append([f"{q['label']} (`{key}`)", q["unit"], q["n"]] + values)
        out += [
            f"## Quantiles over {title}",
            "",
            _table(["quantity", "unit", "n"] + qh + ["max"], rows),
            "",
        ]
    out += ["## Dispersed inputs (SI)", ""]
    disp = spec.get("dispersions", {})
    rows = []
    for k in inputs:
        d = disp.get(k, {})
        law = ", ".join(f"{a}={_fmt(b)}" for a, b in d.items() if a != "dist")
        r = stats["inputs"].get(k, {})
        rows.append([k, d.get("dist", "?"), law, r.get("min"), r.get("median"), r.get("max")])
    out += [_table(["field", "dist", "parameters", "min", "median", "max"], rows), ""]
    titles = {
        "highest_impulse": "Highest total impulse (reached)",
        "lowest_min_tension": "Lowest minimum tension",
        "earliest_slack": "Earliest slack (largest slack length)",
        "failed": "Failed or invalid samples",
    }
    out += ["## Worst cases", ""]
    for key, title in titles.items():
        rows = stats["worst"][key]
        out += [f"### {title}", ""]
        if not rows:
            out += ["None.", ""]
            continue
        header = list(rows[0])
        out += [_table(header, [[r[h] for h in header] for r in rows]), ""]
    out += ["## Figures", ""]
    for caption, name in figures.items():
        out += [f"![{caption}]({name})", ""]
    return "\n".join(out)


def write_report(
    path,
    out=None,
    *,
    x: str | None = None,
    y: str | None = None,
    color: str = "impulse_total_Ns",
    worst: int = 5,
) -> Path:
    """Write report.md, summary.json and the PNGs of a sweep store (or Parquet file).

    Args:
        path: a store's folder, or a Parquet file.
        out: the report's folder (default: path/_report; for a single Parquet file
            `_<file stem>_report` beside it).
        x: the first input of the map (default: the first dispersed field not given).
        y: the second input of the map (default likewise).
        color: the outcome column colouring the map.
        worst: the rows of each worst-case table.

    Returns:
        The path of report.md.

    Raises:
        ReportError: (one line) `x`, `y` or `color` is not a column, or `out` cannot be
            created or written.
        StoreError: the store is damaged or cannot be read.
    """
    return write_report_and_statistics(path, out, x=x, y=y, color=color, worst=worst)[0]


def write_report_and_statistics(
    path, out=None, *, x=None, y=None, color="impulse_total_Ns", worst=5
):
    """`write_report`, also returning the statistics.

    Args:
        path: as in `write_report`.
        out: as in `write_report`.
        x: as in `write_report`.
        y: as in `write_report`.
        color: as in `write_report`.
        worst: as in `write_report`.

    Returns:
        (the path of report.md, the statistics as from `statistics`).

    Raises:
        ReportError: as in `write_report`.
        StoreError: as in `write_report`.
    """
    path = Path(path)
    cols, meta = load(path)
    inputs = [k for k in meta.get("inputs", []) if k in cols]
    for name, v in (("x", x), ("y", y), ("color", color)):
        if v is not None and v not in cols:
            raise ReportError(f"--{name}: unknown column {v!r}; columns: {', '.join(cols)}")
    if out is None:  # "_" keeps the report out of the Parquet dataset
        out = path / "_report" if path.is_dir() else path.with_name(f"_{path.stem}_report")
    out = Path(out)
    try:  # before any statistics or plot
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise _cannot_write(out, e) from None
    stats = statistics(cols, inputs, worst)
    axes = [a for a in (x, y) if a is not None]
    axes += [k for k in inputs if k not in axes][: 2 - len(axes)]
    try:
        _write_files(out, cols, meta, stats, inputs, axes, color)
    except OSError as e:
        raise _cannot_write(out, e) from None
    return out / "report.md", stats


def _cannot_write(out: Path, e: OSError) -> ReportError:
    return ReportError(
        f"{out}: cannot write the report there ({e.strerror or e}); choose another --out"
    )


def _write_files(out: Path, cols, meta, stats, inputs, axes, color) -> None:
    """The PNGs, report.md and summary.json into the folder `out`."""
    figures = {
        "Outcome histograms": "histograms.png",
        "Total impulse against minimum tension": "impulse_vs_min_tension.png",
    }
    plot_histograms(cols, out / "histograms.png")
    plot_impulse_vs_tension(cols, out / "impulse_vs_min_tension.png")
    if len(axes) == 2:
        plot_map(cols, axes[0], axes[1], color, out / "map.png")
        figures[f"{axes[1]} against {axes[0]}, coloured by {color}"] = "map.png"
    md = render(stats, meta, figures, inputs)
    write_bytes_atomic(out / "report.md", md.encode())
    text = json.dumps(_clean(stats), indent=1, allow_nan=False) + "\n"
    write_bytes_atomic(out / "summary.json", text.encode())


def _clean(v):
    """JSON-ready: numpy scalars to Python, non-finite floats to None, tuples to lists."""
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v
