"""One reliability analysis of a sweep spec: FORM design points (gradients through the
solve), their exact margins along the ray, then importance sampling around them through
the sweep machinery (chunks, Parquet store, resume), and plain Monte Carlo on request."""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from ..io import write_bytes_atomic
from ..sweep import ImportanceSampling, SweepSpec, load_spec, run_sweep, standard_normal_draws
from ..sweep.report import load
from ..tuning import GradConfig, Objective
from ..version import source_fingerprint
from ._form import FormSettings, distinct_points, form
from ._margin import exact_margins, failure_indicator, margin_and_gradient
from ._space import standard_space
from ._stats import (
    importance,
    log_mixture_pdf,
    log_std_normal_pdf,
    monte_carlo,
    monte_carlo_equivalent,
    std_normal_sf,
)
from ._subset import SubsetSettings, subset_simulation

RESULT_FORMAT = "tether_jax.reliability/1"

# the exact margin is evaluated along a ray r d from the median: around a converged
# design point u* (d = u*/|u*|) at r = t |u*| for these t ...
RAY_FACTORS = (0.0, 0.5, 0.8, 0.9, 0.95, 1.0, 1.05, 1.1, 1.2, 1.5, 2.0)
# ... and, when FORM did not converge, along its failure direction d = alpha (from the
# gradient at the group's end point) at these radii (standard-normal units)
SEARCH_RADII = (0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 8.0)


@dataclasses.dataclass
class ReliabilitySettings:
    """What one analysis does (all counts >= 0; SI).

    Attributes:
        starts: FORM starts: the median u = 0 and starts - 1 points at |u| =
            start_radius in directions drawn from `seed`.
        start_radius: |u| of the random starts.
        seed: the seed of the random start directions.
        form: the `FormSettings`.
        samples: importance samples (0: FORM only).
        monte_carlo: plain Monte Carlo samples of the spec itself, for comparison (0: none).
        chunk: samples per compiled batch of the sampling runs (None: the spec's).
        subset: run subset simulation with these `SubsetSettings` (None: not run); it
            needs neither FORM nor a failure found by it, so it answers where FORM finds
            no failure region (an upper bound when no level reaches g <= 0).
        objective: the `Objective` whose tension floor and soft-minimum scales define g.
        config: the `GradConfig` of the differentiable solve.  Default: the tuning's
            training tolerances (1e-5, 1e-7) without the slack event: the design point
            lies where the minimum tension is the floor (0.2 N), far from slack, and a
            FORM iterate beyond it that goes slack keeps g < 0 either way; the slack
            event's Newton root find multiplies the compile time of the gradient (of
            the quasi-static model especially: over 10 min measured).

    Raises:
        ValueError: a count out of range.
    """

    starts: int = 4
    start_radius: float = 2.0
    seed: int = 0
    form: FormSettings = dataclasses.field(default_factory=FormSettings)
    samples: int = 1000
    monte_carlo: int = 0
    chunk: int | None = None
    subset: SubsetSettings | None = None
    objective: Objective = dataclasses.field(default_factory=Objective)
    config: GradConfig = dataclasses.field(
        default_factory=lambda: GradConfig(rtol=1e-5, atol=1e-7, slack_event=False)
    )

    def __post_init__(self):
        for k in ("starts", "samples", "monte_carlo", "seed"):
            v = getattr(self, k)
            if not (isinstance(v, int) and v >= (1 if k == "starts" else 0)):
                raise ValueError(
                    f"{k} must be an integer >= {1 if k == 'starts' else 0}, got {v!r}"
                )
        if not (math.isfinite(self.start_radius) and self.start_radius > 0):
            raise ValueError(f"start_radius must be > 0, got {self.start_radius!r}")

    def to_dict(self) -> dict:
        """JSON-ready (the objective's floor and scales, the config's tolerances)."""
        o, c = self.objective, self.config
        return {
            "starts": self.starts,
            "start_radius": self.start_radius,
            "seed": self.seed,
            "form": dataclasses.asdict(self.form),
            "samples": self.samples,
            "monte_carlo": self.monte_carlo,
            "subset": None if self.subset is None else dataclasses.asdict(self.subset),
            "tension_floor_N": float(o.tension_floor),
            "tension_temperature_N": float(o.tension_temperature),
            "tension_window_rad": float(o.tension_window),
            "grad_rtol": float(c.rtol),
            "grad_atol": float(c.atol),
            "clip_sharpness": c.clip_sharpness,
            "slack_event": c.slack_event,
        }


