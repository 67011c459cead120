"""Normal tail probabilities and the importance-sampling estimator (NumPy, float64)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..sweep.report import wilson

Z95 = 1.959963984540054  # the two-sided 95 % standard-normal quantile


def std_normal_sf(x: float) -> float:
    """Phi(-x) = P(Z > x), accurate in the far tail (erfc).

    Args:
        x: the point.

    Returns:
        The upper-tail probability.
    """
    return 0.5 * math.erfc(x / math.sqrt(2.0))


def log_std_normal_pdf(u) -> np.ndarray:
    """ln phi(u) of the d-dimensional standard normal, per row.

    Args:
        u: (n, d) points.

    Returns:
        (n,) log densities.
    """
    u = np.asarray(u, dtype=np.float64)
    return -0.5 * np.sum(u * u, axis=-1) - 0.5 * u.shape[-1] * math.log(2 * math.pi)


def log_mixture_pdf(u, centers, weights) -> np.ndarray:
    """ln h(u) of the mixture h = sum_j w_j phi(u - c_j), per row (log-sum-exp).

    Args:
        u: (n, d) points.
        centers: (m, d) the components' means.
        weights: (m,) their probabilities (sum 1).

    Returns:
        (n,) log densities.
    """
    u = np.asarray(u, dtype=np.float64)
    c = np.asarray(centers, dtype=np.float64).reshape(-1, u.shape[-1])
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    terms = np.stack(
        [math.log(wj) + log_std_normal_pdf(u - cj) for cj, wj in zip(c, w, strict=True)], -1
    )
    top = np.max(terms, axis=-1)
    return top + np.log(np.sum(np.exp(terms - top[:, None]), axis=-1))


@dataclass(frozen=True)
class Estimate:
    """A failure probability with its 95 % interval.

    Attributes:
        p: the estimate.
        low: the lower end of the 95 % interval (>= 0).
        high: its upper end.
        cov: the coefficient of variation of the estimate (its standard error / p; inf
            with no failure).
        samples: the samples used (those with a definite outcome).
        failures: the samples that failed.
        effective_samples: Kish's effective sample size of the failure weights,
            (sum w)^2 / sum w^2 over the failures (the plain count for Monte Carlo).
        method: "monte_carlo" (Wilson interval) or "importance" (normal interval of the
            weighted mean; with no failure, the upper end is 3 / n times the largest
            likelihood ratio among the samples: the rule of three on the sampling
            density, a bound only where the ratio on the failure domain is no larger).
    """

    p: float
    low: float
    high: float
    cov: float
    samples: int
    failures: int
    effective_samples: float
    method: str

    def to_dict(self) -> dict:
        """JSON-ready."""
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def monte_carlo(failed) -> Estimate:
    """Plain Monte Carlo: the failure fraction with the Wilson 95 % interval.

    Args:
        failed: (n,) booleans.

    Returns:
        The `Estimate`.

    Raises:
        ValueError: no sample.
    """
    f = np.asarray(failed, dtype=bool).reshape(-1)
    n = f.size
    if n == 0:
        raise ValueError("no sample to estimate from")
    k = int(f.sum())
    p = k / n
    low, high = wilson(k, n, Z95)
    cov = math.sqrt((1 - p) / (n * p)) if k else math.inf
    return Estimate(p, low, high, cov, n, k, float(k), "monte_carlo")


def importance(failed, log_ratio) -> Estimate:
    """Importance sampling: P = mean(1[failed] w), w = phi(u) / h(u) the likelihood ratio.

    Unbiased for any sampling density h that covers the failure domain; the 95 %
    interval is the normal one of the weighted mean (its variance estimated from the
    same samples).

    Args:
        failed: (n,) booleans.
        log_ratio: (n,) ln w = ln phi(u) - ln h(u) of each sample.

    Returns:
        The `Estimate`.

    Raises:
        ValueError: no sample, or the lengths differ.
    """
    f = np.asarray(failed, dtype=bool).reshape(-1)
    lw = np.asarray(log_ratio, dtype=np.float64).reshape(-1)
    if f.size == 0 or f.size != lw.size:
        raise ValueError(f"need as many log ratios as samples (>= 1), got {lw.size} and {f.size}")
    n = f.size
    w = np.where(f, np.exp(lw), 0.0)
    p = float(np.mean(w))
    k = int(f.sum())
    if k == 0:
        high = 3.0 / n * float(np.exp(np.max(lw)))
        return Estimate(0.0, 0.0, min(1.0, high), math.inf, n, 0, 0.0, "importance")
    se = float(np.std(w, ddof=1) / math.sqrt(n)) if n > 1 else math.inf
    ess = float(np.sum(w) ** 2 / np.sum(w * w))
    return Estimate(p, max(0.0, p - Z95 * se), p + Z95 * se, se / p, n, k, ess, "importance")


def monte_carlo_equivalent(p: float, cov: float) -> float:
    """The plain Monte Carlo samples with the same coefficient of variation:
    n = (1 - p) / (p cov^2).

    Args:
        p: the probability (> 0).
        cov: the target coefficient of variation (> 0).

    Returns:
        n (inf when p or cov is 0 or not finite).
    """
    if not (p > 0 and math.isfinite(cov) and cov > 0):
        return math.inf
    return (1 - p) / (p * cov * cov)
