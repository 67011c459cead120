"""The optimization loop: Adam on the normalized knot thrusts, projection onto the box
|T| <= T_max, augmented-Lagrangian multiplier and penalty updates, a continuation of the
|T| smoothing, and checkpoint/resume."""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from ..io import read_checkpoint_json, write_json
from ..progress import iteration_reporter
from ..solve import exported_jit
from ._problem import CONSTRAINTS, Problem, augmented_lagrangian, update_multipliers

CHECKPOINT_FORMAT = "tether-jax-optimal/1"


FEASIBILITY_TOL = 0.0  # max(c) <= this counts as feasible inside the loop


@dataclasses.dataclass(frozen=True)
class OptimalSettings:
    """How an optimization run proceeds (all but `outer` must match to resume).

    Attributes:
        outer: augmented-Lagrangian rounds (>= 1): after each, the multipliers are
            updated and, if the worst violation did not fall to a quarter, the penalty
            grows.
        inner: Adam steps per round (>= 1).
        learning_rate: Adam's step in x = T / T_max (> 0): 0.01 moves a knot by at most
            ~0.05 N per step.
        penalty: the first rho (> 0).
        penalty_growth: rho's factor when the violation did not fall enough (>= 1).
        penalty_max: rho's ceiling.
        smoothing: (first, last) delta [N] of |T| ~ sqrt(T^2 + delta^2) - delta,
            lowered geometrically over the rounds (first >= last > 0).

    Raises:
        ValueError: a setting out of range (checked at construction).
    """

    outer: int = 8
    inner: int = 15
    learning_rate: float = 0.01
    penalty: float = 10.0
    penalty_growth: float = 4.0
    penalty_max: float = 1e5
    smoothing: tuple[float, float] = (0.05, 1e-3)

    def __post_init__(self):
        for name in ("outer", "inner"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        for name in ("learning_rate", "penalty", "penalty_max"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0, got {v!r}")
        if not self.penalty_growth >= 1:
            raise ValueError(f"penalty_growth must be >= 1, got {self.penalty_growth!r}")
        first, last = self.smoothing
        if not (first >= last > 0):
            raise ValueError(
                f"smoothing must be (first, last) with first >= last > 0, got {self.smoothing!r}"
            )

    def smoothing_at(self, k: int) -> float:
        """delta [N] of round k (0-based): geometric from first to last."""
        first, last = self.smoothing
        if self.outer == 1:
            return float(last)
        return float(first * (last / first) ** (k / (self.outer - 1)))


@dataclasses.dataclass
class OptimalResult:
    """What `optimize` returns.

    Attributes:
        values: (3, n_knots) the knot thrusts [N] of the feasible iterate of least
            smoothed impulse (the last iterate where none was feasible).
        feasible: whether any iterate met every constraint (max c <= `FEASIBILITY_TOL`).
        best_iteration: the iteration of `values`.
        history: one dict per iteration.
        multipliers: the last lambda.
        penalty: the last rho.
        checkpoint: the checkpoint path, or None.
    """

    values: np.ndarray
    feasible: bool
    best_iteration: int
    history: list[dict]
    multipliers: np.ndarray
    penalty: float
    checkpoint: Path | None


@exported_jit
def lagrangian_value_and_grad(values, multipliers, penalty, prob: Problem, smoothing):
    """`augmented_lagrangian` and its gradient in the knot values: one iteration's work.

    Jitted, and kept across processes (`solve.exported_jit`): a warm `tether-jax
    optimal` (or a resumed run) loads the program instead of tracing it again.  Pass
    the multipliers, penalty and smoothing as arrays: they are then traced, and every
    round of `optimize` runs the one program.

    Args:
        values: (3, n) knot values [N].
        multipliers: (len(CONSTRAINTS),) lambda.
        penalty: rho.
        prob: the `Problem`.
        smoothing: delta of the smooth |T| [N].

    Returns:
        ((Phi, (f, c, metrics)), dPhi/dvalues), as `augmented_lagrangian` with its
        gradient.
    """
    return eqx.filter_value_and_grad(augmented_lagrangian, has_aux=True)(
        values, multipliers, penalty, prob, smoothing
    )


def _entry(it, k, phi, f, c, m, smoothing, penalty) -> dict:
    c = np.asarray(c)
    return {
        "iteration": it,
        "round": k,
        "phi": float(phi),
        "impulse_Ns": float(np.asarray(m["impulse_Ns"])),
        "objective": float(f),
        "constraints": {n: float(v) for n, v in zip(CONSTRAINTS, c, strict=True)},
        "max_violation": float(max(0.0, np.max(c))),
        "smoothing_N": smoothing,
        "penalty": penalty,
        "num_steps": int(np.asarray(m["num_steps"])),
        "ok": bool(np.asarray(m["ok"])),
    }


def _format(e: dict, total: int) -> str:
    return (
        f"iter {e['iteration'] + 1:3d}/{total}  impulse {e['impulse_Ns']:.5g} N s  "
        f"max violation {e['max_violation']:.3g}  rho {e['penalty']:.3g}  "
        f"delta {e['smoothing_N']:.3g} N  {e['seconds']:.1f} s"
    )


def optimize(
    prob: Problem,
    initial_values,
    settings: OptimalSettings = OptimalSettings(),
    *,
    checkpoint: str | Path | None = None,
    resume: bool = False,
    identity: dict | None = None,
    progress: bool | Callable[[dict], None] = True,
) -> OptimalResult:
    """Minimize the impulse over the knot thrusts by the augmented Lagrangian.

    Adam steps on x = T / T_max, each followed by the projection onto |x| <= 1 (exact:
    a piecewise-linear history of knots inside the box stays inside it).  After each round
    of `inner` steps: lambda <- max(0, lambda + rho c), rho grows if the worst violation
    did not fall to a quarter of the previous round's, and delta steps down.

    Args:
        prob: the `Problem`.
        initial_values: (3, n_knots) the first knot thrusts [N] (clipped into the box).
        settings: the `OptimalSettings`.
        checkpoint: a JSON file written after every iteration (None: none).
        resume: continue from `checkpoint` (its settings other than `outer` and its
            identity must match).
        identity: what else must match to resume (e.g. the scenario and the knots).
        progress: one line per iteration to standard error (True), nothing (False), or a
            callable given each iteration's entry.

    Returns:
        The `OptimalResult`.

    Raises:
        ValueError: initial values of the wrong shape, or a checkpoint that does not match.
    """
    T_max = prob.thrust_limit
    shape = (3, prob.n_knots)
    v0 = np.asarray(initial_values, float)
    if v0.shape != shape:
        raise ValueError(f"initial_values must have shape {shape}, got {v0.shape}")
    x = jnp.clip(jnp.asarray(v0) / T_max, -1.0, 1.0)
    opt = optax.adam(settings.learning_rate)
    opt_state = opt.init(x)
    lam = np.zeros(len(CONSTRAINTS))
    rho = float(settings.penalty)
    history: list[dict] = []
    prev_violation = math.inf
    ident = _identity(settings, identity, shape)
    path = Path(checkpoint) if checkpoint is not None else None
    if resume:
        if path is None or not path.exists():
            raise ValueError("resume needs an existing checkpoint file")
        state = read_checkpoint(path)
        if state["identity"] != ident:
            raise ValueError(
                f"{path}: the checkpoint is of another run (settings or problem differ); "
                "remove it or drop resume"
            )
        x = jnp.asarray(state["x"])
        leaves, treedef = jax.tree.flatten(opt_state)
        opt_state = jax.tree.unflatten(
            treedef,
            [
                jnp.asarray(a, dtype=leaf.dtype)
                for a, leaf in zip(state["opt_state"], leaves, strict=True)
            ],
        )
        lam = np.asarray(state["multipliers"], float)
        rho = float(state["penalty"])
        prev_violation = float(state["prev_violation"])
        history = state["history"]
    vg = lagrangian_value_and_grad
    report = iteration_reporter(progress, lambda e: _format(e, settings.outer * settings.inner))
    total = settings.outer * settings.inner
    start = len(history)
    for it in range(start, total):
        k = it // settings.inner
        delta = settings.smoothing_at(k)
        t0 = time.perf_counter()
        (phi, (f, c, m)), g = vg(
            x * T_max, jnp.asarray(lam), jnp.asarray(rho), prob, jnp.asarray(delta)
        )
        g = jax.block_until_ready(g)
        e = _entry(it, k, phi, f, c, m, delta, rho)
        e["values"] = np.asarray(x * T_max).tolist()  # where f and c were evaluated
        finite = bool(np.all(np.isfinite(np.asarray(g)))) and math.isfinite(float(phi))
        if finite:
            updates, opt_state = opt.update(g * T_max, opt_state, x)
            x = jnp.clip(optax.apply_updates(x, updates), -1.0, 1.0)
        e["skipped"] = not finite
        e["seconds"] = round(time.perf_counter() - t0, 3)
        history.append(e)
        if (it + 1) % settings.inner == 0 and finite:  # the end of a round
            lam = update_multipliers(lam, c, rho)
            violation = e["max_violation"]
            if violation > 0.25 * prev_violation:
                rho = min(rho * settings.penalty_growth, settings.penalty_max)
            prev_violation = violation
        report(e)
        if path is not None:
            write_json(
                {
                    "format": CHECKPOINT_FORMAT,
                    "identity": ident,
                    "x": np.asarray(x).tolist(),
                    "opt_state": [np.asarray(a).tolist() for a in jax.tree.leaves(opt_state)],
                    "multipliers": np.asarray(lam).tolist(),
                    "penalty": rho,
                    "prev_violation": prev_violation,
                    "history": history,
                },
                path,
            )
    return _result(history, lam, rho, path)


def _result(history, lam, rho, path) -> OptimalResult:
    feasible = [e for e in history if e["ok"] and e["max_violation"] <= FEASIBILITY_TOL]
    best = min(feasible, key=lambda e: e["impulse_Ns"]) if feasible else history[-1]
    return OptimalResult(
        values=np.asarray(best["values"]),
        feasible=bool(feasible),
        best_iteration=best["iteration"],
        history=history,
        multipliers=np.asarray(lam),
        penalty=rho,
        checkpoint=path,
    )


def _identity(settings: OptimalSettings, identity: dict | None, shape) -> dict:
    s = dataclasses.asdict(settings)
    del s["outer"]
    ident = {"settings": s, "shape": list(shape), "problem": identity or {}}
    return json.loads(json.dumps(ident))  # as read back from the checkpoint


def read_checkpoint(path) -> dict:
    """Read an optimal-thrust checkpoint (JSON).

    Args:
        path: the checkpoint file.

    Returns:
        The checkpoint's dict.

    Raises:
        ValueError: the file is missing, unreadable or not an optimal-thrust checkpoint.
    """
    return read_checkpoint_json(path, CHECKPOINT_FORMAT, "optimal-thrust")