def start_points(dim: int, settings: ReliabilitySettings) -> np.ndarray:
    """The FORM starts: the origin, then random directions at `start_radius`.

    Args:
        dim: the number of random inputs.
        settings: the `ReliabilitySettings`.

    Returns:
        (starts, dim) points.
    """
    rng = np.random.default_rng(np.random.SeedSequence([settings.seed, dim]))
    d = rng.standard_normal((settings.starts - 1, dim))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.concatenate([np.zeros((1, dim)), settings.start_radius * d])


def _ray(space, p, floor: float, rows: int) -> dict:
    """The exact margin along the ray r d from the median, and its first root.

    d = u*/|u*| at r = t |u*| (`RAY_FACTORS`) for a converged point; otherwise d =
    alpha, the failure direction of the gradient at the point, at r in `SEARCH_RADII`.
    The root is the first sign change, by linear interpolation.
    """
    if p.converged and np.linalg.norm(p.u) > 0:
        d = p.u / np.linalg.norm(p.u)
        r = np.asarray(RAY_FACTORS) * np.linalg.norm(p.u)
    else:
        d = p.alpha
        r = np.asarray(SEARCH_RADII)
    g = exact_margins(space, r[:, None] * d[None], floor, rows=rows)["margin"]
    out = {
        "direction": d.tolist(),
        "radii": r.tolist(),
        "margin": [None if not np.isfinite(v) else float(v) for v in g],
        "r_root": None,
    }
    for i in range(len(r) - 1):
        if np.isfinite(g[i]) and np.isfinite(g[i + 1]) and g[i] > 0 >= g[i + 1]:
            out["r_root"] = float(r[i] + (r[i + 1] - r[i]) * g[i] / (g[i] - g[i + 1]))
            break
    return out


def _signed(beta: float, g0: float) -> float:
    return beta if g0 > 0 else -beta


def run_form(spec: SweepSpec, settings: ReliabilitySettings, *, progress: bool = True) -> dict:
    """FORM from several starts (the smooth margin's values and gradients,
    `margin_and_gradient`, shifted onto the exact margin of `exact_margins` wherever
    it converges: `form`'s `exact`), and the exact margin along each design point's ray.

    Args:
        spec: the sweep spec (its gains and other fixed values in `set`).
        settings: the `ReliabilitySettings`.
        progress: print one line per FORM iteration.

    Returns:
        A JSON-ready dict: the inputs, the margin at the median, every start's path and
        end point, and the distinct design points (beta, P_FORM, direction cosines, the
        point in SI, the exact margin along the ray and its root).
    """
    space = standard_space(spec)
    floor = float(settings.objective.tension_floor)
    # the exact margins of FORM and the rays share one compiled forward program
    rows = max(settings.starts, len(RAY_FACTORS), len(SEARCH_RADII))
    fn = margin_and_gradient(space, settings.objective, settings.config, grad_rows=settings.starts)

    def exact(u):
        return exact_margins(space, u, floor, rows=rows)["margin"]

    starts = start_points(space.dim, settings)
    t0 = time.perf_counter()

    def report(it, pts):
        if progress:
            gs = ", ".join(f"{p.g:+.4f}" for p in pts)
            bs = ", ".join(f"{p.beta:.3f}" for p in pts)
            print(
                f"  FORM iteration {it}: g = [{gs}] N, |u| = [{bs}] "
                f"({time.perf_counter() - t0:.0f} s)",
                flush=True,
            )

    pts = form(fn, starts, settings.form, exact=exact, callback=report)
    form_seconds = time.perf_counter() - t0
    g0 = pts[0].history[0]["g_exact"]
    groups = distinct_points(pts, g_scale=g0)
    designs = []
    for grp in groups:
        p = pts[grp[0]]
        beta = _signed(p.beta, g0)
        ray = _ray(space, p, floor, rows)
        exact_beta = None if ray["r_root"] is None else _signed(ray["r_root"], g0)
        designs.append(
            {
                "starts": grp,
                "converged": bool(p.converged),
                "on_exact": bool(p.on_exact),
                "renewals": p.renewals,
                "stop": p.stop,
                "u": p.u.tolist(),
                "g_N": p.g,
                "g_exact_N": p.g_exact,
                "offset_N": p.offset,
                "beta": beta,
                "p_form": std_normal_sf(beta),
                "alpha": dict(zip(space.names, p.alpha.tolist(), strict=True)),
                "point_SI": space.as_dict(np.asarray(space.values(p.u))),
                "ray": ray,
                "beta_exact": exact_beta,
                "p_form_exact": None if exact_beta is None else std_normal_sf(exact_beta),
            }
        )
    return {
        "fields": list(space.names),
        "median_SI": space.as_dict(np.asarray(space.values(np.zeros(space.dim)))),
        "g_median_N": g0,
        "g_soft_at_starts_N": [p.history[0]["g_exact"] - p.history[0]["offset"] for p in pts],
        "starts": [
            {
                "start": p.start.tolist(),
                "u": p.u.tolist(),
                "g_N": p.g,
                "beta": p.beta,
                "converged": bool(p.converged),
                "on_exact": bool(p.on_exact),
                "renewals": p.renewals,
                "stop": p.stop,
                "iterations": p.iterations,
                "exact_evaluations": p.exact_evaluations,
                "history": p.history,
            }
            for p in pts
        ],
        "design_points": designs,
        "several_failure_regions": sum(d["converged"] for d in designs) > 1,
        "gradient_evaluations": sum(p.iterations for p in pts),
        # forward runs: the exact margin at every point FORM evaluated, and along the rays
        "forward_runs": sum(p.exact_evaluations for p in pts) + rows * len(designs),
        "form_seconds": round(form_seconds, 1),
    }


