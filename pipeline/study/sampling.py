"""Sampling designs and the estimators of a sampled study.  Pure computation: no files, no
Dask, no study format (pipeline/study/schema.py validates `[sample]` and calls these).

Designs map points of the unit cube to the distributions of the sampled quantities:
  uniform   = [lo, hi]              lo + u (hi - lo)
  normal    = [mean, sd]            mean + sd Phi^-1(u)
  lognormal = [median, sigma_log]   median exp(sigma_log Phi^-1(u))

Methods, and whether raising n keeps the first n samples (the prefix property, which lets a
study grown from n = 100 to n = 200 reuse its first 100 runs):
  random   numpy's PCG64 stream from the seed, row by row: prefix property holds.
  sobol    one scrambled Sobol' sequence (scipy.stats.qmc.Sobol, seeded scrambling), its
           first n points: prefix property holds.  Its balance is best at powers of two.
  lhs      Latin hypercube (scipy.stats.qmc.LatinHypercube): the strata depend on n, so a
           different n gives entirely different samples (no reuse); the samples are
           stratified for every n and deterministic in (seed, n).

Statistics: the Wilson score interval of a binomial proportion; the Saltelli design and
the Saltelli (2010) first-order / Jansen total-order Sobol' estimators with bootstrap
intervals (the same formulas as scipy.stats.sobol_indices).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

METHODS = ("random", "sobol", "lhs")
PREFIX_METHODS = ("random", "sobol")  # raising n keeps the first samples
KINDS = {
    "uniform": "[lo, hi] with lo < hi",
    "normal": "[mean, sd] with sd > 0",
    "lognormal": "[median, sigma_log] with median > 0 and sigma_log > 0",
}
Z95 = 1.959963984540054  # the 97.5 % quantile of the standard normal
# u is kept inside (U_EPS, 1 - U_EPS): Phi^-1(0) is -inf (random and scrambled Sobol' can give 0)
U_EPS = 2.0**-53


@dataclass(frozen=True)
class Distribution:
    kind: str  # uniform | normal | lognormal
    a: float  # lo | mean | median
    b: float  # hi | sd | sigma_log

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"unknown distribution {self.kind!r}; allowed: " + ", ".join(KINDS))
        a, b = self.a, self.b
        if not (math.isfinite(a) and math.isfinite(b)):
            raise ValueError(f"{self.kind} needs finite numbers: {KINDS[self.kind]}")
        if (
            (self.kind == "uniform" and not a < b)
            or (self.kind == "normal" and not b > 0)
            or (self.kind == "lognormal" and not (a > 0 and b > 0))
        ):
            raise ValueError(f"{self.kind} = [{a!r}, {b!r}]: expected {KINDS[self.kind]}")

    def ppf(self, u) -> np.ndarray:
        """The quantile function at u in (0, 1)."""
        u = np.asarray(u, float)
        if self.kind == "uniform":
            return self.a + u * (self.b - self.a)
        from scipy.special import ndtri  # scipy.stats costs 0.3-0.5 s to import: only sampled studies pay it

        z = ndtri(np.clip(u, U_EPS, 1 - U_EPS))
        if self.kind == "normal":
            return self.a + self.b * z
        return self.a * np.exp(self.b * z)

    def as_dict(self) -> dict:
        return {self.kind: [self.a, self.b]}


def unit_samples(method: str, d: int, n: int, seed: int) -> np.ndarray:
    """(n, d) points in [0, 1)^d of the design `method`, deterministic in (method, d, n, seed)."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; allowed: " + ", ".join(METHODS))
    if n < 1 or d < 1:
        raise ValueError("n and d must be >= 1")
    if method == "random":
        return np.random.default_rng(seed).random((n, d))
    from scipy.stats import qmc

    if method == "sobol":
        with warnings.catch_warnings():  # "balance properties ... n a power of 2": documented above
            warnings.simplefilter("ignore", UserWarning)
            return qmc.Sobol(d, scramble=True, seed=seed).random(n)
    return qmc.LatinHypercube(d, seed=seed).random(n)


def sample(dists: dict[str, Distribution], n: int, seed: int, method: str) -> dict[str, np.ndarray]:
    """n values of each distribution.  The design's dimensions are the keys in sorted order,
    so the samples do not depend on the order keys are written in a study file."""
    keys = sorted(dists)
    u = unit_samples(method, len(keys), n, seed)
    return {k: dists[k].ppf(u[:, j]) for j, k in enumerate(keys)}


