"""Statistics over seeds: a mean with its 95 % interval, a fraction of seeds with its interval.

The mean's interval is Student's t interval ``mean ± t(0.975, n-1) · s / √n`` (the seeds are
independent draws of the model's randomness); the fraction's is Wilson's score interval, which
stays inside 0..1 and is not degenerate at 0 or 1 seeds out of n.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = ["Fraction", "Mean", "fraction", "mean_ci", "t_quantile_975"]

#: t(0.975, df) for df = 1..30 (the usual table)
_T975 = (
    12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228,
    2.201, 2.179, 2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086,
    2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042,
)
_Z975 = 1.959964


def t_quantile_975(df: int) -> float:
    """The 97.5 % quantile of Student's t with ``df`` degrees of freedom (df >= 1).

    From the table up to 30, beyond by the Cornish-Fisher expansion (error < 1e-3).
    """
    if df < 1:
        raise ValueError(f"degrees of freedom must be at least 1, got {df}")
    if df <= len(_T975):
        return _T975[df - 1]
    z = _Z975
    return z + (z**3 + z) / (4 * df) + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * df**2)


@dataclass(frozen=True)
class Mean:
    """A mean over seeds with its 95 % interval (``lo == hi == mean`` for one seed)."""

    mean: float
    lo: float
    hi: float
    n: int

    def format(self, scale: float = 1.0, digits: int = 1, unit: str = "") -> str:
        """``"86.1 [85.7, 86.5] %"``-style text, values multiplied by ``scale``."""
        f = f"{{:.{digits}f}}"
        u = f" {unit}" if unit else ""
        if self.n < 2:
            return f"{f.format(self.mean * scale)}{u} (1 seed)"
        return (f"{f.format(self.mean * scale)} [{f.format(self.lo * scale)}, "
                f"{f.format(self.hi * scale)}]{u}")


def mean_ci(values: Sequence[float]) -> Mean:
    """The mean of ``values`` (one per seed, shape (n,)) and its 95 % t interval."""
    n = len(values)
    if n == 0:
        raise ValueError("the mean of no values is undefined")
    m = math.fsum(values) / n
    if n == 1:
        return Mean(m, m, m, 1)
    var = math.fsum((v - m) ** 2 for v in values) / (n - 1)
    half = t_quantile_975(n - 1) * math.sqrt(var / n)
    return Mean(m, m - half, m + half, n)


@dataclass(frozen=True)
class Fraction:
    """``k`` of ``n`` seeds, with Wilson's 95 % interval of the fraction."""

    k: int
    n: int
    lo: float
    hi: float

    @property
    def value(self) -> float:
        return self.k / self.n

    def format(self) -> str:
        return f"{self.k}/{self.n} [{100 * self.lo:.0f}–{100 * self.hi:.0f} %]"


def fraction(flags: Sequence[bool]) -> Fraction:
    """How many of ``flags`` (one per seed, shape (n,)) hold, with Wilson's interval."""
    n = len(flags)
    if n == 0:
        raise ValueError("the fraction of no seeds is undefined")
    k = sum(1 for f in flags if f)
    z = _Z975
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    lo = 0.0 if k == 0 else max(0.0, centre - half)
    hi = 1.0 if k == n else min(1.0, centre + half)
    return Fraction(k, n, lo, hi)
