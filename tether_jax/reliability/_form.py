"""FORM: the most probable failure point u* (min |u| subject to g(u) = 0) by the improved
Hasofer-Lind-Rackwitz-Fiessler iteration, for a batch of starts evaluated together."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ._stats import std_normal_sf


@dataclass
class FormSettings:
    """Stopping rules and the step control of `form`.

    Attributes:
        max_iterations: evaluations of g and its gradient per start, at most (>= 1).
        tol_g: converged when |g(u)| <= tol_g (in the units of g) ...
        tol_direction: ... and 1 - |cos(u, grad g)| <= tol_direction (u parallel to the
            normal of the limit state, the optimality condition of min |u|).
        max_halvings: step halvings of the merit line search per iteration.
        merit_factor: c = merit_factor |u| / |grad g| (at least 1 / |grad g|) in the merit
            function m(u) = |u|^2 / 2 + c |g(u)| of Zhang and Der Kiureghian (1997), the
            iHL-RF step control (> 1 makes the HL-RF direction a descent direction).
        max_step: the step |u_new - u| is shortened to at most this (standard-normal
            units; a first step from a linearization far from the limit state does not
            jump to absurd inputs).

    Raises:
        ValueError: a value out of range.
    """

    max_iterations: int = 12
    tol_g: float = 1e-3
    tol_direction: float = 1e-3
    max_halvings: int = 4
    merit_factor: float = 2.0
    max_step: float = 3.0

    def __post_init__(self):
        if not (isinstance(self.max_iterations, int) and self.max_iterations >= 1):
            raise ValueError(f"max_iterations must be an integer >= 1, got {self.max_iterations!r}")
        for k in ("tol_g", "tol_direction", "merit_factor", "max_step"):
            v = getattr(self, k)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"{k} must be a finite number > 0, got {v!r}")
        if not (isinstance(self.max_halvings, int) and self.max_halvings >= 0):
            raise ValueError(f"max_halvings must be an integer >= 0, got {self.max_halvings!r}")


@dataclass
class FormPoint:
    """The result of one start.

    Attributes:
        start: the starting point u0.
        u: the last accepted point (the design point u* when `converged`).
        g: g(u).
        grad: grad g at u.
        converged: both stopping rules held.
        iterations: evaluations spent on this start.
        history: per accepted point: {"u", "g", "beta"} (JSON-ready).
    """

    start: np.ndarray
    u: np.ndarray
    g: float
    grad: np.ndarray
    converged: bool
    iterations: int
    history: list = field(default_factory=list)

    @property
    def beta(self) -> float:
        """|u| of the last accepted point: the reliability index beta = |u*| when the
        median (u = 0) is safe (`analysis` signs it when it is not)."""
        return float(np.linalg.norm(self.u))

    @property
    def alpha(self) -> np.ndarray:
        """The direction cosines alpha = -grad g / |grad g| at u* (importance of each input:
        alpha_i^2 sums to 1; u* = beta alpha at convergence)."""
        n = np.linalg.norm(self.grad)
        return -self.grad / n if n > 0 else np.zeros_like(self.grad)

    @property
    def p_form(self) -> float:
        """Phi(-beta), the first-order failure probability of this design point."""
        return std_normal_sf(self.beta)


def hlrf_direction(u, g, grad, max_step: float):
    """The HL-RF step d = u_new - u towards the foot of the linearized limit state.

    u_new = ((grad . u - g) / |grad|^2) grad (Hasofer-Lind, Rackwitz-Fiessler), the
    step shortened to at most max_step.

    Args:
        u: (k, dim) points.
        g: (k,) g(u).
        grad: (k, dim) its gradients.
        max_step: the largest |d|.

    Returns:
        (k, dim) steps d.
    """
    n2 = np.maximum(np.sum(grad * grad, axis=-1), 1e-300)
    u_new = ((np.sum(grad * u, axis=-1) - g) / n2)[:, None] * grad
    d = u_new - u
    size = np.linalg.norm(d, axis=-1)
    return d * np.minimum(1.0, max_step / np.maximum(size, 1e-300))[:, None]


def _merit(u, g, c):
    return 0.5 * np.sum(u * u, axis=-1) + c * np.abs(g)


def _converged(u, g, grad, s: FormSettings):
    nu = np.linalg.norm(u, axis=-1)
    ng = np.linalg.norm(grad, axis=-1)
    cos = np.abs(np.sum(u * grad, axis=-1)) / np.maximum(nu * ng, 1e-300)
    aligned = np.where(nu > 0, 1.0 - cos <= s.tol_direction, False)
    return (np.abs(g) <= s.tol_g) & aligned


def form(
    value_and_grad: Callable,
    starts,
    settings: FormSettings | None = None,
    *,
    callback: Callable | None = None,
) -> list[FormPoint]:
    """Find the design point from each start (iHL-RF, all starts in one batch).

    Every iteration evaluates g and its gradient at one trial point per start still
    running, as one batch.  A trial point is accepted when it lowers the merit
    function (`FormSettings.merit_factor`); otherwise the step is halved and the
    start retries from its last accepted point.  A start whose evaluation is not
    finite is treated as a rejected trial (halved step).

    Args:
        value_and_grad: (k, dim) points -> ((k,) g, (k, dim) grad g): a batched margin
            and its gradient (NumPy arrays or convertible).
        starts: (k, dim) starting points u0.
        settings: the `FormSettings` (default ones).
        callback: called after every batch as callback(iteration, points) with the list
            of `FormPoint` (progress bars, checkpoints).

    Returns:
        One `FormPoint` per start.

    Raises:
        ValueError: starts is not (k, dim) with k >= 1, or g is not finite at a start.
    """
    s = settings or FormSettings()
    u0 = np.array(starts, dtype=np.float64)
    if u0.ndim != 2 or u0.shape[0] < 1:
        raise ValueError(f"starts must be (k, dim) with k >= 1, got shape {u0.shape}")
    g, grad = (np.asarray(a, dtype=np.float64) for a in value_and_grad(u0))
    if not np.all(np.isfinite(g)) or not np.all(np.isfinite(grad)):
        bad = np.nonzero(~(np.isfinite(g) & np.all(np.isfinite(grad), axis=-1)))[0]
        raise ValueError(f"the margin or its gradient is not finite at start(s) {bad.tolist()}")
    k = u0.shape[0]
    pts = [
        FormPoint(u0[i].copy(), u0[i].copy(), float(g[i]), grad[i].copy(), False, 1)
        for i in range(k)
    ]
    for i, p in enumerate(pts):
        p.history.append({"u": p.u.tolist(), "g": p.g, "beta": p.beta})
        p.converged = bool(_converged(u0[i : i + 1], g[i : i + 1], grad[i : i + 1], s)[0])
    lam = np.ones(k)
    halvings = np.zeros(k, dtype=int)
    d = hlrf_direction(u0, g, grad, s.max_step)
    it = 1
    if callback:
        callback(it, pts)
    while it < s.max_iterations:
        run = [i for i, p in enumerate(pts) if not p.converged and halvings[i] <= s.max_halvings]
        if not run:
            break
        u = np.stack([pts[i].u for i in run])
        trial = u + lam[run, None] * d[run]
        gt, gradt = (np.asarray(a, dtype=np.float64) for a in value_and_grad(trial))
        it += 1
        for j, i in enumerate(run):
            p = pts[i]
            p.iterations += 1
            c = s.merit_factor * max(np.linalg.norm(p.u), 1.0) / max(np.linalg.norm(p.grad), 1e-300)
            ok = np.isfinite(gt[j]) and np.all(np.isfinite(gradt[j]))
            if ok and _merit(trial[j], gt[j], c) < _merit(p.u, p.g, c):
                p.u, p.g, p.grad = trial[j].copy(), float(gt[j]), gradt[j].copy()
                p.history.append({"u": p.u.tolist(), "g": p.g, "beta": p.beta})
                p.converged = bool(_converged(p.u[None], np.array([p.g]), p.grad[None], s)[0])
                d[i] = hlrf_direction(p.u[None], np.array([p.g]), p.grad[None], s.max_step)[0]
                lam[i], halvings[i] = 1.0, 0
            else:
                lam[i] *= 0.5
                halvings[i] += 1
        if callback:
            callback(it, pts)
    return pts


def distinct_points(
    points: list[FormPoint], cos_tol: float = 0.98, g_scale: float | None = None
) -> list[list[int]]:
    """Group the starts by design point: the same failure region when the directions of
    their u* agree (cos >= cos_tol).

    Args:
        points: the `FormPoint`s (converged or not).
        cos_tol: the cosine above which two u* are one design point.
        g_scale: a margin scale (e.g. |g| at the median): an unconverged point with
            |g| <= g_scale / 10 counts as near the limit state.

    Returns:
        Groups of start indices; in each, the converged points first, then those near the
        limit state, then the rest, each by beta (the first is the group's design point);
        the groups in the same order of their first points.
    """

    def key(i):
        p = points[i]
        near = g_scale is not None and abs(p.g) <= 0.1 * abs(g_scale)
        return (not p.converged, not (p.converged or near), p.beta)

    order = sorted(range(len(points)), key=key)
    groups: list[list[int]] = []
    for i in order:
        ui = points[i].u
        for grp in groups:
            uj = points[grp[0]].u
            n = np.linalg.norm(ui) * np.linalg.norm(uj)
            if n > 0 and float(ui @ uj) / n >= cos_tol:
                grp.append(i)
                break
        else:
            groups.append([i])
    return groups
