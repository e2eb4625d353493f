"""Analyses of chapter 6 over behaviour codes: per-cycle sampling, auto- and cross-correlation.

The thesis records one behaviour value per leg per phase step (one CPP cycle) and computes
the autocorrelation (period 4 for the four-phase cycle) and the cross-correlation between
legs (first peaks at 1, 2, 3 steps from LF), both as defined by Box and Jenkins (1976):

    r_YY(k) = Σ_{i=1}^{N-k} (Y_i - Ȳ)(Y_{i+k} - Ȳ) / Σ_{i=1}^{N} (Y_i - Ȳ)²
    r_XY(k) = Σ_{i=1}^{N-k} (X_i - X̄)(Y_{i+k} - Ȳ) / sqrt(Σ (X_i - X̄)² · Σ (Y_i - Ȳ)²)

:func:`cycle_codes` turns per-tick codes into one code per leg per CPP cycle: the
highest-priority assisting behaviour activated in the cycle (Protect > LegDown > Balance) if
any, else the walking behaviour that ran (Forward 4, Backward@k k), else Stand 5.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from hil.exceptions import AnalysisError

__all__ = [
    "LEG_INDEX",
    "AnalysisError",
    "autocorrelation",
    "cross_correlation",
    "cycle_codes",
    "first_peak",
    "staircase_fraction",
]

LEG_INDEX = {"LF": 0, "RF": 1, "LB": 2, "RB": 3}  #: column of each leg in a codes array
_PRIORITY = np.array([0, 2, 2, 2, 3, 1, 4, 5, 6], dtype=np.int8)  #: rank of each code 0..8


def cycle_codes(codes: npt.ArrayLike, fired: npt.ArrayLike) -> npt.NDArray[np.int8]:
    """One table 6.1 code per leg per complete CPP cycle.

    Parameters
    ----------
    codes
        Per-tick codes, shape (n_ticks, 4), columns LF RF LB RB.
    fired
        Whether the CPP fired at each tick, shape (n_ticks,).

    Returns
    -------
    numpy.ndarray
        Shape (n_cycles, 4): the cycles between consecutive firings (the part before the
        first firing and after the last one is dropped).
    """
    c = np.asarray(codes)
    f = np.asarray(fired, dtype=bool)
    if c.ndim != 2 or c.shape[1] != 4:
        raise AnalysisError(f"codes must have shape (n_ticks, 4), got {c.shape}")
    if f.shape != (c.shape[0],):
        raise AnalysisError(f"fired must have shape ({c.shape[0]},), got {f.shape}")
    starts = np.flatnonzero(f)
    if len(starts) < 2:
        return np.zeros((0, 4), dtype=np.int8)
    rank = _PRIORITY[c.astype(np.intp)]
    out = np.empty((len(starts) - 1, 4), dtype=np.int8)
    for n in range(len(starts) - 1):
        seg_rank = rank[starts[n] : starts[n + 1]]
        seg = c[starts[n] : starts[n + 1]]
        top = seg_rank.argmax(axis=0)
        out[n] = seg[top, np.arange(4)]
    return out


def autocorrelation(y: npt.ArrayLike, max_lag: int) -> npt.NDArray[np.float64]:
    """Box-Jenkins autocorrelation ``r(k)`` for ``k = 0..max_lag``, shape (max_lag + 1,)."""
    a = np.asarray(y, dtype=np.float64)
    if a.ndim != 1 or len(a) <= max_lag:
        raise AnalysisError(f"need a 1-D series longer than max_lag={max_lag}, got {a.shape}")
    d = a - a.mean()
    den = float(np.dot(d, d))
    if den == 0.0:
        raise AnalysisError("the autocorrelation of a constant series is undefined")
    n = len(d)
    return np.array([float(np.dot(d[: n - k], d[k:])) / den for k in range(max_lag + 1)])


def cross_correlation(
    x: npt.ArrayLike, y: npt.ArrayLike, max_lag: int
) -> npt.NDArray[np.float64]:
    """Box-Jenkins cross-correlation ``r_XY(k)`` (Y lagging X by k), shape (max_lag + 1,)."""
    a = np.asarray(x, dtype=np.float64)
    b = np.asarray(y, dtype=np.float64)
    if a.ndim != 1 or a.shape != b.shape or len(a) <= max_lag:
        raise AnalysisError(
            f"need two 1-D series of equal length > max_lag={max_lag}, got {a.shape}, {b.shape}"
        )
    da = a - a.mean()
    db = b - b.mean()
    den = float(np.sqrt(np.dot(da, da) * np.dot(db, db)))
    if den == 0.0:
        raise AnalysisError("the cross-correlation with a constant series is undefined")
    n = len(a)
    return np.array([float(np.dot(da[: n - k], db[k:])) / den for k in range(max_lag + 1)])


def first_peak(r: npt.ArrayLike, start: int = 0, period: int | None = None) -> int:
    """The first peak of a correlation function at a lag ``k >= start``.

    With ``period`` (the cycle length, 4 for the four-phase cycle), the lag of the largest
    value within the first period ``[start, start + period)``: the peak the thesis reads
    off its periodic plots.  Without it, the first lag where ``r`` has a positive local
    maximum (the lag of the largest value if there is none before the last lag).
    """
    v = np.asarray(r, dtype=np.float64)
    if period is not None:
        if period < 1 or start + period > len(v):
            raise AnalysisError(f"need lags {start}..{start + period - 1}, have 0..{len(v) - 1}")
        return start + int(np.argmax(v[start : start + period]))
    for k in range(start, len(v) - 1):
        left = v[k - 1] if k > 0 else -np.inf
        if v[k] > 0.0 and v[k] >= left and v[k] > v[k + 1]:
            return k
    return start + int(np.argmax(v[start:]))


def staircase_fraction(cycles: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Per leg, the fraction of cycle transitions following 4 → 3 → 2 → 1 → 4, shape (4,).

    ``cycles`` is the output of :func:`cycle_codes`, shape (n_cycles, 4).
    """
    c = np.asarray(cycles)
    if c.ndim != 2 or c.shape[1] != 4 or len(c) < 2:
        raise AnalysisError(f"need at least two cycles of 4 legs, got shape {c.shape}")
    nxt = {4: 3, 3: 2, 2: 1, 1: 4}
    good = np.zeros(4)
    for leg in range(4):
        col = c[:, leg]
        good[leg] = sum(
            1 for i in range(len(col) - 1) if nxt.get(int(col[i])) == int(col[i + 1])
        ) / (len(col) - 1)
    return good
