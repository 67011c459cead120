"""The distributions of a sweep spec's dispersions: each maps u in (0, 1) to a draw x by
its inverse CDF (reproducible: `_sampling.py`), and a mode maps x to the field's value.

Each random law also maps a standard-normal coordinate z to x exactly and back
(`from_standard_normal`, `to_standard_normal`: the Rosenblatt transform of one
independent input, x = F^-1(Phi(z)), written per law so that it is exact in the tails
and differentiable in JAX).  Importance sampling (`SweepSpec.importance`) and the
reliability analysis (`tether_jax.reliability`) work in z."""

from __future__ import annotations

import dataclasses
import math
import statistics
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import ClassVar

import jax.numpy as jnp
import numpy as np
from jax.scipy.special import ndtr, ndtri

from ._checks import SweepSpecError, _integer, _number

MODES = ("absolute", "offset", "scale")


_NEUTRAL = {"offset": 0.0, "scale": 1.0}


def _std_normal_cdf(x: float) -> float:
    return 0.5 * math.erfc(-x / math.sqrt(2.0))


_STD_NORMAL = statistics.NormalDist()


def _std_normal_quantile(u: float) -> float:
    return _STD_NORMAL.inv_cdf(min(max(u, 1e-300), 1.0 - 2.0**-53))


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
        """The distribution as its TOML/JSON table: "dist", the parameters given, "mode"."""
        d = {"dist": self.kind}
        for k in self.keys:
            v = getattr(self, k)
            if v is not None:
                d[k] = list(v) if isinstance(v, tuple) else v
        d["mode"] = self.mode
        return d


@dataclass(frozen=True, kw_only=True)
class Normal(_Dist):
    """x ~ N(mean, std^2).

    Attributes:
        std: the standard deviation (>= 0).
        mean: the mean; optional with mode "offset" (0) or "scale" (1).
        mode: how a draw becomes the field's value (`MODES`).
    """

    std: float
    mean: float | None = None
    kind: ClassVar[str] = "normal"
    keys: ClassVar[tuple[str, ...]] = ("mean", "std")

    def check(self, where):
        """Validate (and normalize the numbers of) the parameters in place.

        Args:
            where: prefix of the error messages.

        Raises:
            SweepSpecError: an unknown mode, or a parameter missing or out of range.
        """
        self._check_mode(where)
        object.__setattr__(self, "std", _number(where, "std", self.std))
        object.__setattr__(self, "mean", _number(where, "mean", self.mean, required=False))
        if self.std < 0:
            raise SweepSpecError(f"{where}: std must be >= 0, got {self.std!r}")
        self._center(where, "mean", self.mean)

    def quantile(self, u):
        """The inverse CDF.

        Args:
            u: a probability in (0, 1).

        Returns:
            The draw x (before the mode).
        """
        return self._center("", "mean", self.mean) + self.std * _std_normal_quantile(u)

    def from_standard_normal(self, z):
        """x = mean + std z (exact; JAX-differentiable).

        Args:
            z: standard-normal coordinate(s).

        Returns:
            The draw(s) x (before the mode).
        """
        return self._center("", "mean", self.mean) + self.std * jnp.asarray(z)

    def to_standard_normal(self, x):
        """z = (x - mean) / std, the inverse of `from_standard_normal` (std > 0).

        Args:
            x: draw(s) (before the mode).

        Returns:
            The standard-normal coordinate(s) z.
        """
        return (jnp.asarray(x) - self._center("", "mean", self.mean)) / self.std


