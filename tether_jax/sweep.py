"""Batched Monte Carlo sweeps: a spec (TOML or Python), reproducible sampling, and chunked,
sharded execution of thousands of retrievals with one status per sample.

A sweep is a preset scenario (`fig2`, `fig3`, `fig4`, `fig2-eq18`) with the paper's
parameters, fixed changes (`set`), per-field dispersions, a sample count and a seed:

    scenario = "fig4"
    samples = 1000
    seed = 2024
    chunk = 32                       # samples per vmapped batch (bounds memory)

    [set]                            # fixed changes to the preset (SI)
    "params.L_final" = 250.0

    [solver]                         # dopri8 | dopri5 | tsit5, tolerances, step budget
    name = "dopri8"
    max_steps = 400000

    [dispersions]
    "q0.alpha" = { dist = "normal", std = 0.0349, mode = "offset" }
    "params.m_s" = { dist = "normal", mean = 170.0, std = 5.0 }
    "params.youngs_modulus" = { dist = "lognormal", median = 190e9, sigma = 0.05 }

Field paths (all values SI: kg, m, s, rad, N, Pa; the modal amplitudes A, B, C are
dimensionless, qd0 entries are d/dtheta):

    params.<field>              any `Params` field (params.m_s, params.youngs_modulus, ...)
    q0.<coord>, qd0.<coord>     coord in alpha, gamma, A1, A2, B1, B2, C1, C2
                                (q0.alpha is the absolute pitch: the nominal state is pi)
    gains.K_c, gains.L_T        and gains.<K>.<const|per_nu|per_inv_eta> for the seven
                                `Gain`s (K_gamma, K_A1, K_A2, K_0, K_alpha, K_B1, K_B2)
    control.L_on                length below which the thrusters fire [m]
    schedule.<field>[.<field>]  the preset's schedule, e.g. schedule.c_tilde (fig2),
                                schedule.L1, schedule.L2, schedule.law.K_B1 (fig3/fig4)

Each field is set on its own leaf only: fig3/fig4 switch the thrusters on at
control.L_on = L1, so dispersing schedule.L1 alone leaves control.L_on at 20 km; and
fig4 uses the same gain law for K_A1 and K_B1, but gains.K_A1.const changes K_A1 only.

Distributions (`dist`; each also takes `mode`):

    normal       mean, std (>= 0)
    uniform      low < high
    lognormal    median (> 0), sigma (>= 0): x = median exp(sigma z), z ~ N(0, 1)
    truncnormal  mean, std (> 0), low < high: the normal conditioned on [low, high]
    grid         values = [...]  or  low, high, num  (evenly spaced, num >= 1)

`mode` says how a draw x becomes the field's value: "absolute" (default; value = x),
"offset" (value = preset + x; a normal's mean defaults to 0) or "scale" (value =
preset * x; mean and median default to 1).  The preset is the scenario's value after `set`.  Bounds
(low/high) apply to the draw x, before the mode.

Reproducibility: the draw for sample i and field f depends only on (seed, i, f): one
64-bit output of PCG64 seeded with SeedSequence([seed, i, crc32(f)]) gives u in (0, 1),
mapped through the inverse CDF (uniform: affine; normal, lognormal, truncated normal:
the inverse normal CDF of the standard library).  No NumPy `Generator` method is used,
so the samples are the same on any machine, for any chunk size, in any order, and adding
or removing one dispersion leaves the draws of the others unchanged.  Grid fields form
a Cartesian product in spec order (last field fastest); sample i takes grid point
i mod (product size).

Execution: samples are run in chunks of `chunk` under `jax.vmap`, one compiled program
per chunk size (the last chunk is padded with copies of one of its members, and the
padding dropped; a chunk is at least 2 rows per device, see `devices_for`), sharded
along the batch axis over `jax.local_devices()` when there is more than one (CPU:
XLA_FLAGS=--xla_force_host_platform_device_count=N, or
`jax.config.update("jax_num_cpu_devices", N)` before any JAX work).  On one device the
results are the same bits for every chunk size and order (the members of a vmapped
solve never interact), and on N devices too (each device runs the one-device program on
its share of the chunk, from its own thread).  Every sample gets a
`SampleStatus`: a draw that makes an invalid `Params`/`Scenario` (e.g. a negative mass)
is not simulated and gets INVALID_INPUT with the validation message (a dispersion whose
whole range is invalid is refused by the spec; a run whose store holds more than
`INVALID_WARN_FRACTION` invalid rows says so in `SweepRun.warning`), and a failing or
diverging member never changes the others (but one that grinds to max_steps makes its
chunk take that many steps).  Results go chunk by chunk to a `SweepStore`
(`tether_jax.sweep_store`): Parquet parts plus a manifest, resumable after Ctrl-C or
kill -9.  A chunk too large for the memory is refused before any compute
(`check_chunk_memory`).  `tether_jax.sweep_cluster` runs the same chunks as Dask tasks.
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import json
import math
import os
import signal
import statistics
import sys
import threading
import time
import tomllib
import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import equinox as eqx
import jax
import numpy as np

from .monitor import N_MONITOR
from .options import ModelOptions
from .params import Params
from .progress import CountProgress
from .scenarios import SCENARIOS, Scenario, get_scenario
from .simulation import HISTORY_NAMES, SolverConfig, Status, simulate_batch
from .system import N_STATE

COORDINATES = ("alpha", "gamma", "A1", "A2", "B1", "B2", "C1", "C2")
MODES = ("absolute", "offset", "scale")
SOLVERS = ("dopri8", "dopri5", "tsit5")
_NEUTRAL = {"offset": 0.0, "scale": 1.0}
_ROOTS = {
    "params": ("params", ()),
    "q0": ("scenario", ("q0",)),
    "qd0": ("scenario", ("qd0",)),
    "gains": ("scenario", ("control", "gains")),
    "control": ("scenario", ("control",)),
    "schedule": ("scenario", ("schedule",)),
}


class SweepSpecError(ValueError):
    """A sweep spec (or its file) is invalid; the message names the problem."""


class SampleStatus(enum.IntEnum):
    """Per-sample outcome: the simulator's `Status` codes plus INVALID_INPUT."""

    REACHED_FINAL_LENGTH = Status.REACHED_FINAL_LENGTH
    SLACK = Status.SLACK
    SOLVER_FAILURE = Status.SOLVER_FAILURE  # max_steps, step-size collapse, non-finite state
    INCOMPLETE = Status.INCOMPLETE
    INVALID_INPUT = 4  # the drawn values make an invalid Params/Scenario; not simulated


# ---- distributions -------------------------------------------------------------------


def _std_normal_cdf(x: float) -> float:
    return 0.5 * math.erfc(-x / math.sqrt(2.0))