def importance_spec(spec: SweepSpec, designs: list[dict], samples: int) -> SweepSpec:
    """The spec whose draws come from the mixture centred at the design points.

    Its seed is the spec's + 1, so the importance samples are independent of the spec's
    own samples (a plain Monte Carlo of the spec is an independent check).  Components:
    the design points whose ray crosses the exact limit state, each placed at that
    root (r_root d); failing those, the converged points, and then the end points
    that got within half the median's margin of the limit state.  The estimate stays
    unbiased whatever the centres (only its variance depends on them).  Each component
    is weighted by its first-order probability.

    Args:
        spec: the sweep spec.
        designs: `run_form`'s "design_points".
        samples: the number of importance samples.

    Returns:
        The `SweepSpec` with `importance` set.

    Raises:
        ValueError: no design point to centre on.
    """
    names = [k for k in spec.dispersions]
    g0 = designs[0]["ray"]["margin"][0] if designs else None
    near = [d for d in designs if g0 is not None and (g0 <= 0 or d["g_N"] <= 0.5 * g0)]
    for use in (
        [d for d in designs if d["ray"]["r_root"] is not None],
        [d for d in designs if d["converged"]],
        near,
    ):
        if use:
            break
    else:
        raise ValueError("no design point near the limit state: nothing to centre the sampling on")
    centers, weights = [], []
    for d in use:
        r = d["ray"]["r_root"]
        u = np.asarray(d["u"]) if r is None else r * np.asarray(d["ray"]["direction"])
        centers.append({k: float(v) for k, v in zip(names, u, strict=True)})
        beta = d["beta_exact"] if d["beta_exact"] is not None else d["beta"]
        weights.append(max(std_normal_sf(beta), 1e-300))
    return dataclasses.replace(
        spec,
        samples=samples,
        seed=spec.seed + 1,
        importance=ImportanceSampling(centers=tuple(centers), weights=tuple(weights)),
    )


def estimate_from_store(spec: SweepSpec, store, floor: float) -> dict:
    """The failure probability from a sweep store (importance or plain Monte Carlo).

    Args:
        spec: the spec the store was run with (its `importance` gives the density).
        store: the store's folder.
        floor: the tension floor [N].

    Returns:
        {"estimate": `Estimate.to_dict()`, "undetermined": count, "rows": n, "u": (n,
        dim) list, "failed": list} (u and failed for the plots).
    """
    cols, _ = load(store)
    order = np.argsort(cols["sample"])
    cols = {k: v[order] for k, v in cols.items()}
    failed, definite = failure_indicator(cols["status"], cols["min_tension_N"], floor)
    _, u, _ = standard_normal_draws(spec, cols["sample"])
    if spec.importance is None:
        est = monte_carlo(failed[definite])
    else:
        imp = spec.importance
        names = [k for k in spec.dispersions]
        c = np.array([[ci.get(k, 0.0) for k in names] for ci in imp.centers])
        lr = log_std_normal_pdf(u) - log_mixture_pdf(u, c, imp.weights)
        est = importance(failed[definite], lr[definite])
    e = est.to_dict()
    e["monte_carlo_samples_for_same_cov"] = monte_carlo_equivalent(est.p, est.cov)
    return {
        "estimate": e,
        "undetermined": int((~definite).sum()),
        "rows": int(len(failed)),
        "u": u.tolist(),
        "failed": failed.tolist(),
        "min_tension_N": [float(v) for v in cols["min_tension_N"]],
    }


