"""The sweep spec: scenario, sample count, seed, fixed changes (`set`), options, solver and
dispersions; validated at construction, serialized to and from TOML/JSON tables."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..model import SCENARIOS, ModelOptions, Params, Scenario, System, get_scenario
from ..model import assumed_modes_system as ams
from ..model.assumed_modes import ModeCounts
from ..solve import SOLVERS, SolverConfig
from ._batches import _broadcast, _invalid_rows, _to_numpy, validate_inputs
from ._checks import SweepSpecError, _integer, _number
from ._distributions import Distribution, Grid, _Dist, _probe_values, distribution_from_dict
from .fields import Target, resolve_field


@dataclass(frozen=True, kw_only=True)
class SolverSpec:
    """Integrator settings for every sample (see `tether_jax.SolverConfig`).

    Attributes:
        name: the solver, one of `SOLVERS`.
        rtol: relative tolerance (> 0).
        atol: absolute tolerance (> 0).
        max_steps: the step limit (>= 1).
        n_save: only sets the grid used for the mean tension below 3 km (histories are
            not stored); >= 2.
        t1_factor: the solve integrates to t1_factor times the schedule's nominal angle
            (> 0).
    """

    name: str = "dopri8"
    rtol: float = 1e-6
    atol: float = 1e-8
    max_steps: int = 400_000
    n_save: int = 401
    t1_factor: float = 1.3

    def check(self, where="solver"):
        """Validate (and normalize the numbers of) these settings in place.

        Args:
            where: prefix of the error messages.

        Raises:
            SweepSpecError: an unknown solver name or a number out of range.
        """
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
        """The `SolverConfig` of these settings (the solver by its name in `SOLVERS`).

        Returns:
            The `SolverConfig`.
        """
        return SolverConfig(
            solver=self.name,
            rtol=self.rtol,
            atol=self.atol,
            max_steps=self.max_steps,
            n_save=self.n_save,
            t1_factor=self.t1_factor,
        )

    def to_dict(self) -> dict:
        """The settings as a plain dict (the spec's [solver] table)."""
        return dataclasses.asdict(self)


_SPEC_KEYS = (
    "scenario",
    "samples",
    "seed",
    "chunk",
    "set",
    "options",
    "solver",
    "dispersions",
    "importance",
    "modes",
)


@dataclass(frozen=True, kw_only=True)
class ImportanceSampling:
    """Draw the random dispersions from a shifted standard-normal mixture.

    Without it a sample's standard-normal coordinates are z = Phi^-1(U) (U the sample's
    reproducible uniform per field, `_sampling.py`).  With it, sample i takes component j
    of the mixture (j drawn from its own reproducible uniform, with probability
    weights[j]) and u = z + centers[j]; each field's value is then
    `from_standard_normal(u)` of its law.  The density of u is
    h(u) = sum_j weights[j] phi(u - centers[j]); `tether_jax.reliability` turns a
    store of such samples into an unbiased failure probability with the likelihood ratio
    phi(u) / h(u).  A TOML spec gives it as

        [importance]
        weights = [1.0]
        [[importance.centers]]
        "q0.alpha" = 2.5              # standard-normal units; fields left out: 0

    Attributes:
        centers: per component, {field path: shift in standard-normal units}; every
            path a dispersed field with a random (not grid) law.
        weights: per component, its probability (> 0; normalized at construction).

    Raises:
        SweepSpecError: no component, a non-finite shift, a weight <= 0, or the lengths
            of centers and weights differ (`check`, at the spec's construction).
    """

    centers: tuple[Mapping[str, float], ...]
    weights: tuple[float, ...] | None = None

    def check(self, dispersions: Mapping[str, Distribution], where: str = "importance"):
        """Validate against the spec's dispersions and normalize in place.

        Args:
            dispersions: the spec's {field: distribution}.
            where: prefix of the error messages.

        Raises:
            SweepSpecError: as in the class docstring, or a center naming a field that is
                not a random dispersion.
        """
        centers = self.centers
        if isinstance(centers, Mapping) or not isinstance(centers, tuple | list) or not centers:
            raise SweepSpecError(f"{where}: 'centers' must be a non-empty list of tables")
        clean = []
        for j, c in enumerate(centers):
            if not isinstance(c, Mapping):
                raise SweepSpecError(f"{where}.centers[{j}]: must be a table {{field = shift}}")
            row = {}
            for k, v in c.items():
                d = dispersions.get(k)
                if d is None or isinstance(d, Grid):
                    raise SweepSpecError(
                        f"{where}.centers[{j}]: {k!r} is not a random dispersion of the spec"
                    )
                row[k] = _number(f"{where}.centers[{j}]", k, v)
            clean.append(row)
        w = self.weights
        if w is None:
            w = [1.0] * len(clean)
        if isinstance(w, str | Mapping) or len(w) != len(clean):
            raise SweepSpecError(f"{where}: 'weights' must list one number per center")
        w = [_number(f"{where}", "weights[]", v) for v in w]
        if not all(v > 0 for v in w):
            raise SweepSpecError(f"{where}: every weight must be > 0, got {w}")
        total = math.fsum(w)
        object.__setattr__(self, "centers", tuple(clean))
        object.__setattr__(self, "weights", tuple(v / total for v in w))

    def to_dict(self) -> dict:
        """The table: {"centers": [...], "weights": [...]}."""
        return {"centers": [dict(c) for c in self.centers], "weights": list(self.weights)}

    @classmethod
    def from_dict(cls, d: Mapping) -> ImportanceSampling:
        """From its TOML/JSON table (checked by the spec).

        Args:
            d: {"centers": [...], "weights": [...]}.

        Returns:
            The `ImportanceSampling`.

        Raises:
            SweepSpecError: not a table, or an unknown key.
        """
        if isinstance(d, ImportanceSampling):
            return d
        if not isinstance(d, Mapping):
            raise SweepSpecError("importance: must be a table with 'centers'")
        bad = [k for k in d if k not in ("centers", "weights")]
        if bad or "centers" not in d:
            raise SweepSpecError("importance: expected the keys 'centers' and (optional) 'weights'")
        c = d["centers"]
        return cls(
            centers=tuple(c) if isinstance(c, list | tuple) else c,
            weights=None if d.get("weights") is None else tuple(d["weights"]),
        )


@dataclass(frozen=True, kw_only=True)
class SweepSpec:
    """A Monte Carlo sweep.

    Construction validates everything: field names against the scenario, distribution
    parameters, counts, and that each dispersion can draw a valid value (its
    `PROBE_QUANTILES`, or grid points, set on the preset alone must not all fail
    validation).  `samples` and `chunk` are how much and how to run, not what: a store
    written with one can be resumed or extended with another (see `identity`).

    Attributes:
        scenario: the preset scenario, a key of `SCENARIOS` (e.g. "fig4").
        samples: the sample count (>= 1).
        seed: the seed of the draws (>= 0).
        dispersions: {field path: distribution}; a table (TOML/JSON dict) is converted
            by `distribution_from_dict`.
        set: {field path: value}, fixed changes to the preset (SI).
        options: `ModelOptions` fields of the preset (booleans, numbers or strings).
        solver: the `SolverSpec` of every sample.
        chunk: the samples per vmapped batch (>= 1).
        importance: None (draws from the dispersions' own laws), or the
            `ImportanceSampling` mixture the random draws are taken from (a table is
            converted).
        modes: None (the paper's A1-A8 model, the default), or "NxP": the
            assumed-modes tether with n transverse modes per plane and p longitudinal
            ones (`model.assumed_modes`, `solve.simulate_assumed_modes_batch`), for the
            sweep and for tuning on the spec; refused where that model does not apply
            (`assumed_modes_system.check_supported`).

    Raises:
        SweepSpecError: at construction, naming the first invalid entry.
    """

    scenario: str
    samples: int
    seed: int
    dispersions: Mapping[str, Distribution] = field(default_factory=dict)
    set: Mapping[str, float] = field(default_factory=dict)
    options: Mapping[str, Any] = field(default_factory=dict)
    solver: SolverSpec = field(default_factory=SolverSpec)
    chunk: int = 64
    importance: ImportanceSampling | None = None
    modes: str | None = None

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
        if self.importance is not None:
            imp = ImportanceSampling.from_dict(self.importance)
            imp.check(disp)
            object.__setattr__(self, "importance", imp)
        if self.modes is not None:
            object.__setattr__(self, "modes", _check_modes(self.modes, preset, disp))

    @property
    def mode_counts(self) -> ModeCounts | None:
        """The `ModeCounts` of `modes` (None: the A1-A8 model)."""
        return None if self.modes is None else ModeCounts.parse(self.modes)

    # ---- serialization ---------------------------------------------------------------
    def to_dict(self) -> dict:
        """The spec as a plain, JSON-ready dict (the keys of a TOML spec).

        "importance" appears only when set (a plain spec's dict, and so its
        `spec_hash`, is what it was before importance sampling existed).
        """
        d = {
            "scenario": self.scenario,
            "samples": self.samples,
            "seed": self.seed,
            "chunk": self.chunk,
            "set": dict(self.set),
            "options": dict(self.options),
            "solver": self.solver.to_dict(),
            "dispersions": {k: d.to_dict() for k, d in self.dispersions.items()},
        }
        if self.importance is not None:
            d["importance"] = self.importance.to_dict()
        if self.modes is not None:
            d["modes"] = self.modes
        return d

    def identity(self) -> dict:
        """What defines the samples and their results: everything but samples and chunk.

        Returns:
            `to_dict()` without "samples" and "chunk".
        """
        d = self.to_dict()
        del d["samples"], d["chunk"]
        return d

    @property
    def spec_hash(self) -> str:
        """The SHA-256 (hex) of the compact JSON of `identity()`."""
        blob = json.dumps(self.identity(), separators=(",", ":"), allow_nan=False)
        return hashlib.sha256(blob.encode()).hexdigest()

    @classmethod
    def from_dict(cls, d: Mapping, source: str = "spec") -> SweepSpec:
        """A spec from a TOML/JSON table.

        Args:
            d: the table.
            source: prefix of the error messages (e.g. the file name).

        Returns:
            The validated `SweepSpec`.

        Raises:
            SweepSpecError: the table is invalid.
        """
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
            importance=d.get("importance"),
            modes=d.get("modes"),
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
    """Read and validate a TOML sweep spec.

    Args:
        path: the TOML file.

    Returns:
        The `SweepSpec`.

    Raises:
        SweepSpecError: naming the file and the problem (missing, unreadable, malformed
            TOML, invalid spec).
    """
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


def _check_modes(modes, preset, dispersions) -> str:
    """The spec's `modes` in its canonical "NxP" form, where that model applies.

    Raises:
        SweepSpecError: not "NxP" with counts >= 1, or the preset (after `set`) or a
            dispersed field is what the assumed-modes tether does not model.
    """
    if not isinstance(modes, str):
        raise SweepSpecError(f'modes: must be a string NxP (e.g. "3x3"), got {modes!r}')
    try:
        counts = ModeCounts.parse(modes)
    except ValueError as e:
        raise SweepSpecError(f"modes: {e}") from None
    params, scenario = preset
    try:
        ams.check_supported(System(params, scenario.control, scenario.schedule, scenario.options))
    except ValueError as e:
        raise SweepSpecError(f"modes: {e}") from None
    if "params.eccentricity" in dispersions:
        raise SweepSpecError(
            "modes: the assumed-modes tether models circular orbits only; "
            "params.eccentricity cannot be dispersed"
        )
    return counts.label


def _preset(scenario: str, options: Mapping) -> tuple[Params, Scenario]:
    kw = {}
    if options:
        try:
            kw["options"] = ModelOptions(**options)
        except (TypeError, ValueError) as e:
            raise SweepSpecError(f"options: {e}") from None
    return _to_numpy((Params(), get_scenario(scenario, **kw)))


def base_inputs(spec: SweepSpec) -> tuple[Params, Scenario]:
    """The inputs of the spec's preset after `set`.

    Args:
        spec: the `SweepSpec`.

    Returns:
        (params, scenario) with numpy float64 leaves.

    Raises:
        SweepSpecError: invalid options or `set` paths.
    """
    inputs = _preset(spec.scenario, spec.options)
    for path, v in spec.set.items():
        inputs = resolve_field(path, inputs).set(inputs, v)
    return inputs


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


def with_overrides(
    spec: SweepSpec, *, samples: int | None = None, chunk: int | None = None
) -> SweepSpec:
    """A spec with samples / chunk replaced where given (validated).

    Args:
        spec: the `SweepSpec`.
        samples: the new sample count, or None.
        chunk: the new chunk size, or None.

    Returns:
        The new `SweepSpec` (`spec` itself when nothing is given).

    Raises:
        SweepSpecError: an invalid value (marked as a command-line override).
    """
    changes = {k: v for k, v in (("samples", samples), ("chunk", chunk)) if v is not None}
    if not changes:
        return spec
    try:
        return dataclasses.replace(spec, **changes)
    except SweepSpecError as e:
        raise SweepSpecError(f"{e} (command-line override)") from None