_STD_NORMAL = statistics.NormalDist()


def _std_normal_quantile(u: float) -> float:
    return _STD_NORMAL.inv_cdf(min(max(u, 1e-300), 1.0 - 2.0**-53))


def _number(where: str, name: str, v, *, required: bool = True) -> float | None:
    if v is None:
        if required:
            raise SweepSpecError(f"{where}: missing '{name}'")
        return None
    if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
        raise SweepSpecError(f"{where}: '{name}' must be a number, got {v!r}")
    v = float(v)
    if not math.isfinite(v):
        raise SweepSpecError(f"{where}: '{name}' must be finite, got {v!r}")
    return v


def _integer(where: str, name: str, v, *, minimum: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int | np.integer):
        raise SweepSpecError(f"{where}: '{name}' must be an integer, got {v!r}")
    if v < minimum:
        raise SweepSpecError(f"{where}: '{name}' must be >= {minimum}, got {v!r}")
    return int(v)


@dataclass(frozen=True, kw_only=True)
class _Dist:
    mode: str = "absolute"
    kind: ClassVar[str] = ""
    keys: ClassVar[tuple[str, ...]] = ()

    def _check_mode(self, where):
        if self.mode not in MODES:
            raise SweepSpecError(
                f"{where}: mode must be one of {', '.join(MODES)}, got {self.mode!r}"
            )

    def _center(self, where, name, v):
        if v is not None:
            return v
        if self.mode == "absolute":
            raise SweepSpecError(f"{where}: missing '{name}' (required with mode 'absolute')")
        return _NEUTRAL[self.mode]

    def to_dict(self) -> dict:
        d = {"dist": self.kind}
        for k in self.keys:
            v = getattr(self, k)
            if v is not None:
                d[k] = list(v) if isinstance(v, tuple) else v
        d["mode"] = self.mode
        return d


@dataclass(frozen=True, kw_only=True)
class Normal(_Dist):
    """x ~ N(mean, std^2)."""

    std: float
    mean: float | None = None
    kind: ClassVar[str] = "normal"
    keys: ClassVar[tuple[str, ...]] = ("mean", "std")

    def check(self, where):
        self._check_mode(where)
        object.__setattr__(self, "std", _number(where, "std", self.std))
        object.__setattr__(self, "mean", _number(where, "mean", self.mean, required=False))
        if self.std < 0:
            raise SweepSpecError(f"{where}: std must be >= 0, got {self.std!r}")
        self._center(where, "mean", self.mean)

    def quantile(self, u):
        return self._center("", "mean", self.mean) + self.std * _std_normal_quantile(u)


@dataclass(frozen=True, kw_only=True)
class Uniform(_Dist):
    """x ~ U(low, high)."""

    low: float
    high: float
    kind: ClassVar[str] = "uniform"
    keys: ClassVar[tuple[str, ...]] = ("low", "high")

    def check(self, where):
        self._check_mode(where)
        for k in ("low", "high"):
            object.__setattr__(self, k, _number(where, k, getattr(self, k)))
        if not self.low < self.high:
            raise SweepSpecError(
                f"{where}: low must be < high, got low={self.low!r}, high={self.high!r}"
            )

    def quantile(self, u):
        return self.low + (self.high - self.low) * u


@dataclass(frozen=True, kw_only=True)
class LogNormal(_Dist):
    """x = median * exp(sigma z), z ~ N(0, 1)."""

    sigma: float
    median: float | None = None
    kind: ClassVar[str] = "lognormal"
    keys: ClassVar[tuple[str, ...]] = ("median", "sigma")

    def check(self, where):
        self._check_mode(where)
        object.__setattr__(self, "sigma", _number(where, "sigma", self.sigma))
        object.__setattr__(
            self, "median", _number(where, "median", self.median, required=self.mode != "scale")
        )
        if self.sigma < 0:
            raise SweepSpecError(f"{where}: sigma must be >= 0, got {self.sigma!r}")
        if self.median is not None and not self.median > 0:
            raise SweepSpecError(f"{where}: median must be > 0, got {self.median!r}")

    def quantile(self, u):
        median = 1.0 if self.median is None else self.median
        return median * math.exp(self.sigma * _std_normal_quantile(u))


@dataclass(frozen=True, kw_only=True)
class TruncNormal(_Dist):
    """x ~ N(mean, std^2) conditioned on low <= x <= high."""

    std: float
    low: float
    high: float
    mean: float | None = None
    kind: ClassVar[str] = "truncnormal"
    keys: ClassVar[tuple[str, ...]] = ("mean", "std", "low", "high")

    def check(self, where):
        self._check_mode(where)
        for k in ("std", "low", "high"):
            object.__setattr__(self, k, _number(where, k, getattr(self, k)))
        object.__setattr__(self, "mean", _number(where, "mean", self.mean, required=False))
        if not self.std > 0:
            raise SweepSpecError(f"{where}: std must be > 0, got {self.std!r}")
        if not self.low < self.high:
            raise SweepSpecError(
                f"{where}: low must be < high, got low={self.low!r}, high={self.high!r}"
            )
        lo, hi = self._bounds()
        if not _std_normal_cdf(hi) - _std_normal_cdf(lo) > 0:
            raise SweepSpecError(
                f"{where}: [low, high] holds no probability mass (more than ~38 std from the mean)"
            )

    def _bounds(self):
        m = self._center("", "mean", self.mean)
        return (self.low - m) / self.std, (self.high - m) / self.std

    def quantile(self, u):
        m = self._center("", "mean", self.mean)
        a, b = self._bounds()
        sign = 1.0
        if a > 0:  # upper tail: sample the mirror image, where the CDF is accurate
            a, b, sign = -b, -a, -1.0
        pa, pb = _std_normal_cdf(a), _std_normal_cdf(b)
        z = _std_normal_quantile(pa + u * (pb - pa))
        z = min(max(z, a), b)
        return m + self.std * sign * z