def _with_values(spec: SweepSpec, values: Mapping[str, float] | None) -> SweepSpec:
    if not values:
        return spec
    return dataclasses.replace(spec, set={**spec.set, **values})


# the packages whose code the FORM stage's numbers depend on
_FINGERPRINTED = ("model", "solve", "sweep", "tuning", "reliability")


def code_fingerprint() -> str:
    """A hash of the code behind a FORM stage: the sources of the layers it runs and the
    versions of JAX and diffrax (`version.source_fingerprint`).  `analyze` reuses
    out/form.json only under the same one, so a changed margin, model or FORM (an
    upgrade, a local edit) is recomputed.

    Returns:
        A hex digest (16 characters).
    """
    return source_fingerprint(_FINGERPRINTED, ("jax", "diffrax"))[:16]


def analyze(
    spec,
    out,
    *,
    values: Mapping[str, float] | None = None,
    settings: ReliabilitySettings | None = None,
    label: str | None = None,
    progress: bool = True,
) -> dict:
    """A whole analysis into the folder `out` (resumable).

    FORM (`run_form`) unless out/form.json holds a finished one for the same inputs;
    then the importance samples into the store out/importance (resumed where it
    stopped), and plain Monte Carlo into out/monte_carlo when asked.  The result goes to
    out/result.json.

    Args:
        spec: a `SweepSpec` or a TOML spec's path.
        out: the output folder.
        values: {field: value} set on top of the spec's `set` (e.g. tuned gains).
        settings: the `ReliabilitySettings`.
        label: a name for the report (default: the spec's scenario).
        progress: progress lines and bars.

    Returns:
        The result dict (also written to out/result.json).

    Raises:
        SweepSpecError: an invalid spec, or one with a grid dispersion.
        ValueError: invalid settings, or a margin that is not finite at a start.
    """
    spec = load_spec(spec) if isinstance(spec, str | Path) else spec
    spec = _with_values(spec, values)
    settings = settings or ReliabilitySettings()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    floor = float(settings.objective.tension_floor)
    key = {
        "spec": spec.identity(),
        "settings": {
            **settings.to_dict(),
            "samples": None,
            "monte_carlo": None,
            "subset": None,
        },
        "code": code_fingerprint(),
    }
    form_path = out / "form.json"
    fr = None
    if form_path.exists():
        old = json.loads(form_path.read_text())
        if old.get("key") == key:
            fr = old["form"]
            if progress:
                print(f"FORM: reusing {form_path}", flush=True)
    if fr is None:
        if progress:
            print(
                f"FORM: {settings.starts} starts, {len(spec.dispersions)} random inputs", flush=True
            )
        fr = run_form(spec, settings, progress=progress)
        write_bytes_atomic(form_path, json.dumps({"key": key, "form": fr}, indent=1).encode())
    result = {
        "format": RESULT_FORMAT,
        "label": label or spec.scenario,
        "scenario": spec.scenario,
        "spec": spec.to_dict(),
        "settings": settings.to_dict(),
        "form": fr,
    }
    try:
        ispec = importance_spec(spec, fr["design_points"], max(settings.samples, 1))
    except ValueError:
        ispec = None
        r_max = max(max(d["ray"]["radii"]) for d in fr["design_points"])
        result["importance"] = {
            "skipped": (
                f"no failure found: the exact margin stays > 0 along the rays of all "
                f"{len(fr['design_points'])} design directions out to |u| = {r_max:g}, and "
                f"no FORM end point came near the limit state"
            ),
            "searched_radius": r_max,
            # what a planar limit state at that distance would give: a statement about the
            # directions searched, not an estimate
            "p_form_at_searched_radius": std_normal_sf(r_max),
        }
        if progress:
            print(f"importance sampling skipped: {result['importance']['skipped']}", flush=True)
    if settings.samples and ispec is not None:
        t = time.perf_counter()
        run = run_sweep(ispec, out / "importance", chunk=settings.chunk, progress=progress)
        r = estimate_from_store(ispec, out / "importance", floor)
        r["spec"] = ispec.importance.to_dict()
        r["seconds"] = round(time.perf_counter() - t, 1) if run.computed else None
        result["importance"] = r
    if settings.monte_carlo:
        mspec = dataclasses.replace(spec, samples=settings.monte_carlo)
        t = time.perf_counter()
        run = run_sweep(mspec, out / "monte_carlo", chunk=settings.chunk, progress=progress)
        r = estimate_from_store(mspec, out / "monte_carlo", floor)
        r["seconds"] = round(time.perf_counter() - t, 1) if run.computed else None
        result["monte_carlo"] = r
    if settings.subset is not None:
        result["subset"] = run_subset(spec, settings, out / "subset.json", progress=progress)
    write_bytes_atomic(out / "result.json", json.dumps(result, indent=1).encode())
    return result