@dataclass(frozen=True, kw_only=True)
class Uniform(_Dist):
    """x ~ U(low, high).

    Attributes:
        low: the lower bound (< high).
        high: the upper bound.
        mode: how a draw becomes the field's value (`MODES`).
    """

    low: float
    high: float
    kind: ClassVar[str] = "uniform"
    keys: ClassVar[tuple[str, ...]] = ("low", "high")

    def check(self, where):
        """Validate (and normalize the numbers of) the parameters in place.

        Args:
            where: prefix of the error messages.

        Raises:
            SweepSpecError: an unknown mode, or a parameter missing or out of range.
        """
        self._check_mode(where)
        for k in ("low", "high"):
            object.__setattr__(self, k, _number(where, k, getattr(self, k)))
        if not self.low < self.high:
            raise SweepSpecError(
                f"{where}: low must be < high, got low={self.low!r}, high={self.high!r}"
            )

    def quantile(self, u):
        """The inverse CDF.

        Args:
            u: a probability in (0, 1).

        Returns:
            The draw x (before the mode).
        """
        return self.low + (self.high - self.low) * u

    def from_standard_normal(self, z):
        """x = low + (high - low) Phi(z) (JAX-differentiable).

        Args:
            z: standard-normal coordinate(s).

        Returns:
            The draw(s) x (before the mode).
        """
        return self.low + (self.high - self.low) * ndtr(jnp.asarray(z))

    def to_standard_normal(self, x):
        """z = Phi^-1((x - low) / (high - low)), the inverse of `from_standard_normal`.

        Args:
            x: draw(s) in (low, high) (before the mode).

        Returns:
            The standard-normal coordinate(s) z.
        """
        return ndtri((jnp.asarray(x) - self.low) / (self.high - self.low))


@dataclass(frozen=True, kw_only=True)
class LogNormal(_Dist):
    """x = median * exp(sigma z), z ~ N(0, 1).

    Attributes:
        sigma: the standard deviation of ln x (>= 0).
        median: the median (> 0); optional with mode "scale" (1).
        mode: how a draw becomes the field's value (`MODES`).
    """

    sigma: float
    median: float | None = None
    kind: ClassVar[str] = "lognormal"
    keys: ClassVar[tuple[str, ...]] = ("median", "sigma")

    def check(self, where):
        """Validate (and normalize the numbers of) the parameters in place.

        Args:
            where: prefix of the error messages.

        Raises:
            SweepSpecError: an unknown mode, or a parameter missing or out of range.
        """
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
        """The inverse CDF.

        Args:
            u: a probability in (0, 1).

        Returns:
            The draw x (before the mode).
        """
        median = 1.0 if self.median is None else self.median
        return median * math.exp(self.sigma * _std_normal_quantile(u))

    def from_standard_normal(self, z):
        """x = median exp(sigma z) (exact; JAX-differentiable).

        Args:
            z: standard-normal coordinate(s).

        Returns:
            The draw(s) x (before the mode).
        """
        median = 1.0 if self.median is None else self.median
        return median * jnp.exp(self.sigma * jnp.asarray(z))

    def to_standard_normal(self, x):
        """z = ln(x / median) / sigma, the inverse of `from_standard_normal` (sigma > 0).

        Args:
            x: draw(s) > 0 (before the mode).

        Returns:
            The standard-normal coordinate(s) z.
        """
        median = 1.0 if self.median is None else self.median
        return jnp.log(jnp.asarray(x) / median) / self.sigma


@dataclass(frozen=True, kw_only=True)
class TruncNormal(_Dist):
    """x ~ N(mean, std^2) conditioned on low <= x <= high.

    Attributes:
        std: the standard deviation of the untruncated normal (> 0).
        low: the lower bound of x (< high).
        high: the upper bound of x.
        mean: the mean of the untruncated normal; optional with mode "offset" (0) or
            "scale" (1).
        mode: how a draw becomes the field's value (`MODES`).
    """

    std: float
    low: float
    high: float
    mean: float | None = None
    kind: ClassVar[str] = "truncnormal"
    keys: ClassVar[tuple[str, ...]] = ("mean", "std", "low", "high")

    def check(self, where):
        """Validate (and normalize the numbers of) the parameters in place.

        Args:
            where: prefix of the error messages.

        Raises:
            SweepSpecError: an unknown mode, or a parameter missing or out of range.
        """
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
        """The inverse CDF.

        Args:
            u: a probability in (0, 1).

        Returns:
            The draw x (before the mode).
        """
        m = self._center("", "mean", self.mean)
        a, b = self._bounds()
        sign = 1.0
        if a > 0:  # upper tail: sample the mirror image, where the CDF is accurate
            a, b, sign = -b, -a, -1.0
        pa, pb = _std_normal_cdf(a), _std_normal_cdf(b)
        z = _std_normal_quantile(pa + u * (pb - pa))
        z = min(max(z, a), b)
        return m + self.std * sign * z

    def from_standard_normal(self, z):
        """x = F^-1(Phi(z)) of the truncated law (JAX-differentiable; increasing in z).

        Computed on the side of the mean where the normal CDF is accurate (as
        `quantile`), so that both tails of z reach the bounds without cancellation.

        Args:
            z: standard-normal coordinate(s).

        Returns:
            The draw(s) x in [low, high] (before the mode).
        """
        m = self._center("", "mean", self.mean)
        a, b = self._bounds()
        z = jnp.asarray(z)
        if a > 0:  # upper tail: the mirror image, z -> -z
            pa, pb = _std_normal_cdf(-b), _std_normal_cdf(-a)
            y = ndtri(pa + ndtr(-z) * (pb - pa))
            return m - self.std * jnp.clip(y, -b, -a)
        pa, pb = _std_normal_cdf(a), _std_normal_cdf(b)
        y = ndtri(pa + ndtr(z) * (pb - pa))
        return m + self.std * jnp.clip(y, a, b)

    def to_standard_normal(self, x):
        """The inverse of `from_standard_normal`.

        Args:
            x: draw(s) in (low, high) (before the mode).

        Returns:
            The standard-normal coordinate(s) z.
        """
        m = self._center("", "mean", self.mean)
        a, b = self._bounds()
        y = (jnp.asarray(x) - m) / self.std
        if a > 0:
            pa, pb = _std_normal_cdf(-b), _std_normal_cdf(-a)
            return -ndtri((ndtr(-y) - pa) / (pb - pa))
        pa, pb = _std_normal_cdf(a), _std_normal_cdf(b)
        return ndtri((ndtr(y) - pa) / (pb - pa))