@dataclass(frozen=True, kw_only=True)
class Grid(_Dist):
    """Deterministic values: `values`, or `num` evenly spaced points in [low, high]."""

    values: tuple[float, ...] | None = None
    low: float | None = None
    high: float | None = None
    num: int | None = None
    kind: ClassVar[str] = "grid"
    keys: ClassVar[tuple[str, ...]] = ("values", "low", "high", "num")

    def check(self, where):
        self._check_mode(where)
        if self.values is not None:
            if any(getattr(self, k) is not None for k in ("low", "high", "num")):
                raise SweepSpecError(f"{where}: give either 'values' or low/high/num")
            if not isinstance(self.values, Sequence) or isinstance(self.values, str):
                raise SweepSpecError(f"{where}: 'values' must be a list of numbers")
            vals = tuple(_number(where, "values[]", v) for v in self.values)
            if not vals:
                raise SweepSpecError(f"{where}: 'values' must not be empty")
            object.__setattr__(self, "values", vals)
            return
        lo = _number(where, "low", self.low)
        hi = _number(where, "high", self.high)
        num = _integer(where, "num", self.num, minimum=1) if self.num is not None else None
        if num is None:
            raise SweepSpecError(f"{where}: missing 'values' (or low, high and num)")
        if num > 1 and not lo < hi:
            raise SweepSpecError(f"{where}: low must be < high, got low={lo!r}, high={hi!r}")
        object.__setattr__(self, "low", lo)
        object.__setattr__(self, "high", hi)
        object.__setattr__(self, "num", num)

    def points(self) -> np.ndarray:
        if self.values is not None:
            return np.asarray(self.values, dtype=np.float64)
        return np.linspace(self.low, self.high, self.num)


DISTRIBUTIONS: dict[str, type[_Dist]] = {
    c.kind: c for c in (Normal, Uniform, LogNormal, TruncNormal, Grid)
}
Distribution = Normal | Uniform | LogNormal | TruncNormal | Grid


def distribution_from_dict(table: Mapping, where: str = "dispersion") -> Distribution:
    """A distribution from its TOML/JSON table, e.g. {"dist": "normal", "std": 1.0, ...}."""
    if not isinstance(table, Mapping):
        raise SweepSpecError(f"{where}: must be a table with a 'dist' key, got {table!r}")
    kind = table.get("dist")
    if not isinstance(kind, str) or kind not in DISTRIBUTIONS:
        raise SweepSpecError(
            f"{where}: dist must be one of {', '.join(DISTRIBUTIONS)}, got {kind!r}"
        )
    cls = DISTRIBUTIONS[kind]
    allowed = set(cls.keys) | {"mode", "dist"}
    unknown = [k for k in table if k not in allowed]
    if unknown:
        raise SweepSpecError(
            f"{where}: unknown key(s) {', '.join(map(repr, unknown))} for "
            f"{kind} (expected: {', '.join(cls.keys)}, mode)"
        )
    kw = {k: v for k, v in table.items() if k != "dist"}
    try:
        d = cls(**kw)
    except TypeError as e:  # a required key missing
        missing = [k for k in cls.keys if k not in kw and _required(cls, k)]
        raise SweepSpecError(f"{where}: missing {', '.join(map(repr, missing))} for {kind}") from e
    return d


def _required(cls, name):
    f = cls.__dataclass_fields__[name]
    return f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING


# ---- field paths ---------------------------------------------------------------------


@dataclass(frozen=True)
class Target:
    """A resolved field path: which tree ("params" or "scenario"), the attribute chain,
    and the index into q0/qd0 (None for scalar fields)."""

    path: str
    root: str
    attrs: tuple[str, ...]
    index: int | None = None

    def node(self, inputs):
        obj = inputs[0] if self.root == "params" else inputs[1]
        for a in self.attrs:
            obj = getattr(obj, a)
        return obj

    def get(self, inputs) -> np.ndarray:
        v = np.asarray(self.node(inputs))
        return v[..., self.index] if self.index is not None else v

    def set(self, inputs, value, rows=None):
        """A copy of `inputs` with this field set to `value` (rows of a batch, or all)."""

        def replace(a):
            a = np.array(a, dtype=np.float64, copy=True)
            sel = (slice(None) if rows is None else rows,)
            if self.index is not None:
                sel = sel + (self.index,) if a.ndim > 1 else (self.index,)
            elif a.ndim == 0:
                return np.asarray(value, dtype=np.float64)
            a[sel] = value
            return a

        return eqx.tree_at(self.node, inputs, replace_fn=replace)


def _fields_of(obj) -> list[str]:
    return [f.name for f in dataclasses.fields(obj) if not f.metadata.get("static", False)]


def resolve_field(path: str, inputs) -> Target:
    """Resolve a field path (see the module docstring) against (params, scenario)."""
    if not isinstance(path, str) or not path:
        raise SweepSpecError(f"field names must be non-empty strings, got {path!r}")
    head, *rest = path.split(".")
    if head not in _ROOTS:
        raise SweepSpecError(
            f"unknown field {path!r}: the first part must be one of {', '.join(_ROOTS)}"
        )
    root, prefix = _ROOTS[head]
    if head in ("q0", "qd0"):
        if len(rest) != 1 or rest[0] not in COORDINATES:
            raise SweepSpecError(
                f"unknown field {path!r}: {head} entries are "
                f"{', '.join(f'{head}.{c}' for c in COORDINATES)}"
            )
        return Target(path, root, prefix, COORDINATES.index(rest[0]))
    if not rest:
        raise SweepSpecError(f"field {path!r} names a structure; name one of its fields")
    obj = inputs[0] if root == "params" else inputs[1]
    for a in prefix:
        obj = getattr(obj, a)
    attrs = list(prefix)
    for i, name in enumerate(rest):
        here = ".".join([head, *rest[:i]])
        if not dataclasses.is_dataclass(obj):
            raise SweepSpecError(f"unknown field {path!r}: {here} is not a structure")
        fields = {f.name: f for f in dataclasses.fields(obj)}
        if name not in fields:
            raise SweepSpecError(
                f"unknown field {path!r}: {type(obj).__name__} ({here}) has no field "
                f"{name!r}; its fields: {', '.join(_fields_of(obj))}"
            )
        if fields[name].metadata.get("static", False):
            raise SweepSpecError(
                f"field {path!r} is structural (static) and cannot be swept or set"
            )
        obj = getattr(obj, name)
        attrs.append(name)
    if dataclasses.is_dataclass(obj):
        raise SweepSpecError(
            f"field {path!r} is a {type(obj).__name__}; name one of its "
            f"fields: {', '.join(_fields_of(obj))}"
        )
    a = np.asarray(obj) if obj is not None else None
    if a is None or a.ndim != 0 or a.dtype.kind != "f":
        raise SweepSpecError(f"field {path!r} is not a real scalar (got {obj!r})")
    return Target(path, root, tuple(attrs))