def run_subset(spec: SweepSpec, settings: ReliabilitySettings, path, *, progress=True) -> dict:
    """Subset simulation of the exact margin (`subset_simulation` on `exact_margins`),
    checkpointed to `path` after every level and resumed from it.

    Every batch is one compiled program of N p0 rows (level 0's N points in N p0-row
    pieces), over every device.

    Args:
        spec: the sweep spec (with the values already set).
        settings: the `ReliabilitySettings` (its `subset` must be set).
        path: the checkpoint (JSON); a finished one with the same key is reused.
        progress: one line per level.

    Returns:
        A JSON-ready dict: the `SubsetResult` fields, the wall time, the plain Monte Carlo
        samples for the same CoV (the conservative one), and the lowest level's samples
        summarized (mean direction, the lowest-margin point in SI).
    """
    s = settings.subset
    space = standard_space(spec)
    floor = float(settings.objective.tension_floor)
    key = {
        "spec": spec.identity(),
        "floor": floor,
        "subset": dataclasses.asdict(s),
        "code": code_fingerprint(),
    }
    path = Path(path)
    old = json.loads(path.read_text()) if path.exists() else None
    if old is not None and old.get("key") != key:
        old = None
    if old is not None and "result" in old:
        if progress:
            print(f"subset simulation: reusing {path}", flush=True)
        return old["result"]
    rows = max(s.chains, 2)

    def margin(u):
        u = np.asarray(u)
        parts = [
            exact_margins(space, u[i : i + rows], floor, rows=rows)["margin"]
            for i in range(0, len(u), rows)
        ]
        return np.concatenate(parts)

    t0 = time.perf_counter()
    spent = old["seconds"] if old is not None else 0.0

    def checkpoint(state):
        body = {"key": key, "state": state, "seconds": spent + time.perf_counter() - t0}
        write_bytes_atomic(path, json.dumps(body).encode())

    def report(level, b, p):
        if progress:
            print(
                f"  subset level {level}: threshold {b:+.4f} N, P(g <= threshold) ~ {p:.3g} "
                f"({time.perf_counter() - t0:.0f} s)",
                flush=True,
            )

    if progress:
        print(
            f"subset simulation: {s.samples} samples per level, p0 = {s.p0}, at most "
            f"{s.max_levels} levels, {space.dim} random inputs",
            flush=True,
        )
    res = subset_simulation(
        margin,
        space.dim,
        s,
        state=None if old is None else old["state"],
        checkpoint=checkpoint,
        callback=report,
    )
    out = res.to_dict()
    out["seconds"] = round(spent + time.perf_counter() - t0, 1)
    out["monte_carlo_samples_for_same_cov"] = monte_carlo_equivalent(res.p, res.cov_conservative)
    u_last = np.asarray(res.samples[-1]["u"])
    g_last = np.array([np.inf if v is None else v for v in res.samples[-1]["g"]])
    lowest = int(np.argmin(g_last))
    mean = u_last.mean(axis=0)
    norm = np.linalg.norm(mean)
    out["last_level"] = {
        "mean_u": mean.tolist(),
        "mean_radius": float(norm),
        "direction": dict(zip(space.names, (mean / max(norm, 1e-300)).tolist(), strict=True)),
        "lowest_margin_N": float(g_last[lowest]),
        "lowest_point_SI": space.as_dict(np.asarray(space.values(u_last[lowest]))),
        "lowest_radius": float(np.linalg.norm(u_last[lowest])),
    }
    write_bytes_atomic(
        path,
        json.dumps({"key": key, "state": None, "result": out, "seconds": out["seconds"]}).encode(),
    )
    if progress:
        what = "upper estimate (no failure reached)" if res.bound else "estimate"
        print(
            f"subset simulation: {what} P = {res.p:.3g} [{res.low:.3g}, {res.high:.3g}], "
            f"{res.evaluations} retrievals",
            flush=True,
        )
    return out