@dataclass(frozen=True, kw_only=True)
class Grid(_Dist):
    """Deterministic values: `values`, or `num` evenly spaced points in [low, high].

    Attributes:
        values: the values (not with low/high/num).
        low: the first point.
        high: the last point (> low when num > 1).
        num: the number of points (>= 1).
        mode: how a value becomes the field's value (`MODES`).
    """

    values: tuple[float, ...] | None = None
    low: float | None = None
    high: float | None = None
    num: int | None = None
    kind: ClassVar[str] = "grid"
    keys: ClassVar[tuple[str, ...]] = ("values", "low", "high", "num")

    def check(self, where):
        """Validate (and normalize the numbers of) the parameters in place.

        Args:
            where: prefix of the error messages.

        Raises:
            SweepSpecError: an unknown mode, or a parameter missing or out of range.
        """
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
        """The grid's values (float64), in order."""
        if self.values is not None:
            return np.asarray(self.values, dtype=np.float64)
        return np.linspace(self.low, self.high, self.num)


DISTRIBUTIONS: dict[str, type[_Dist]] = {
    c.kind: c for c in (Normal, Uniform, LogNormal, TruncNormal, Grid)
}


Distribution = Normal | Uniform | LogNormal | TruncNormal | Grid

# the laws with a standard-normal transform (every one but Grid)
RandomDistribution = Normal | Uniform | LogNormal | TruncNormal


def distribution_from_dict(table: Mapping, where: str = "dispersion") -> Distribution:
    """A distribution from its TOML/JSON table.

    The parameters are not checked here: `SweepSpec` calls the distribution's `check`.

    Args:
        table: e.g. {"dist": "normal", "std": 1.0, ...}.
        where: prefix of the error messages.

    Returns:
        The `Distribution`.

    Raises:
        SweepSpecError: not a table, an unknown "dist", an unknown key or a required key
            missing.
    """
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


def _apply_mode(mode: str, preset: float, x):
    """The field's value for the draw(s) x: x ("absolute"), preset + x ("offset") or
    preset * x ("scale")."""
    if mode == "offset":
        return preset + x
    if mode == "scale":
        return preset * x
    return x


PROBE_QUANTILES = (1e-9, 1e-3, 0.05, 0.25, 0.5, 0.75, 0.95, 1 - 1e-3, 1 - 1e-9)


def _probe_values(d: Distribution, preset: float) -> np.ndarray:
    """Values (after `mode`) spanning the support of `d`: every grid point, or the
    quantiles `PROBE_QUANTILES` of the other laws."""
    if isinstance(d, Grid):
        x = d.points()
    else:
        x = np.array([d.quantile(u) for u in PROBE_QUANTILES], dtype=np.float64)
    return np.asarray(_apply_mode(d.mode, preset, x), dtype=np.float64)