# ---- the spec ------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class SolverSpec:
    """Integrator settings for every sample (see `tether_jax.SolverConfig`).  n_save only
    sets the grid used for the mean tension below 3 km (histories are not stored)."""

    name: str = "dopri8"
    rtol: float = 1e-6
    atol: float = 1e-8
    max_steps: int = 400_000
    n_save: int = 401
    t1_factor: float = 1.3

    def check(self, where="solver"):
        if self.name not in SOLVERS:
            raise SweepSpecError(
                f"{where}: name must be one of {', '.join(SOLVERS)}, got {self.name!r}"
            )
        for k in ("rtol", "atol", "t1_factor"):
            v = _number(where, k, getattr(self, k))
            if not v > 0:
                raise SweepSpecError(f"{where}: {k} must be > 0, got {v!r}")
            object.__setattr__(self, k, v)
        object.__setattr__(
            self, "max_steps", _integer(where, "max_steps", self.max_steps, minimum=1)
        )
        object.__setattr__(self, "n_save", _integer(where, "n_save", self.n_save, minimum=2))

    def config(self) -> SolverConfig:
        import diffrax

        solver = {"dopri8": diffrax.Dopri8, "dopri5": diffrax.Dopri5, "tsit5": diffrax.Tsit5}
        return SolverConfig(
            solver=solver[self.name](),
            rtol=self.rtol,
            atol=self.atol,
            max_steps=self.max_steps,
            n_save=self.n_save,
            t1_factor=self.t1_factor,
        )

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


_SPEC_KEYS = ("scenario", "samples", "seed", "chunk", "set", "options", "solver", "dispersions")


@dataclass(frozen=True, kw_only=True)
class SweepSpec:
    """A Monte Carlo sweep.  Construction validates everything (field names against the
    scenario, distribution parameters, counts, and that each dispersion can draw a valid
    value: its `PROBE_QUANTILES`, or grid points, set on the preset alone must not all
    fail validation) and raises `SweepSpecError`.

    `samples` and `chunk` are how much and how to run, not what: a store written with one
    can be resumed or extended with another (see `identity`)."""

    scenario: str
    samples: int
    seed: int
    dispersions: Mapping[str, Distribution] = field(default_factory=dict)
    set: Mapping[str, float] = field(default_factory=dict)
    options: Mapping[str, Any] = field(default_factory=dict)
    solver: SolverSpec = field(default_factory=SolverSpec)
    chunk: int = 64

    def __post_init__(self):
        if self.scenario not in SCENARIOS:
            raise SweepSpecError(
                f"unknown scenario {self.scenario!r}; known scenarios: "
                f"{', '.join(sorted(SCENARIOS))}"
            )
        object.__setattr__(self, "samples", _integer("spec", "samples", self.samples, minimum=1))
        object.__setattr__(self, "seed", _integer("spec", "seed", self.seed, minimum=0))
        object.__setattr__(self, "chunk", _integer("spec", "chunk", self.chunk, minimum=1))
        if not isinstance(self.solver, SolverSpec):
            raise SweepSpecError("spec: solver must be a SolverSpec")
        self.solver.check()
        for name in ("dispersions", "set", "options"):
            if not isinstance(getattr(self, name), Mapping):
                raise SweepSpecError(f"spec: '{name}' must be a table (mapping)")
        for k, v in self.options.items():
            if not isinstance(v, bool | int | float | str):
                raise SweepSpecError(f"options.{k}: must be a boolean, number or string, got {v!r}")
        object.__setattr__(self, "options", dict(self.options))
        preset = _preset(self.scenario, self.options)
        fixed = {}
        for path, v in self.set.items():
            t = resolve_field(path, preset)
            fixed[path] = _number(f"set.{path!r}", "value", v)
            preset = t.set(preset, fixed[path])
        object.__setattr__(self, "set", fixed)
        try:
            validate_inputs(preset)
        except ValueError as e:
            raise SweepSpecError(f"set: the preset after 'set' is invalid: {e}") from None
        disp = {}
        for path, d in self.dispersions.items():
            if isinstance(d, Mapping):
                d = distribution_from_dict(d, f"dispersions.{path!r}")
            if not isinstance(d, _Dist):
                raise SweepSpecError(f"dispersions.{path!r}: expected a distribution, got {d!r}")
            d.check(f"dispersions.{path!r}")
            _check_reachable(path, d, resolve_field(path, preset), preset)
            disp[path] = d
        object.__setattr__(self, "dispersions", disp)

    # ---- serialization ---------------------------------------------------------------
    def to_dict(self) -> dict:
        return {
            "scenario": self.scenario,
            "samples": self.samples,
            "seed": self.seed,
            "chunk": self.chunk,
            "set": dict(self.set),
            "options": dict(self.options),
            "solver": self.solver.to_dict(),
            "dispersions": {k: d.to_dict() for k, d in self.dispersions.items()},
        }

    def identity(self) -> dict:
        """What defines the samples and their results: everything but samples and chunk."""
        d = self.to_dict()
        del d["samples"], d["chunk"]
        return d

    @property
    def spec_hash(self) -> str:
        blob = json.dumps(self.identity(), separators=(",", ":"), allow_nan=False)
        return hashlib.sha256(blob.encode()).hexdigest()

    @classmethod
    def from_dict(cls, d: Mapping, source: str = "spec") -> SweepSpec:
        """From a TOML/JSON table.  Errors are prefixed by `source` (e.g. the file name)."""
        try:
            return cls._from_dict(d)
        except SweepSpecError as e:
            raise SweepSpecError(f"{source}: {e}") from None

    @classmethod
    def _from_dict(cls, d: Mapping) -> SweepSpec:
        if not isinstance(d, Mapping):
            raise SweepSpecError("a sweep spec must be a table")
        unknown = [k for k in d if k not in _SPEC_KEYS]
        if unknown:
            raise SweepSpecError(
                f"unknown key(s) {', '.join(map(repr, unknown))}; expected: {', '.join(_SPEC_KEYS)}"
            )
        for k in ("scenario", "samples", "seed"):
            if k not in d:
                raise SweepSpecError(f"missing required key '{k}'")
        solver = d.get("solver", {})
        if not isinstance(solver, Mapping):
            raise SweepSpecError("'solver' must be a table")
        bad = [k for k in solver if k not in SolverSpec.__dataclass_fields__]
        if bad:
            raise SweepSpecError(
                f"solver: unknown key(s) {', '.join(map(repr, bad))}; "
                f"expected: {', '.join(SolverSpec.__dataclass_fields__)}"
            )
        options = d.get("options", {})
        if not isinstance(options, Mapping):
            raise SweepSpecError("'options' must be a table")
        return cls(
            scenario=d["scenario"],
            samples=d["samples"],
            seed=d["seed"],
            chunk=d.get("chunk", 64),
            set=_flatten(d.get("set", {}), "set", leaf=lambda v: not isinstance(v, Mapping)),
            options=options,
            solver=SolverSpec(**solver),
            dispersions=_flatten(
                d.get("dispersions", {}),
                "dispersions",
                leaf=lambda v: isinstance(v, Mapping) and "dist" in v,
            ),
        )