# ---------------------------------------------------------------------------------------
# Proportions
# ---------------------------------------------------------------------------------------
def wilson(count, n, z: float = Z95) -> tuple[np.ndarray, np.ndarray]:
    """The Wilson score interval (default 95 %) of the proportion count / n, elementwise;
    NaN where n = 0."""
    k = np.asarray(count, float)
    n = np.asarray(n, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        p = k / n
        z2 = z * z
        centre = (p + z2 / (2 * n)) / (1 + z2 / n)
        half = z / (1 + z2 / n) * np.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
        lo, hi = np.clip(centre - half, 0.0, 1.0), np.clip(centre + half, 0.0, 1.0)
    # exact ends: 0 successes have lower bound 0, n successes upper bound 1 (no rounding)
    lo = np.where(k == 0, 0.0, lo)
    hi = np.where(k == n, 1.0, hi)
    bad = ~(n > 0)
    return np.where(bad, np.nan, lo), np.where(bad, np.nan, hi)


# ---------------------------------------------------------------------------------------
# Sobol' indices
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SaltelliDesign:
    A: np.ndarray  # (n, d) unit-cube points
    B: np.ndarray  # (n, d)
    AB: np.ndarray  # (d, n, d): AB[i] is A with column i taken from B

    @property
    def n(self) -> int:
        return self.A.shape[0]

    def all_points(self) -> np.ndarray:
        """A, B, AB[0], ..., AB[d-1] stacked: the n (d + 2) points to evaluate, in order."""
        return np.concatenate([self.A, self.B, *self.AB])

    def split(self, f) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Outputs of `all_points()` (shape (n (d + 2),)) -> f_A (n,), f_B (n,), f_AB (d, n)."""
        f = np.asarray(f, float)
        n, d = self.A.shape
        return f[:n], f[n : 2 * n], f[2 * n :].reshape(d, n)


def saltelli_design(d: int, n: int, seed: int, method: str = "sobol") -> SaltelliDesign:
    """A and B from one 2d-dimensional design (its first and last d columns), and the d
    mixed matrices.  n (d + 2) evaluations in all."""
    base = unit_samples(method, 2 * d, n, seed)
    A, B = base[:, :d], base[:, d:]
    AB = np.repeat(A[None], d, axis=0)
    for i in range(d):
        AB[i, :, i] = B[:, i]
    return SaltelliDesign(A, B, AB)


def _indices(f_A, f_B, f_AB) -> tuple[np.ndarray, np.ndarray]:
    """First order (Saltelli 2010) and total (Jansen 1999) indices; the outputs are centred
    on the mean of f_A and f_B first (as scipy does), which the first-order estimator needs
    to be unbiased for outputs with a large mean.  Zero variance gives indices 0."""
    mean = np.mean(np.concatenate([f_A, f_B], axis=-1), axis=-1, keepdims=True)
    fa, fb, fab = f_A - mean, f_B - mean, f_AB - mean[..., None, :]
    var = np.var(np.concatenate([fa, fb], axis=-1), axis=-1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        s1 = np.mean(fb[..., None, :] * (fab - fa[..., None, :]), axis=-1) / var
        st = 0.5 * np.mean((fa[..., None, :] - fab) ** 2, axis=-1) / var
    s1 = np.where(np.isfinite(s1), s1, 0.0)
    st = np.where(np.isfinite(st), st, 0.0)
    return s1, st


@dataclass(frozen=True)
class SobolIndices:
    first_order: np.ndarray  # (d,)
    total: np.ndarray  # (d,)
    first_order_low: np.ndarray
    first_order_high: np.ndarray
    total_low: np.ndarray
    total_high: np.ndarray
    n: int


def sobol_indices(f_A, f_B, f_AB, n_bootstrap: int = 500, confidence: float = 0.95, seed: int = 0) -> SobolIndices:
    """Sobol' indices of the outputs of a Saltelli design, with percentile bootstrap
    intervals (the n rows resampled with replacement, the same rows in A, B and each AB)."""
    f_A, f_B, f_AB = np.asarray(f_A, float), np.asarray(f_B, float), np.asarray(f_AB, float)
    n = f_A.shape[-1]
    if f_B.shape != f_A.shape or f_AB.ndim != 2 or f_AB.shape[1] != n:
        raise ValueError("expected f_A (n,), f_B (n,) and f_AB (d, n)")
    s1, st = _indices(f_A, f_B, f_AB)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n, size=(n_bootstrap, n))
    b1, bt = _indices(f_A[idx], f_B[idx], np.moveaxis(f_AB[:, idx], 0, 1))  # (n_boot, d)
    q = [(1 - confidence) / 2, (1 + confidence) / 2]
    l1, h1 = np.quantile(b1, q, axis=0)
    lt, ht = np.quantile(bt, q, axis=0)
    return SobolIndices(s1, st, l1, h1, lt, ht, n)
