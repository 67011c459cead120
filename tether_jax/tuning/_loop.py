"""The tuning loop: optax steps on normalized coordinates, projection into the stability
region, checkpoint and resume."""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..io import read_checkpoint_json, write_json
from ..progress import iteration_reporter
from ..sweep import SweepSpec, base_inputs, load_spec
from ._batch import HOLDOUT_OFFSET, case_batch, loss_only, value_and_grad
from ._objective import TERMS, Objective, validate_objective
from ._solve import GradConfig
from ._stability import check_stability, project
from ._tunables import tunables

CHECKPOINT_FORMAT = "tether-jax-tune/1"


OPTIMIZERS = ("adam", "sgd")


@dataclasses.dataclass(frozen=True)
class TuneSettings:
    """How a tuning run proceeds (all but `iterations` must match to resume).

    Attributes:
        fields: the tuned field paths.
        train: the training sample indices (distinct, >= 0).
        iterations: the number of gradient steps (>= 0).
        learning_rate: peak step in the normalized coordinates x (0.05 = 5 % of each
            field's initial value per iteration at most, for Adam), reached after
            `warmup` iterations and decayed by a cosine to a tenth at `iterations`.
        optimizer: "adam" or "sgd".
        warmup: iterations of the warm-up (>= 0).
        clip_norm: gradients are clipped to this global norm.
        cvar: None (mean loss over the batch) or beta in (0, 1] (mean of the worst
            ceil(beta n) cases).
        margin: relative margin on the stability bounds (>= 0).

    Raises:
        ValueError: a setting out of range (checked at construction).
    """

    fields: tuple[str, ...]
    train: tuple[int, ...]
    iterations: int = 30
    learning_rate: float = 0.05
    optimizer: str = "adam"
    warmup: int = 3
    clip_norm: float = 10.0
    cvar: float | None = None
    margin: float = 1e-3

    def __post_init__(self):
        if not self.train:
            raise ValueError("empty training batch: give at least one sample index")
        if any(i < 0 for i in self.train):
            raise ValueError("training sample indices must be >= 0")
        if len(set(self.train)) != len(self.train):
            raise ValueError("training sample indices must be distinct")
        if not (isinstance(self.iterations, int) and self.iterations >= 0):
            raise ValueError(f"iterations must be an integer >= 0, got {self.iterations!r}")
        for name in ("learning_rate", "clip_norm"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0, got {v!r}")
        if self.optimizer not in OPTIMIZERS:
            raise ValueError(
                f"optimizer must be one of {', '.join(OPTIMIZERS)}, got {self.optimizer!r}"
            )
        if not (isinstance(self.warmup, int) and self.warmup >= 0):
            raise ValueError(f"warmup must be an integer >= 0, got {self.warmup!r}")
        if self.cvar is not None and not 0 < self.cvar <= 1:
            raise ValueError(f"cvar must be None or in (0, 1], got {self.cvar!r}")
        if not (math.isfinite(self.margin) and self.margin >= 0):
            raise ValueError(f"margin must be >= 0, got {self.margin!r}")

    def optimizer_chain(self):
        """The optax optimizer of these settings.

        Returns:
            Global-norm clipping, then Adam or SGD on the warm-up cosine-decay schedule.
        """
        import optax

        end = max(self.iterations, self.warmup + 1)
        schedule = optax.warmup_cosine_decay_schedule(
            init_value=0.1 * self.learning_rate if self.warmup else self.learning_rate,
            peak_value=self.learning_rate,
            warmup_steps=self.warmup,
            decay_steps=end,
            end_value=0.1 * self.learning_rate,
        )
        step = optax.adam(schedule) if self.optimizer == "adam" else optax.sgd(schedule)
        return optax.chain(optax.clip_by_global_norm(self.clip_norm), step)


@dataclasses.dataclass
class TuneResult:
    """What `tune` returns.

    Attributes:
        scenario: the spec's scenario name.
        initial: initial value per field (SI, tied fields included).
        final: final value per field (likewise).
        best: the values of the iteration with the lowest finite batch loss.
        best_iteration: that iteration.
        history: the per-iteration entries.
        checkpoint: the checkpoint path, or None.
        settings: the `TuneSettings`.
    """

    scenario: str
    initial: dict[str, float]
    final: dict[str, float]
    best: dict[str, float]
    best_iteration: int
    history: list[dict]
    checkpoint: Path | None
    settings: TuneSettings


def describe(obj) -> Any:
    """A JSON-ready description of an Objective / GradConfig.

    Args:
        obj: an `Objective`, `GradConfig` or any field of them.

    Returns:
        Modules as {field: description}, solvers by class name, arrays as floats, other
        values as they are.
    """
    if isinstance(obj, diffrax.AbstractSolver):
        return type(obj).__name__
    if isinstance(obj, eqx.Module):
        return {f.name: describe(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, np.ndarray | jax.Array):
        return float(np.asarray(obj))
    return obj


def _entry(k, J, g, aux, tset, x, seconds, skipped) -> dict:
    losses, terms, metrics = aux
    return {
        "iteration": k,
        "loss": float(J),
        "terms": {t: float(np.mean(np.asarray(terms[t]))) for t in TERMS},
        "loss_max_case": float(np.max(np.asarray(losses))),
        "impulse_Ns_mean": float(np.mean(np.asarray(metrics["impulse_Ns"]))),
        "grad_norm": None if g is None else float(np.linalg.norm(np.asarray(g))),
        "slack_cases": int(np.sum(np.asarray(metrics["slack"]))),
        "failed_cases": int(np.sum(~np.asarray(metrics["ok"]))),
        "max_steps": int(np.max(np.asarray(metrics["num_steps"]))),
        "seconds": round(seconds, 3),
        "skipped": skipped,
        "values": tset.as_dict(tset.values(x)),
    }


def _format_entry(e: dict, total: int) -> str:
    t = e["terms"]
    g = "   n/a" if e["grad_norm"] is None else f"{e['grad_norm']:.2e}"
    return (
        f"iter {e['iteration']:3d}/{total}  loss {e['loss']:.5g}  impulse "
        f"{e['impulse_Ns_mean']:.5g} N s  [I {t['impulse']:.3g} T {t['tension']:.3g} "
        f"R {t['rotation']:.3g} V {t['vibration']:.3g} t {t['time']:.3g} "
        f"L {t['incomplete']:.3g}]  |g| {g}  slack {e['slack_cases']}  "
        f"{e['seconds']:.1f} s" + ("  (step skipped: non-finite)" if e["skipped"] else "")
    )


def _identity(spec, settings: TuneSettings, objective, config) -> dict:
    s = dataclasses.asdict(settings)
    del s["iterations"]
    ident = {
        "spec_hash": spec.spec_hash,
        "settings": s,
        "objective": describe(objective),
        "config": describe(config),
    }
    return json.loads(json.dumps(ident))  # as read back from the checkpoint


def _write_checkpoint(path: Path, state: dict) -> None:
    # atomic; NaN/inf allowed: a skipped (non-finite) step records its loss as NaN
    write_json(state, path)


def read_checkpoint(path) -> dict:
    """Read a tuning checkpoint (JSON).

    Args:
        path: the checkpoint file.

    Returns:
        The checkpoint's dict.

    Raises:
        ValueError: the file is missing, unreadable or not a tuning checkpoint.
    """
    return read_checkpoint_json(path, CHECKPOINT_FORMAT, "tuning")


def _load_spec(spec):
    """A `SweepSpec` from a spec or the path of a TOML spec (`TypeError` otherwise)."""

    if isinstance(spec, SweepSpec):
        return spec
    if isinstance(spec, str | Path):
        return load_spec(spec)
    raise TypeError(f"spec must be a SweepSpec or a path to a TOML spec, got {type(spec)}")


def tune(
    spec,
    *,
    fields: Sequence[str] | None = None,
    schedule: bool = False,
    train: int | Sequence[int] = 8,
    iterations: int = 30,
    learning_rate: float = 0.05,
    optimizer: str = "adam",
    warmup: int = 3,
    clip_norm: float = 10.0,
    cvar: float | None = None,
    margin: float = 1e-3,
    objective: Objective | None = None,
    config: GradConfig | None = None,
    checkpoint=None,
    resume: bool = False,
    progress: bool | Callable[[dict], None] = True,
) -> TuneResult:
    """Tune gains (and optionally schedule parameters) of a sweep spec's scenario.

    Everything is validated before any compute: the spec and fields, an empty batch,
    weights, settings, and the initial gains against the paper's stability region.

    Args:
        spec: a `SweepSpec` or the path of a TOML spec: its preset (after `set`) gives the
            initial values, its dispersions the training cases.
        fields: tuned field paths (default `GAIN_FIELDS`).
        schedule: add the schedule's own parameters (`schedule_fields`: its
            `tunable_fields`).
        train: number of training cases (sample indices 0..n-1 of the spec) or the
            indices themselves (held-out evaluations use indices >= `HOLDOUT_OFFSET`).
        iterations: see `TuneSettings`.
        learning_rate: see `TuneSettings`.
        optimizer: see `TuneSettings`.
        warmup: see `TuneSettings`.
        clip_norm: see `TuneSettings`.
        cvar: see `TuneSettings`.
        margin: see `TuneSettings`.
        objective: the loss (`Objective`; default `Objective()`).
        config: the differentiable solve (`GradConfig`; default `GradConfig()`).
        checkpoint: JSON path written after every iteration (values, optimizer state,
            history).
        resume: continue from `checkpoint` (same spec, settings, objective and config;
            `iterations` may grow).
        progress: print one line per iteration (True), nothing (False), or call a
            function with each history entry.

    Returns:
        The `TuneResult`.

    Raises:
        ValueError: naming the problem: invalid spec, fields, batch, weights or
            settings; training indices in the held-out range; control.L_on tuned without
            a `GradConfig.gate_width`; initial gains outside the stability region; resume
            without a path, or from a foreign or mismatched checkpoint; an existing
            checkpoint without resume.
        TypeError: `spec` is neither a `SweepSpec` nor a path, or `objective` / `config`
            of the wrong type.
    """
    import optax

    spec = _load_spec(spec)
    objective = Objective() if objective is None else objective
    validate_objective(objective)
    config = GradConfig() if config is None else config
    if not isinstance(objective, Objective) or not isinstance(config, GradConfig):
        raise TypeError("objective must be an Objective and config a GradConfig")
    base = base_inputs(spec)
    tset = tunables(base, fields, schedule=schedule)
    idx = tuple(range(train)) if isinstance(train, int) else tuple(int(i) for i in train)
    settings = TuneSettings(
        fields=tset.names,
        train=idx,
        iterations=iterations,
        learning_rate=learning_rate,
        optimizer=optimizer,
        warmup=warmup,
        clip_norm=clip_norm,
        cvar=cvar,
        margin=margin,
    )
    if any(i >= HOLDOUT_OFFSET for i in idx):
        raise ValueError(f"training indices must be < {HOLDOUT_OFFSET} (held-out range)")
    moved = {t.path for ts in tset.tied for t in ts} | set(tset.names)
    if "control.L_on" in moved and config.gate_width is None:
        raise ValueError(
            "tuning control.L_on (or schedule.L1, which moves it) needs a "
            "smooth switch-on: set GradConfig(gate_width=...) (--gate-width)"
        )
    check_stability(*base, margin=margin)
    batch = case_batch(spec, idx, tset)
    opt = settings.optimizer_chain()
    x = jnp.zeros(tset.size)
    opt_state = opt.init(x)
    history: list[dict] = []
    start = 0
    identity = _identity(spec, settings, objective, config)
    path = None if checkpoint is None else Path(checkpoint)
    if resume:
        if path is None:
            raise ValueError("resume=True needs a checkpoint path")
        state = read_checkpoint(path)
        if state["identity"] != identity:
            diff = [k for k in identity if state["identity"].get(k) != identity[k]]
            raise ValueError(
                f"{path}: checkpoint of a different tuning run (differs in: {', '.join(diff)})"
            )
        x = jnp.asarray(state["x"], dtype=jnp.float64)
        leaves, treedef = jax.tree.flatten(opt_state)
        saved = state["opt_state"]
        if len(saved) != len(leaves):
            raise ValueError(f"{path}: optimizer state does not match the settings")
        opt_state = jax.tree.unflatten(
            treedef,
            [
                jnp.asarray(v, dtype=jnp.asarray(t).dtype)
                for v, t in zip(saved, leaves, strict=True)
            ],
        )
        history = state["history"]
        start = state["iteration"]
        if history and history[-1]["grad_norm"] is None:  # a finished run's final entry
            if iterations <= start:
                start = iterations + 1  # nothing left to do
            else:
                history = history[:-1]  # continue: this iterate gets its gradient step
    elif path is not None and path.exists():
        raise ValueError(
            f"{path}: checkpoint exists; pass resume=True (--resume) to "
            f"continue it or choose another path"
        )
    report = iteration_reporter(progress, lambda e: _format_entry(e, iterations))
    for k in range(start, iterations + 1):
        t0 = time.perf_counter()
        last = k == iterations
        if last:  # the final iterate: loss only
            J, aux = loss_only(x, tset, batch, objective, config, cvar)
            g = None
        else:
            (J, aux), g = value_and_grad(x, tset, batch, objective, config, cvar)
        finite = bool(np.isfinite(float(J))) and (g is None or bool(np.all(np.isfinite(g))))
        entry = _entry(k, J, g, aux, tset, x, time.perf_counter() - t0, not finite)
        if not last and finite:
            updates, opt_state = opt.update(g, opt_state, x)
            v = project(tset.values(optax.apply_updates(x, updates)), tset, base, margin=margin)
            x = tset.coordinates(v)
        history.append(entry)
        if path is not None:
            _write_checkpoint(
                path,
                {
                    "format": CHECKPOINT_FORMAT,
                    "scenario": spec.scenario,
                    "identity": identity,
                    "spec": spec.to_dict(),
                    "fields": list(tset.names),
                    "initial": tset.as_dict(tset.initial),
                    "iteration": k + 1 if not last else k,
                    "x": np.asarray(x).tolist(),
                    "values": tset.as_dict(tset.values(x)),
                    "opt_state": [np.asarray(a).tolist() for a in jax.tree.leaves(opt_state)],
                    "history": history,
                },
            )
        report(entry)
    if not history:
        raise ValueError(f"{path}: the checkpoint holds no iterations")
    done = [e for e in history if np.isfinite(e["loss"]) and not e["skipped"]]
    best = min(done, key=lambda e: e["loss"]) if done else history[-1]
    return TuneResult(
        scenario=spec.scenario,
        initial=tset.as_dict(tset.initial),
        final=tset.as_dict(tset.values(x)),
        best=best["values"],
        best_iteration=best["iteration"],
        history=history,
        checkpoint=path,
        settings=settings,
    )
