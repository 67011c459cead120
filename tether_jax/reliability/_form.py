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
        max_iterations: evaluations of the smooth margin and its gradient per start, at
            most (>= 1).
        tol_g: converged when |g(u)| <= tol_g (in the units of g; with an exact margin,
            the exact one at u) ...
        tol_direction: ... and 1 - |cos(u, grad g)| <= tol_direction (u parallel to the
            normal of the limit state, the optimality condition of min |u|).
        max_halvings: step halvings of the merit line search per iteration.
        merit_factor: c = merit_factor |u| / |grad g| (at least 1 / |grad g|) in the merit
            function m(u) = |u|^2 / 2 + c |g(u)| of Zhang and Der Kiureghian (1997), the
            iHL-RF step control (> 1 makes the HL-RF direction a descent direction).
        max_step: the step |u_new - u| is shortened to at most this (standard-normal
            units; a first step from a linearization far from the limit state does not
            jump to absurd inputs).
        max_radius: a start whose accepted point leaves |u| <= max_radius while still
            safe stops there (no failure region within that radius along its path: a
            margin that levels off above zero sends HL-RF outwards without end).
        max_renewals: with an exact margin, how many times the offset is renewed at a
            convergence point whose exact margin is not within tol_g of zero; after
            that the offset stays and the start converges on the shifted smooth
            margin, its exact margin at u* reported (a rough exact margin, as the
            hard minimum of a nearly slack tension is, would otherwise send the
            iteration back and forth between points on either side of its limit state).

    Raises:
        ValueError: a value out of range.
    """

    max_iterations: int = 12
    tol_g: float = 1e-3
    tol_direction: float = 1e-3
    max_halvings: int = 4
    merit_factor: float = 2.0
    max_step: float = 3.0
    max_radius: float = 8.0
    max_renewals: int = 2

    def __post_init__(self):
        if not (isinstance(self.max_iterations, int) and self.max_iterations >= 1):
            raise ValueError(f"max_iterations must be an integer >= 1, got {self.max_iterations!r}")
        for k in ("tol_g", "tol_direction", "merit_factor", "max_step", "max_radius"):
            v = getattr(self, k)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"{k} must be a finite number > 0, got {v!r}")
        for k in ("max_halvings", "max_renewals"):
            v = getattr(self, k)
            if not (isinstance(v, int) and v >= 0):
                raise ValueError(f"{k} must be an integer >= 0, got {v!r}")


@dataclass
class FormPoint:
    """The result of one start.

    Attributes:
        start: the starting point u0.
        u: the last accepted point (the design point u* when `converged`).
        g: the margin the iteration works on at u: the smooth margin plus `offset`
            (with an exact margin: equal to it at every point where it was evaluated).
        grad: the smooth margin's gradient at u.
        converged: the stopping rules held at u for the function the iteration ended
            on (with an exact margin: the exact one, or after `max_renewals` the smooth
            margin plus its last offset; `on_exact` tells which).
        iterations: evaluations of the smooth margin and its gradient on this start.
        history: per accepted point: {"u", "g", "beta"}, with "g_exact" and "offset"
            where the exact margin was evaluated (JSON-ready).
        g_exact: the exact margin at u (None: not evaluated at u, or no exact margin).
        offset: exact minus smooth margin at the last point the exact one was taken
            (0 without an exact margin).
        exact_evaluations: evaluations of the exact margin on this start.
        renewals: how many times the offset was renewed.
        on_exact: converged with |exact margin at u| <= tol_g (the hard limit state).
        stop: why an unconverged start stopped ("" while running or converged):
            "iterations", "line search", "radius", "exact margin not finite".
    """

    start: np.ndarray
    u: np.ndarray
    g: float
    grad: np.ndarray
    converged: bool
    iterations: int
    history: list = field(default_factory=list)
    g_exact: float | None = None
    offset: float = 0.0
    exact_evaluations: int = 0
    stop: str = ""
    renewals: int = 0
    on_exact: bool = False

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


def _at_foot(u, g, grad, s: FormSettings) -> bool:
    """|g| <= tol_g and u parallel to grad g (the KKT point of min |u| on g = 0)."""
    nu, ng = np.linalg.norm(u), np.linalg.norm(grad)
    if nu == 0:
        return False
    cos = abs(float(u @ grad)) / max(nu * ng, 1e-300)
    return bool(abs(g) <= s.tol_g and 1.0 - cos <= s.tol_direction)


def _record(p: FormPoint, exact: bool = False) -> None:
    h = {"u": p.u.tolist(), "g": p.g, "beta": p.beta}
    if exact:
        h["g_exact"], h["offset"] = p.g_exact, p.offset
    p.history.append(h)


def form(
    value_and_grad: Callable,
    starts,
    settings: FormSettings | None = None,
    *,
    exact: Callable | None = None,
    callback: Callable | None = None,
) -> list[FormPoint]:
    """Find the design point from each start (iHL-RF, all starts in one batch).

    Every iteration evaluates the smooth margin and its gradient at one trial point per
    start still running, as one batch.  A trial point is accepted when it lowers the
    merit function (`FormSettings.merit_factor`); otherwise the step is halved and the
    start retries from its last accepted point.  A start whose evaluation is not
    finite is treated as a rejected trial (halved step).

    With an `exact` margin (the hard minimum of the forward simulation, not
    differentiable) the iteration works on h(u) = g(u) + offset, the smooth margin
    shifted so that it equals the exact one where the exact one was last evaluated:
    values and gradients of one smooth function, so the merit line search is sound.
    When a start converges on h, the exact margin is evaluated there (one batch for
    all such starts); if |exact| <= tol_g the start has converged on the exact limit
    state (u on it, parallel to the smooth margin's normal: `on_exact`), otherwise the
    offset is renewed from that value and the iteration goes on, at most
    `max_renewals` times; after that the start converges on h with its last offset and
    the exact margin there is reported (`g_exact`).  Where the offset varies slowly
    with u (the soft minimum sits a few tau below the hard one) a renewal or two land
    on the exact limit state; where the exact margin is rough, no number of them
    would.  (Taking exact values with smooth gradients at every step, the earlier
    scheme, made the merit test compare two different functions and zig-zag.)

    Args:
        value_and_grad: (k, dim) points -> ((k,) g, (k, dim) grad g): a batched smooth
            margin and its gradient (NumPy arrays or convertible).
        starts: (k, dim) starting points u0.
        settings: the `FormSettings` (default ones).
        exact: (k, dim) points -> (k,) exact margins (NaN: undetermined), or None.
        callback: called after every batch as callback(iteration, points) with the list
            of `FormPoint` (progress bars, checkpoints).

    Returns:
        One `FormPoint` per start.

    Raises:
        ValueError: starts is not (k, dim) with k >= 1, or a margin is not finite at a
            start.
    """
    s = settings or FormSettings()
    u0 = np.array(starts, dtype=np.float64)
    if u0.ndim != 2 or u0.shape[0] < 1:
        raise ValueError(f"starts must be (k, dim) with k >= 1, got shape {u0.shape}")
    g, grad = (np.asarray(a, dtype=np.float64) for a in value_and_grad(u0))
    bad = ~(np.isfinite(g) & np.all(np.isfinite(grad), axis=-1))
    if np.any(bad):
        raise ValueError(
            f"the margin or its gradient is not finite at start(s) {np.nonzero(bad)[0].tolist()}"
        )
    k = u0.shape[0]
    pts = [
        FormPoint(u0[i].copy(), u0[i].copy(), float(g[i]), grad[i].copy(), False, 1)
        for i in range(k)
    ]
    if exact is not None:
        ge = np.asarray(exact(u0), dtype=np.float64)
        if not np.all(np.isfinite(ge)):
            bad = np.nonzero(~np.isfinite(ge))[0].tolist()
            raise ValueError(f"the exact margin is not finite at start(s) {bad}")
        for p, v in zip(pts, ge, strict=True):
            p.offset, p.g_exact, p.g, p.exact_evaluations = float(v) - p.g, float(v), float(v), 1
    for p in pts:
        _record(p, exact is not None)
        p.converged = _at_foot(p.u, p.g, p.grad, s)
        p.on_exact = p.converged and exact is not None
    lam = np.ones(k)
    halvings = np.zeros(k, dtype=int)
    d = hlrf_direction(u0, np.array([p.g for p in pts]), grad, s.max_step)
    it = 1
    if callback:
        callback(it, pts)

    def running(i):
        return not (pts[i].converged or pts[i].stop)

    while True:
        for i, p in enumerate(pts):
            if running(i) and halvings[i] > s.max_halvings:
                p.stop = "line search"
        run = [i for i in range(k) if running(i)]
        if not run:
            break
        if it >= s.max_iterations:
            for i in run:
                pts[i].stop = "iterations"
            break
        u = np.stack([pts[i].u for i in run])
        trial = u + lam[run, None] * d[run]
        gt, gradt = (np.asarray(a, dtype=np.float64) for a in value_and_grad(trial))
        it += 1
        feet = []
        for j, i in enumerate(run):
            p = pts[i]
            p.iterations += 1
            ht = gt[j] + p.offset
            c = s.merit_factor * max(np.linalg.norm(p.u), 1.0) / max(np.linalg.norm(p.grad), 1e-300)
            ok = np.isfinite(gt[j]) and np.all(np.isfinite(gradt[j]))
            if ok and _merit(trial[j], ht, c) < _merit(p.u, p.g, c):
                p.u, p.g, p.grad, p.g_exact = trial[j].copy(), float(ht), gradt[j].copy(), None
                _record(p)
                d[i] = hlrf_direction(p.u[None], np.array([p.g]), p.grad[None], s.max_step)[0]
                lam[i], halvings[i] = 1.0, 0
                if _at_foot(p.u, p.g, p.grad, s):
                    if exact is None:
                        p.converged = True
                    else:
                        feet.append(i)
                elif p.beta > s.max_radius and p.g > 0:
                    p.stop = "radius"
            else:
                lam[i] *= 0.5
                halvings[i] += 1
        if feet:
            ge = np.asarray(exact(np.stack([pts[i].u for i in feet])), dtype=np.float64)
            for i, v in zip(feet, ge, strict=True):
                p = pts[i]
                p.exact_evaluations += 1
                if not np.isfinite(v):
                    p.stop = "exact margin not finite"
                    continue
                p.g_exact = float(v)
                if abs(p.g_exact) <= s.tol_g:  # on the hard limit state
                    p.converged = p.on_exact = True
                elif p.renewals >= s.max_renewals:  # converged on h with its offset
                    p.converged = True
                else:  # h(u) = exact(u) from here on
                    p.offset += p.g_exact - p.g
                    p.g = p.g_exact
                    p.renewals += 1
                    d[i] = hlrf_direction(p.u[None], np.array([p.g]), p.grad[None], s.max_step)[0]
                p.history[-1].update(g=p.g, g_exact=p.g_exact, offset=p.offset)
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
        Groups of start indices; in each, the converged points first (those on the exact
        limit state before those on the smooth one), then those near the limit state,
        then the rest, each by beta (the first is the group's design point);
        the groups in the same order of their first points.
    """

    def key(i):
        p = points[i]
        near = g_scale is not None and abs(p.g) <= 0.1 * abs(g_scale)
        return (not p.converged, not p.on_exact, not (p.converged or near), p.beta)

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