def _flatten(table, where, leaf, prefix="") -> dict:
    """{"params": {"m_s": x}} and {"params.m_s": x} both -> {"params.m_s": x} (TOML dotted
    and quoted keys are the same field)."""
    if not isinstance(table, Mapping):
        raise SweepSpecError(f"'{where}' must be a table")
    out = {}
    for k, v in table.items():
        path = f"{prefix}{k}"
        if leaf(v):
            if path in out:
                raise SweepSpecError(f"{where}: field {path!r} given twice")
            out[path] = v
        elif isinstance(v, Mapping):
            for p, x in _flatten(v, where, leaf, prefix=f"{path}.").items():
                if p in out:
                    raise SweepSpecError(f"{where}: field {p!r} given twice")
                out[p] = x
        else:
            raise SweepSpecError(f"{where}.{path!r}: must be a table with a 'dist' key, got {v!r}")
    return out


def load_spec(path) -> SweepSpec:
    """Read and validate a TOML sweep spec; `SweepSpecError` names the file and problem."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise SweepSpecError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise SweepSpecError(f"{path}: cannot read: {e}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SweepSpecError(f"{path}: malformed TOML: {e}") from None
    return SweepSpec.from_dict(data, source=str(path))


# ---- the preset and validation -------------------------------------------------------


def _to_numpy(tree):
    def conv(x):
        if isinstance(x, bool | str) or not eqx.is_array_like(x):
            return x
        a = np.asarray(x)
        return a.astype(np.float64) if a.dtype.kind == "f" else a

    return jax.tree.map(conv, tree)


def _preset(scenario: str, options: Mapping) -> tuple[Params, Scenario]:
    kw = {}
    if options:
        try:
            kw["options"] = ModelOptions(**options)
        except (TypeError, ValueError) as e:
            raise SweepSpecError(f"options: {e}") from None
    return _to_numpy((Params(), get_scenario(scenario, **kw)))


def base_inputs(spec: SweepSpec) -> tuple[Params, Scenario]:
    """(params, scenario) of the preset after `set`, with numpy float64 leaves."""
    inputs = _preset(spec.scenario, spec.options)
    for path, v in spec.set.items():
        inputs = resolve_field(path, inputs).set(inputs, v)
    return inputs


def validate_inputs(inputs) -> None:
    """Run every `__check_init__` in (params, scenario) (eqx.tree_at skips them); raises
    `ValueError` naming the field.  Works on batches too (any invalid member raises)."""

    def visit(obj):
        if isinstance(obj, eqx.Module):
            for cls in type(obj).__mro__:
                check = cls.__dict__.get("__check_init__")
                if check is not None:
                    check(obj)
            for f in dataclasses.fields(obj):
                visit(getattr(obj, f.name))
        elif isinstance(obj, tuple | list):
            for x in obj:
                visit(x)

    visit(inputs)


PROBE_QUANTILES = (1e-9, 1e-3, 0.05, 0.25, 0.5, 0.75, 0.95, 1 - 1e-3, 1 - 1e-9)


def _apply_mode(mode: str, preset: float, x):
    """The field's value for the draw(s) x: x ("absolute"), preset + x ("offset") or
    preset * x ("scale")."""
    if mode == "offset":
        return preset + x
    if mode == "scale":
        return preset * x
    return x


def _probe_values(d: Distribution, preset: float) -> np.ndarray:
    """Values (after `mode`) spanning the support of `d`: every grid point, or the
    quantiles `PROBE_QUANTILES` of the other laws."""
    if isinstance(d, Grid):
        x = d.points()
    else:
        x = np.array([d.quantile(u) for u in PROBE_QUANTILES], dtype=np.float64)
    return np.asarray(_apply_mode(d.mode, preset, x), dtype=np.float64)


def _invalid_rows(inputs, rows: int) -> dict[int, str]:
    """{row: validation message} of the invalid rows among the first `rows` of a batch:
    one batched check when the whole batch is valid, else one check per row."""
    try:
        validate_inputs(inputs)
        return {}
    except ValueError:
        pass
    invalid = {}
    for r in range(rows):
        try:
            validate_inputs(_row(inputs, r))
        except ValueError as e:
            invalid[r] = str(e)
    return invalid


def _check_reachable(path: str, d: Distribution, target: Target, preset) -> None:
    """Refuse a dispersion whose whole range is invalid: its `_probe_values`, each set on
    the preset alone, all fail `validate_inputs` (every sample would be INVALID_INPUT)."""
    values = _probe_values(d, float(target.get(preset)))
    invalid = _invalid_rows(target.set(_broadcast(preset, len(values)), values), len(values))
    if len(invalid) == len(values):
        raise SweepSpecError(
            f"dispersions.{path!r}: every value of its range is invalid (probed "
            f"{len(values)} points of the {d.kind} law, from {np.min(values):.6g} to "
            f"{np.max(values):.6g}): {invalid[0]}"
        )


# ---- sampling ------------------------------------------------------------------------


def _uniforms(seed: int, field_name: str, indices: np.ndarray) -> np.ndarray:
    key = zlib.crc32(field_name.encode("utf-8"))
    out = np.empty(len(indices), dtype=np.float64)
    for j, i in enumerate(indices):
        raw = np.random.PCG64(np.random.SeedSequence([seed, int(i), key])).random_raw()
        out[j] = ((int(raw) >> 11) + 0.5) * 2.0**-53  # in (0, 1), never 0 or 1
    return out


def grid_size(spec: SweepSpec) -> int:
    """Number of points of the Cartesian product of the grid fields (1 if none)."""
    return int(
        np.prod(
            [len(d.points()) for d in spec.dispersions.values() if isinstance(d, Grid)],
            dtype=np.int64,
        )
    )


def draw(spec: SweepSpec, indices) -> dict[str, np.ndarray]:
    """The draws x (before `mode`) of each dispersed field for the given sample indices."""
    indices = _indices(indices)
    out = {}
    grids = [(k, d.points()) for k, d in spec.dispersions.items() if isinstance(d, Grid)]
    rem = indices % grid_size(spec)
    for k, pts in reversed(grids):  # last grid field varies fastest
        out[k] = pts[rem % len(pts)]
        rem = rem // len(pts)
    for k, d in spec.dispersions.items():
        if not isinstance(d, Grid):
            u = _uniforms(spec.seed, k, indices)
            out[k] = np.array([d.quantile(x) for x in u], dtype=np.float64)
    return {k: out[k] for k in spec.dispersions}


def sample_values(spec: SweepSpec, indices, base=None) -> dict[str, np.ndarray]:
    """The values each dispersed field takes (after `mode`, SI) for the sample indices."""
    base = base_inputs(spec) if base is None else base
    x = draw(spec, indices)
    out = {}
    for k, d in spec.dispersions.items():
        out[k] = _apply_mode(d.mode, float(resolve_field(k, base).get(base)), x[k])
    return out


def _indices(indices) -> np.ndarray:
    a = np.asarray(indices, dtype=np.int64).reshape(-1)
    if a.size and a.min() < 0:
        raise ValueError("sample indices must be >= 0")
    return a


def sample_inputs(spec: SweepSpec, index: int) -> tuple[Params, Scenario]:
    """(params, scenario) of one sample, as `simulate` takes them (validated)."""
    base = base_inputs(spec)
    values = sample_values(spec, [index], base)
    inputs = base
    for k, v in values.items():
        inputs = resolve_field(k, base).set(inputs, float(v[0]))
    validate_inputs(inputs)
    return inputs


@dataclass
class Batch:
    """A padded chunk: batched (params, scenario) with a leading axis of size `size`;
    the first `n` rows are the samples `indices`, the rest padding."""

    indices: np.ndarray
    values: dict[str, np.ndarray]
    inputs: tuple
    invalid: dict[int, str]
    n: int
    size: int


def _broadcast(tree, size):
    def b(x):
        if isinstance(x, np.ndarray):
            return np.array(np.broadcast_to(x, (size,) + x.shape), copy=True)
        return x

    return jax.tree.map(b, tree)


def _row(tree, i):
    return jax.tree.map(lambda x: x[i] if isinstance(x, np.ndarray) else x, tree)


def make_batch(spec: SweepSpec, indices, size: int | None = None, base=None) -> Batch:
    """Batched inputs for the sample `indices`, padded to `size` rows.  Rows whose values
    fail validation are replaced by a valid row (and listed in `invalid`)."""
    indices = _indices(indices)
    n = len(indices)
    size = n if size is None else size
    if not 0 < n <= size:
        raise ValueError(f"need 1 <= len(indices) <= size, got {n} and {size}")
    base = base_inputs(spec) if base is None else base
    values = sample_values(spec, indices, base)
    targets = {k: resolve_field(k, base) for k in values}
    inputs = _broadcast(base, size)
    for k, t in targets.items():
        inputs = t.set(inputs, values[k], rows=slice(0, n))
    invalid = _invalid_rows(inputs, n)
    good = [r for r in range(n) if r not in invalid]
    fill = _row(inputs, good[0]) if good else base
    for r in list(invalid) + list(range(n, size)):  # invalid rows and padding
        inputs = jax.tree.map(_put_row(r), inputs, fill)
    return Batch(indices, values, inputs, invalid, n, size)


def _put_row(r):
    def put(a, v):
        if isinstance(a, np.ndarray):
            a[r] = v
        return a

    return put


# ---- execution -----------------------------------------------------------------------

_RUNNERS: dict = {}


def _runner(solver: SolverSpec, devices: tuple):
    """A function (params, scenario) -> (status, summary, stats) as numpy arrays.

    One device: `simulate_batch` on the whole batch.  N devices: the batch (a multiple of
    N rows) is split into N contiguous sub-batches, each run by `simulate_batch` on its
    own device from its own thread.  Each device thus runs the single-device program
    (compiled once per device, in parallel, on the first chunk) with its own while loop:
    no step-by-step synchronisation between devices, and the same bits as one device.
    (A batch sharded with `NamedSharding` under one `jit` works too, but its vmapped
    while loop all-reduces its stop condition every step, which on XLA:CPU serialises the
    devices; `shard_map` fails inside lineax's root finder.)"""
    key = (solver, devices)
    if key in _RUNNERS:
        return _RUNNERS[key]
    cfg = solver.config()

    def local(params, scenario):
        r = simulate_batch(params, scenario, batch_params=True, batch_scenario=True, config=cfg)
        return jax.tree.map(np.asarray, (r.status, r.summary, r.stats))

    if len(devices) == 1:
        run = local
    else:

        def run(params, scenario):
            size = np.shape(params.m_s)[0]
            k = size // len(devices)
            outs: list = [None] * len(devices)

            def work(i):
                part = _rows((params, scenario), slice(i * k, (i + 1) * k))
                try:
                    outs[i] = local(*jax.device_put(part, devices[i]))
                except BaseException as e:  # noqa: BLE001 - re-raised in the caller
                    outs[i] = e

            # daemon threads: an aborted sweep (second Ctrl-C) does not wait for them
            threads = [
                threading.Thread(target=work, args=(i,), daemon=True, name=f"tether-jax-device-{i}")
                for i in range(len(devices))
            ]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            for o in outs:
                if isinstance(o, BaseException):
                    raise o
            return jax.tree.map(lambda *xs: np.concatenate(xs), *outs)

    _RUNNERS[key] = run
    return run


def _rows(tree, rows):
    return jax.tree.map(lambda x: x[rows] if isinstance(x, np.ndarray) else x, tree)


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
}
STEP_COLUMNS = ("num_steps", "num_accepted_steps", "num_rejected_steps")


