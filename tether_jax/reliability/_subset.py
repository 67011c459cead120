"""Subset simulation (Au and Beck 2001) with adaptive conditional sampling (Papaioannou,
Betz, Zwirglmaier and Straub 2015): P(g <= 0) as a product of conditional probabilities
of nested levels g <= b_1 > b_2 > ... , each estimated by Markov chains started from the
previous level's samples.  No gradient and no design point are needed, so it covers
margins that are rough, have several failure regions, or never reach 0 (then the last
level bounds P from above).  NumPy orchestration; the margin is any batched callable."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np

from ._stats import Z95


@dataclass
class SubsetSettings:
    """The sample sizes and the chains' step control of `subset_simulation`.

    Attributes:
        samples: N, samples per level (N p0 chains of length 1 / p0 after level 0).
        p0: the conditional probability of each level (0 < p0 <= 0.5; N p0 and 1 / p0
            must be integers).  0.1 is the usual choice; a larger p0 needs fewer
            sequential batches per decade of probability (1 / (p0 log10(1 / p0)): 10 at
            0.1, 7.2 at 0.2), each a batch of N p0 retrievals.
        max_levels: the intermediate levels at most; when the last one's threshold is
            still above 0, the result is an upper bound P(g <= b_last) (no failure seen).
        seed: the seed of the draws (each level and step has its own stream, so a
            resumed run draws the same numbers).
        target_acceptance: the acceptance rate the conditional sampler adapts its
            spread to (0.44, Papaioannou et al. 2015).
        initial_scale: lambda at the first step of each level (the spread is
            min(1, lambda sigma_j), sigma_j the seeds' standard deviation along u_j).

    Raises:
        ValueError: a value out of range.
    """

    samples: int = 500
    p0: float = 0.1
    max_levels: int = 10
    seed: int = 0
    target_acceptance: float = 0.44
    initial_scale: float = 0.6

    def __post_init__(self):
        if not (isinstance(self.samples, int) and self.samples >= 2):
            raise ValueError(f"samples must be an integer >= 2, got {self.samples!r}")
        if not (isinstance(self.p0, int | float) and 0 < self.p0 <= 0.5):
            raise ValueError(f"p0 must be in (0, 0.5], got {self.p0!r}")
        seeds, length = self.samples * self.p0, 1.0 / self.p0
        if abs(seeds - round(seeds)) > 1e-9 or abs(length - round(length)) > 1e-9:
            raise ValueError(
                f"samples * p0 and 1 / p0 must be integers, got samples={self.samples}, "
                f"p0={self.p0}"
            )
        if not (isinstance(self.max_levels, int) and self.max_levels >= 1):
            raise ValueError(f"max_levels must be an integer >= 1, got {self.max_levels!r}")
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")
        if not (0 < self.target_acceptance < 1):
            raise ValueError(f"target_acceptance must be in (0, 1), got {self.target_acceptance}")
        if not (math.isfinite(self.initial_scale) and self.initial_scale > 0):
            raise ValueError(f"initial_scale must be > 0, got {self.initial_scale!r}")

    @property
    def chains(self) -> int:
        """N p0: the seeds of a level, one chain each."""
        return int(round(self.samples * self.p0))

    @property
    def chain_length(self) -> int:
        """1 / p0: the states per chain, its seed included."""
        return int(round(1.0 / self.p0))


@dataclass
class SubsetResult:
    """A subset-simulation estimate.

    Attributes:
        p: the estimate of P(g <= 0), or, when `bound`, of P(g <= b_last) >= P(g <= 0).
        low, high: the 95 % interval (log-normal, from `cov_conservative`).
        cov: the coefficient of variation sqrt(sum_k delta_k^2) (the levels' estimates
            taken as uncorrelated, Au and Beck 2001 eq. 27: a lower bound of the true one).
        cov_conservative: sum_k delta_k (fully correlated levels: an upper bound).
        bound: no sample reached g <= 0 within `max_levels`; p is an upper estimate.
        stop: why it stopped: "failure level reached" (N p0 or more samples with
            g <= 0) or "max_levels reached".
        thresholds: b_k of the intermediate levels (the last level's threshold is 0).
        levels: per level: threshold, conditional probability, delta, the chains'
            correlation factor gamma, acceptance rate, lambda.
        evaluations: margin evaluations spent (the retrievals).
        undetermined: evaluations whose margin was NaN (counted as not in any level).
        samples: per level, the (N, dim) points and (N,) margins (JSON-ready lists).
        settings: the `SubsetSettings` as a dict.
    """

    p: float
    low: float
    high: float
    cov: float
    cov_conservative: float
    bound: bool
    stop: str
    thresholds: list
    levels: list
    evaluations: int
    undetermined: int
    samples: list = field(default_factory=list)
    settings: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-ready."""
        return asdict(self)


def _rng(settings: SubsetSettings, level: int, step: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([settings.seed, level, step]))


def chain_correlation(indicator) -> float:
    """The correlation factor gamma of a level's estimate (Au and Beck 2001, eq. 29).

    gamma = 2 sum_{tau=1}^{L-1} (1 - tau / L) rho(tau), rho the autocorrelation of the
    indicator along the chains, averaged over the chains.

    Args:
        indicator: (chains, L) booleans (or 0/1), one row per chain.

    Returns:
        gamma (0 for independent states or a constant indicator).
    """
    ind = np.asarray(indicator, dtype=np.float64)
    nc, length = ind.shape
    p = ind.mean()
    r0 = p * (1 - p)
    if r0 <= 0 or length < 2:
        return 0.0
    gamma = 0.0
    for tau in range(1, length):
        r = np.sum(ind[:, : length - tau] * ind[:, tau:]) / (nc * (length - tau)) - p * p
        gamma += 2.0 * (1.0 - tau / length) * (r / r0)
    return float(gamma)


def _level_delta(p: float, n: int, gamma: float) -> float:
    return math.sqrt((1.0 - p) / (n * p) * (1.0 + gamma)) if p > 0 else math.inf


def log_normal_interval(p: float, cov: float) -> tuple[float, float]:
    """The 95 % interval p exp(+-1.96 s), s^2 = ln(1 + cov^2): a positive estimate whose
    logarithm is taken as normal (subset simulation's product of level estimates).

    Args:
        p: the estimate (> 0).
        cov: its coefficient of variation.

    Returns:
        (low, high).
    """
    if not (p > 0 and math.isfinite(cov)):
        return 0.0, math.inf
    s = math.sqrt(math.log1p(cov * cov))
    return p * math.exp(-Z95 * s), min(1.0, p * math.exp(Z95 * s))


def _clean(g) -> np.ndarray:
    g = np.asarray(g, dtype=np.float64).reshape(-1)
    return np.where(np.isfinite(g), g, np.inf)  # undetermined: in no level


def subset_simulation(
    margin: Callable,
    dim: int,
    settings: SubsetSettings | None = None,
    *,
    state: dict | None = None,
    checkpoint: Callable | None = None,
    callback: Callable | None = None,
) -> SubsetResult:
    """P(g(u) <= 0) for u ~ N(0, I_dim) by subset simulation.

    Level 0 draws N points; each level keeps its N p0 lowest margins as seeds
    (threshold b = the mean of the N p0-th and the next margin), and runs one chain per
    seed for 1 / p0 states by adaptive conditional sampling: the proposal
    v_j = rho_j u_j + sigma_j xi_j (rho_j = sqrt(1 - sigma_j^2)) leaves N(0, I)
    invariant, so a candidate is accepted exactly when g(v) <= b; lambda (sigma_j =
    min(1, lambda std_j of the seeds)) adapts after every step towards the target
    acceptance.  All chains advance together: one batch of N p0 margins per step.  It
    stops at the level whose N p0-th margin is <= 0 (P = p0^k N_F / N), or after
    `max_levels` (an upper estimate P(g <= b_last)).

    Args:
        margin: (m, dim) points -> (m,) margins (NaN: undetermined, treated as outside
            every level); called with m = N at level 0 (the caller may split it) and
            m = N p0 for each chain step.
        dim: the dimension of u.
        settings: the `SubsetSettings` (default ones).
        state: a checkpoint from an earlier call with the same settings (resume after
            the last finished level).
        checkpoint: called with the state (JSON-ready) after every finished level.
        callback: called after every level as callback(level, threshold, p_so_far).

    Returns:
        The `SubsetResult`.

    Raises:
        ValueError: dim < 1, a state from other settings, or a level with too few
            finite margins to set a threshold.
    """
    s = settings or SubsetSettings()
    if not (isinstance(dim, int) and dim >= 1):
        raise ValueError(f"dim must be an integer >= 1, got {dim!r}")
    n, nc, length = s.samples, s.chains, s.chain_length
    if state is not None:
        if state.get("settings") != asdict(s) or state.get("dim") != dim:
            raise ValueError("the checkpoint was written with other settings or dimension")
        levels, samples = state["levels"], state["samples"]
        evaluations, undetermined = state["evaluations"], state["undetermined"]
        u, g = np.asarray(samples[-1]["u"]), _clean(samples[-1]["g"])
    else:
        u = _rng(s, 0, 0).standard_normal((n, dim))
        g_raw = np.asarray(margin(u), dtype=np.float64).reshape(-1)
        evaluations, undetermined = n, int((~np.isfinite(g_raw)).sum())
        g = _clean(g_raw)
        levels, samples = [], [{"u": u.tolist(), "g": _json_margins(g)}]
        # level 0's chains are independent draws (gamma = 0)
    while True:
        k = len(levels)  # the level whose samples (u, g) are in hand
        order = np.argsort(g, kind="stable")
        below = int(np.sum(g <= 0))
        gamma = samples[-1].get("gamma_fail", 0.0) if k else 0.0
        if below >= nc or k >= s.max_levels:
            stop = "failure level reached" if below >= nc else "max_levels reached"
            break
        b = 0.5 * (g[order[nc - 1]] + g[order[nc]])
        if not math.isfinite(b):
            raise ValueError(
                f"level {k}: fewer than {n - nc} of {n} margins are finite; no threshold"
            )
        seeds_u, seeds_g = u[order[:nc]], g[order[:nc]]
        u, g, info = _run_chains(margin, seeds_u, seeds_g, b, s, k + 1)
        evaluations += nc * (length - 1)
        undetermined += info.pop("undetermined")
        levels.append(
            {
                "threshold": float(b),
                "p": nc / n,
                "gamma": samples[-1].get("gamma_next", 0.0) if k else 0.0,
                **info,
            }
        )
        levels[-1]["delta"] = _level_delta(nc / n, n, levels[-1]["gamma"])
        samples.append(
            {
                "u": u.tolist(),
                "g": _json_margins(g),
                # the chains' correlation for the next level's indicator, and for failure
                "gamma_next": chain_correlation(_by_chain(g <= _next_threshold(g, nc), nc)),
                "gamma_fail": chain_correlation(_by_chain(g <= 0, nc)),
            }
        )
        if checkpoint:
            checkpoint(
                {
                    "settings": asdict(s),
                    "dim": dim,
                    "levels": list(levels),  # copies: the run goes on appending
                    "samples": list(samples),
                    "evaluations": evaluations,
                    "undetermined": undetermined,
                }
            )
        if callback:
            callback(len(levels), b, float(np.prod([lv["p"] for lv in levels])))
    p_levels = float(np.prod([lv["p"] for lv in levels])) if levels else 1.0
    deltas = [lv["delta"] for lv in levels]
    if below > 0:  # the last level's failure fraction
        p_last = below / n
        deltas.append(_level_delta(p_last, n, gamma))
        p, bound = p_levels * p_last, False
    else:  # no failure within max_levels: the last level bounds P
        p, bound = p_levels, True
    cov = math.sqrt(sum(d * d for d in deltas)) if deltas else math.inf
    cov_c = sum(deltas) if deltas else math.inf
    low, high = log_normal_interval(p, cov_c)
    if bound:
        low = 0.0  # P(g <= 0) itself may be anything below the bound
    return SubsetResult(
        p=p,
        low=low,
        high=high,
        cov=cov,
        cov_conservative=cov_c,
        bound=bound,
        stop=stop,
        thresholds=[lv["threshold"] for lv in levels],
        levels=levels,
        evaluations=evaluations,
        undetermined=undetermined,
        samples=[{"u": x["u"], "g": x["g"]} for x in samples],
        settings=asdict(s),
    )


def _json_margins(g) -> list:
    return [None if not np.isfinite(v) else float(v) for v in g]


def _next_threshold(g, nc: int) -> float:
    o = np.sort(g)
    return 0.5 * (o[nc - 1] + o[nc])


def _by_chain(ind, nc: int) -> np.ndarray:
    """(N,) samples stored step-major (step t of chain c at t nc + c) -> (nc, L)."""
    return np.asarray(ind).reshape(-1, nc).T


def _run_chains(margin, seeds_u, seeds_g, b: float, s: SubsetSettings, level: int):
    """One chain per seed, 1 / p0 states each (the seed first), all chains per batch.

    Returns the level's N states step-major (step t of chain c at row t nc + c), their
    margins, and the chains' acceptance rate, final lambda and undetermined count.
    """
    nc, length = seeds_u.shape[0], s.chain_length
    sigma_hat = np.std(seeds_u, axis=0, ddof=1) if nc > 1 else np.ones(seeds_u.shape[1])
    lam = s.initial_scale
    cur_u, cur_g = seeds_u.copy(), seeds_g.copy()
    us, gs = [cur_u.copy()], [cur_g.copy()]
    accepted, undetermined = 0, 0
    for step in range(1, length):
        sigma = np.minimum(1.0, lam * sigma_hat)
        rho = np.sqrt(1.0 - sigma * sigma)
        xi = _rng(s, level, step).standard_normal(cur_u.shape)
        cand = rho * cur_u + sigma * xi
        g_raw = np.asarray(margin(cand), dtype=np.float64).reshape(-1)
        undetermined += int((~np.isfinite(g_raw)).sum())
        gc = _clean(g_raw)
        ok = gc <= b
        cur_u = np.where(ok[:, None], cand, cur_u)
        cur_g = np.where(ok, gc, cur_g)
        accepted += int(ok.sum())
        rate = ok.mean()
        # Papaioannou et al. 2015, Algorithm 5: lambda adapted to the target acceptance
        lam = float(np.exp(np.log(lam) + (rate - s.target_acceptance) / math.sqrt(step)))
        us.append(cur_u.copy())
        gs.append(cur_g.copy())
    steps = nc * (length - 1)
    info = {
        "acceptance": accepted / steps if steps else 1.0,
        "lambda": lam,
        "undetermined": undetermined,
    }
    return np.concatenate(us), np.concatenate(gs), info