def devices_for(chunk: int):
    """The devices a chunk is sharded over, and the compiled batch size: `chunk` rounded
    up to a multiple of the device count, and at least 2 rows per device (XLA compiles a
    batch of one row as a different, unbatched program whose rounding differs; from 2
    rows on, every row's result is the same bits whatever the batch size)."""
    devices = tuple(jax.local_devices())
    n = len(devices)
    return devices, max(-(-chunk // n) * n, 2 * n)


# ---- memory: reject a chunk larger than memory allows, before any compute -------------

HISTORY_COLUMNS = len(HISTORY_NAMES)  # the rows of Result.history
HOST_WORDS_PER_SAMPLE = 256  # the row's numpy inputs (~70 leaves) and output columns (~45)
MEMORY_SAFETY_FACTOR = 2  # headroom for XLA temporaries and buffers the count misses
MEMORY_FRACTION = 0.5  # share of the available memory one chunk may claim


class ChunkMemoryError(SweepSpecError):
    """The chunk size needs more memory than is available; the message says how much."""


def solver_stages(solver: SolverSpec) -> int:
    """Number of stages of the Runge-Kutta method (Dopri8: 14, Dopri5 and Tsit5: 7)."""
    return len(solver.config().solver.tableau.c) + 1


def estimate_sample_bytes(solver: SolverSpec) -> int:
    """A conservative estimate of the memory one member of a vmapped chunk needs [bytes].

    Counted in float64 words, for an augmented state of n_y = 21 + 7 entries (the model's
    state plus the running monitors) and s Runge-Kutta stages:

    * per saved point (n_save of them): the SaveAt buffer, n_y + 1 values, twice (the
      while loop's carry and its updated copy), and the 16 history columns with as many
      temporaries again, twice: 2 (n_y + 1) + 4 x 16 = 122 words;
    * per sample: 3 copies (carry, candidate step, selected) of the s + 3 stage-sized
      vectors (the s stage derivatives, y0, y1 and the error estimate), n_y words each;
      plus ~256 words of host-side inputs and output columns.

    The sum is doubled (`MEMORY_SAFETY_FACTOR`).  Against XLA:CPU's own buffer assignment
    (`compiled.memory_analysis()`: temporaries + arguments + outputs, per extra member of
    a dopri8 batch) it is 2.5-3x too large: 16 kB measured vs 50 kB estimated at
    n_save = 11, 325 kB vs 823 kB at n_save = 401, 1.6 MB vs 4.0 MB at n_save = 2001.
    """
    n_y = N_STATE + N_MONITOR
    per_point = 2 * (n_y + 1) + 4 * HISTORY_COLUMNS
    per_sample = 3 * (solver_stages(solver) + 3) * n_y + HOST_WORDS_PER_SAMPLE
    return 8 * MEMORY_SAFETY_FACTOR * (solver.n_save * per_point + per_sample)


def _meminfo(key: str) -> int | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                name, _, rest = line.partition(":")
                if name == key:
                    return int(rest.split()[0]) * 1024  # kB
    except (OSError, ValueError, IndexError):
        return None
    return None


def _cgroup_headroom() -> int | None:
    """Bytes left under a cgroup v2 memory limit (containers), or None if unlimited."""
    try:
        limit = Path("/sys/fs/cgroup/memory.max").read_text().strip()
        if limit == "max":
            return None
        used = int(Path("/sys/fs/cgroup/memory.current").read_text().strip())
        return max(int(limit) - used, 0)
    except (OSError, ValueError):
        return None


def available_memory() -> tuple[int, str]:
    """(bytes, where the number comes from): MemAvailable of /proc/meminfo, else the
    physical memory (sysconf), capped by what a cgroup v2 limit leaves."""
    avail, source = _meminfo("MemAvailable"), "MemAvailable"
    if avail is None:
        avail = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        source = "physical memory"
    headroom = _cgroup_headroom()
    if headroom is not None and headroom < avail:
        avail, source = headroom, "cgroup memory.max headroom"
    return int(avail), source


def _bytes(n: float) -> str:
    """`n` bytes in binary units, e.g. '10.1 GiB'."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if abs(n) < 1024 or unit == "TiB":
            return f"{n:.3g} {unit}"
        n /= 1024
    raise AssertionError("unreachable")


def check_chunk_memory(
    chunk: int,
    solver: SolverSpec,
    *,
    rows: int | None = None,
    available: tuple[int, str] | None = None,
    fraction: float = MEMORY_FRACTION,
    where: str = "",
) -> int:
    """Raise `ChunkMemoryError` when a chunk of `rows` members (the padded batch; default
    `devices_for(chunk)`) would need more than `fraction` of the available memory
    (default `available_memory()`) by `estimate_sample_bytes`.  Returns the estimate
    [bytes].  `where` names the machine in the message (e.g. a Dask worker)."""
    rows = devices_for(chunk)[1] if rows is None else rows
    per = estimate_sample_bytes(solver)
    avail, source = available_memory() if available is None else available
    budget = int(fraction * avail)
    need = rows * per
    if need > budget:
        padded = f" (padded to {rows} rows)" if rows != chunk else ""
        fit = budget // per
        advice = f"use a chunk of at most {fit}" if fit >= 1 else "free memory first"
        raise ChunkMemoryError(
            f"chunk {chunk}{padded} is larger than memory allows: about {per:,} bytes per "
            f"sample (estimated for n_save={solver.n_save}, {solver.name}) x {rows:,} = "
            f"{_bytes(need)}, but {_bytes(budget)} may be used ({fraction:.0%} of "
            f"{_bytes(avail)} {source}{' on ' + where if where else ''}); {advice}"
        )
    return need


def run_chunk(spec: SweepSpec, indices, *, chunk: int | None = None, base=None) -> dict:
    """Simulate the samples `indices` as one padded batch of `chunk` rows (default: the
    spec's chunk, rounded up to a multiple of the device count).  Returns columns
    (numpy arrays, one row per sample): sample, the dispersed fields, status,
    status_name, slack, error, the summary (SI; `SUMMARY_UNITS`) and step counts."""
    indices = _indices(indices)
    devices, size = devices_for(max(len(indices), spec.chunk if chunk is None else chunk))
    batch = make_batch(spec, indices, size, base)
    status, summary, stats = _runner(spec.solver, devices)(*batch.inputs)
    return _columns(batch, status, summary, stats)


def _columns(batch: Batch, status, summary, stats) -> dict:
    n = batch.n
    bad = np.zeros(n, dtype=bool)
    bad[list(batch.invalid)] = True
    status = np.where(bad, int(SampleStatus.INVALID_INPUT), status[:n]).astype(np.int32)
    cols: dict[str, np.ndarray] = {"sample": batch.indices.astype(np.int64)}
    cols.update({k: np.asarray(v, dtype=np.float64) for k, v in batch.values.items()})
    cols["status"] = status
    cols["status_name"] = np.array([SampleStatus(s).name.lower() for s in status], dtype=object)
    cols["slack"] = status == SampleStatus.SLACK
    cols["error"] = np.array([batch.invalid.get(r) for r in range(n)], dtype=object)
    keys = list(SUMMARY_UNITS) + [k for k in summary if k not in SUMMARY_UNITS]
    for k in keys:
        v = np.asarray(summary[k], dtype=np.float64)[:n].copy()
        v[bad] = np.nan
        cols[k] = v
    for k in STEP_COLUMNS:
        v = np.asarray(stats[k]).astype(np.int64)[:n].copy()
        v[bad] = 0
        cols[k] = v
    return cols


def run_samples(
    spec: SweepSpec, indices=None, *, chunk: int | None = None, progress: bool = False
) -> dict:
    """Simulate samples (default: all `spec.samples`) in chunks, in memory (no store).
    Returns the concatenated columns of `run_chunk`."""
    indices = np.arange(spec.samples) if indices is None else _indices(indices)
    chunk = spec.chunk if chunk is None else chunk
    check_chunk_memory(chunk, spec.solver)
    base = base_inputs(spec)
    parts = []
    bar = _progress(len(indices), 0, progress, spec.scenario)
    try:
        for s in range(0, len(indices), chunk):
            parts.append(run_chunk(spec, indices[s : s + chunk], chunk=chunk, base=base))
            bar.update(len(parts[-1]["sample"]))
    finally:
        bar.close()
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


_SHORT = {
    "reached_final_length": "ok",
    "slack": "slack",
    "solver_failure": "failed",
    "incomplete": "incomplete",
    "invalid_input": "invalid",
}


def _progress(total, initial, enabled, name):
    """One progress report per sweep: a bar on a terminal, a line per 10 % otherwise."""
    return CountProgress(f"sweep {name}", total, initial, unit="sample", enabled=enabled)


def _counts_note(counts: dict[str, int]) -> str:
    return ", ".join(f"{_SHORT[k]} {v}" for k, v in counts.items() if v)


class _StopRequest:
    """First SIGINT: note it (the loop stops after committing the chunk in flight);
    second: KeyboardInterrupt at once.  Only in the main thread; restores the handler."""

    def __init__(self):
        self.requested = False
        self._old = None
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handle)

    def _handle(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        print(
            "\ntether-jax: stopping after the chunk in flight is committed "
            "(Ctrl-C again to abort it)",
            file=sys.stderr,
        )

    def restore(self):
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
            self._old = None


INVALID_WARN_FRACTION = 0.10  # a store with more invalid_input rows than this is flagged


@dataclass
class SweepRun:
    """What `run_sweep` (or `sweep_cluster.run_sweep_cluster`) did: the store, how many
    samples it holds, how many this call computed, in how many chunks, the time spent
    computing (on a cluster: wall time from the first submission to the last commit),
    the status counts of this call, the INVALID_INPUT rows of the whole store
    (`invalid`; `warning` says so above `INVALID_WARN_FRACTION`), and the damaged parts
    that were moved aside and recomputed (`repaired`)."""

    path: Path
    samples: int
    done_before: int
    computed: int
    chunks: int
    seconds: float
    status_counts: dict[str, int]
    devices: int
    chunk: int
    workers: int = 0  # Dask workers (0: the embedded, in-process run)
    cluster: str | None = None  # the Dask scheduler's address, or None
    invalid: int = 0  # INVALID_INPUT rows in the whole store (of `samples`)
    repaired: list[str] = field(default_factory=list)  # damaged parts moved aside, redone

    @property
    def rate(self) -> float:
        return self.computed / self.seconds if self.seconds > 0 else float("nan")

    @property
    def invalid_fraction(self) -> float:
        return self.invalid / self.samples if self.samples else 0.0

    @property
    def warning(self) -> str | None:
        """One line when more than `INVALID_WARN_FRACTION` of the rows are invalid."""
        if self.invalid_fraction <= INVALID_WARN_FRACTION:
            return None
        return (
            f"{self.invalid:,} of {self.samples:,} samples ({self.invalid_fraction:.1%}) in "
            f"{self.path}/ are invalid_input (more than {INVALID_WARN_FRACTION:.0%}): their "
            f"drawn values fail validation and were not simulated; the 'error' column says "
            f"why (tether-jax report {self.path})"
        )


def with_overrides(
    spec: SweepSpec, *, samples: int | None = None, chunk: int | None = None
) -> SweepSpec:
    """`spec` with `samples`/`chunk` replaced where given (validated)."""
    changes = {k: v for k, v in (("samples", samples), ("chunk", chunk)) if v is not None}
    if not changes:
        return spec
    try:
        return dataclasses.replace(spec, **changes)
    except SweepSpecError as e:
        raise SweepSpecError(f"{e} (command-line override)") from None


def todo_samples(spec: SweepSpec, done: np.ndarray) -> np.ndarray:
    """The sample indices of `spec` not in `done` (sorted)."""
    return np.setdiff1d(np.arange(spec.samples, dtype=np.int64), done)


def status_counts() -> dict[str, int]:
    """A zero count per `SampleStatus` name."""
    return {s.name.lower(): 0 for s in SampleStatus}


def count_statuses(counts: dict[str, int], status) -> None:
    """Add a chunk's status column to `counts` (in place)."""
    for st in status:
        counts[SampleStatus(int(st)).name.lower()] += 1


def run_sweep(
    spec: SweepSpec,
    out,
    *,
    samples: int | None = None,
    chunk: int | None = None,
    progress: bool = True,
    on_chunk: Callable[[dict], None] | None = None,
) -> SweepRun:
    """Run (or resume) a sweep into the store at `out`.

    Everything is validated before any compute: the spec (and the `samples`/`chunk`
    overrides), the chunk's memory (`check_chunk_memory`: `ChunkMemoryError`), and the
    store, which must be new, empty, or hold this same sweep (same `spec.identity()`);
    otherwise `SweepSpecError`/`StoreError` and nothing is touched.
    Samples already in the store are skipped; the rest run in chunks, each committed
    atomically.  A committed part that fails its checksum (or size, or is missing) is
    moved aside to `_damaged/` and its samples are computed again (one line on stderr).
    The first Ctrl-C (SIGINT, in the main thread) lets the chunk in flight finish and be
    committed, then raises KeyboardInterrupt; a second one aborts that chunk; kill -9
    loses at most the chunk in flight.  Running the same call again resumes.
    `on_chunk(info)` is called after each commit.
    """
    from . import sweep_store

    spec = with_overrides(spec, samples=samples, chunk=chunk)
    devices, size = devices_for(spec.chunk)
    check_chunk_memory(spec.chunk, spec.solver, rows=size)
    base = base_inputs(spec)
    store = sweep_store.SweepStore.create_or_resume(out, spec)
    try:
        done = store.done_samples()
        todo = todo_samples(spec, done)
        counts = status_counts()
        bar = _progress(spec.samples, int(np.sum(done < spec.samples)), progress, spec.scenario)
        seconds, n_chunks = 0.0, 0
        stop = _StopRequest()
        try:
            if len(todo):
                bar.note(f"compiling, {len(devices)} device(s)")
            for s in range(0, len(todo), size):
                idx = todo[s : s + size]
                t0 = time.perf_counter()
                cols = run_chunk(spec, idx, chunk=size, base=base)
                seconds += time.perf_counter() - t0
                name = store.commit(cols, spec)
                n_chunks += 1
                count_statuses(counts, cols["status"])
                bar.note(_counts_note(counts))
                bar.update(len(idx))
                if on_chunk is not None:
                    on_chunk(
                        {
                            "part": name,
                            "samples": idx,
                            "done": len(done) + s + len(idx),
                            "total": spec.samples,
                        }
                    )
                if stop.requested and s + size < len(todo):
                    raise KeyboardInterrupt
        finally:
            stop.restore()
            bar.close()
        return SweepRun(
            path=store.path,
            samples=store.n_rows,
            done_before=len(done),
            computed=int(sum(counts.values())),
            chunks=n_chunks,
            seconds=seconds,
            status_counts=counts,
            devices=len(devices),
            chunk=size,
            invalid=store.invalid_rows(),
            repaired=list(store.repaired),
        )
    finally:
        store.close()
