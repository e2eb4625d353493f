"""The report's figures (matplotlib, PNG), drawn from the outcomes alone.

Each function takes the grouped :class:`~replay.experiment.plan.Results` and a folder and
returns the file it wrote.  Nothing here runs the model: a figure depends only on the
outcomes, whose digests the report lists.  Behaviour plots and learning curves show the
first verification seed (the thesis shows one "typical" run); every other figure is a mean
over the seeds with its 95 % interval.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from hil.analysis import LEG_INDEX, autocorrelation, cross_correlation
from replay.experiment.claims import CROSS, THESIS_P, WARM_UP_CYCLES, speeds
from replay.experiment.plan import LIMITS, TERRAINS, Results
from replay.experiment.stats import mean_ci
from replay.experiment.tasks import SAMPLING_PHASES, Outcome

__all__ = ["FIGURES", "draw_all"]

LEGS = ("LF", "RF", "LB", "RB")
CODE_LABELS = ("", "B@1", "B@2", "B@3", "Forward", "Stand", "Balance", "LegDown", "Protect")
PLOT_STEPS = 40  #: phase steps shown in a behaviour plot


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> Path:
    """Lay the figure out, write it to ``path`` and close it."""
    fig.tight_layout()
    # no timestamps in the PNG: the same outcomes give the same file
    fig.savefig(path, dpi=100, metadata={"Software": None})
    _plt().close(fig)
    return path


def _band(ax: Any, x: Any, rows: list[np.ndarray], **kw: Any) -> None:
    a = np.asarray(rows, dtype=float)
    cis = [mean_ci(list(a[:, j])) for j in range(a.shape[1])]
    m = np.array([c.mean for c in cis])
    (line,) = ax.plot(x, m, **kw)
    ax.fill_between(x, [c.lo for c in cis], [c.hi for c in cis], alpha=0.2,
                    color=line.get_color(), lw=0)


def _seeds_and_mean(ax: Any, x: float, values: list[float], spread: float,
                    seed_label: str | None = None, **kw: Any) -> None:
    """One value per seed as dots spread around ``x``, and their mean with its 95 % interval
    beside them (at ``x + 2 spread + 0.06``; ``kw`` styles the mean)."""
    ax.scatter(np.full(len(values), x) + np.linspace(-spread, spread, len(values)), values,
               s=14, c="k", label=seed_label)
    if values:
        c = mean_ci(values)
        ax.errorbar([x + 2 * spread + 0.06], [c.mean], yerr=[[c.mean - c.lo], [c.hi - c.mean]],
                    fmt="o", capsize=4, **kw)


def behaviour_plot(o: Outcome, title: str, path: Path) -> Path:
    """Figures 6.2-a / 6.3-a..c: each leg's code per phase step (one value per step)."""
    plt = _plt()
    steps = o.steps[WARM_UP_CYCLES:WARM_UP_CYCLES + PLOT_STEPS]
    fig, axes = plt.subplots(4, 1, sharex=True, figsize=(9, 6.5))
    x = np.arange(WARM_UP_CYCLES, WARM_UP_CYCLES + len(steps))
    for leg, ax in enumerate(axes):
        ax.step(x, steps[:, leg], where="mid", lw=1.2, color="k")
        ax.set_ylabel(LEGS[leg])
        ax.set_ylim(0.5, 8.5)
        ax.set_yticks(range(1, 9), CODE_LABELS[1:], fontsize=6)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("phase step (one CPP cycle)")
    fig.suptitle(f"{title} (seed {o.task.seed}, 500 ms)")
    return _save(fig, path)


def autocorrelation_plot(r: Results, path: Path) -> Path:
    """Figure 6.2-b: the autocorrelation of each leg's per-step codes, mean over seeds."""
    plt = _plt()
    fig, axes = plt.subplots(2, 2, figsize=(9, 5.5), sharey=True)
    lags = np.arange(13)
    for leg, ax in enumerate(axes.ravel()):
        rows = []
        for o in r.correlation:
            c = o.steps[WARM_UP_CYCLES:, leg]
            if len(c) > 12 and np.ptp(c) > 0:
                rows.append(autocorrelation(c, 12))
        if rows:
            _band(ax, lags, rows, color="k", marker="o", ms=3)
        ax.set_title(LEGS[leg], fontsize=9)
        ax.axhline(0, color="grey", lw=0.6)
        ax.set_xticks(lags[::2])
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("lag (phase steps)")
    fig.suptitle(f"autocorrelation of the behaviour codes, flat ground ({len(r.seeds)} seeds)")
    return _save(fig, path)


def cross_correlation_plot(r: Results, path: Path) -> Path:
    """Figure 6.2-c: the cross-correlations of the six leg pairs, mean over seeds."""
    plt = _plt()
    fig, axes = plt.subplots(2, 3, figsize=(10, 5.5), sharey=True)
    lags = np.arange(9)
    for (a, b), ax in zip(CROSS, axes.ravel(), strict=True):
        rows = []
        for o in r.correlation:
            c = o.steps[WARM_UP_CYCLES:]
            x, y = c[:, LEG_INDEX[a]], c[:, LEG_INDEX[b]]
            if len(c) > 8 and np.ptp(x) > 0 and np.ptp(y) > 0:
                rows.append(cross_correlation(x, y, 8))
        if rows:
            _band(ax, lags, rows, color="k", marker="o", ms=3)
        ax.axvline(CROSS[a, b], color="tab:red", ls="--", lw=0.8)
        ax.set_title(f"{a}/{b} (thesis: first peak at {CROSS[a, b]})", fontsize=9)
        ax.axhline(0, color="grey", lw=0.6)
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("lag (phase steps)")
    fig.suptitle(f"cross-correlation of the behaviour codes, flat ground ({len(r.seeds)} seeds)")
    return _save(fig, path)


def learning_curves(o: Outcome, title: str, path: Path) -> Path:
    """Figure 6.4: Q(IW, a) against the learning step, the chosen action black and solid."""
    plt = _plt()
    assert o.q_iw is not None and o.actions is not None
    q, grid = o.q_iw, o.actions[-1]
    best = int(np.argmax(q[-1]))
    fig, ax = plt.subplots(figsize=(9, 4.5))
    steps = np.arange(1, len(q) + 1)
    for a in range(q.shape[1]):
        if a != best:
            ax.plot(steps, q[:, a], color="grey", ls=":", lw=0.8)
    ax.plot(steps, q[:, best], color="k", lw=1.4,
            label=f"chosen: action {best + 1}, {grid[best]} ms")
    if o.settle_step:
        ax.axvline(o.settle_step, color="tab:blue", ls="--", lw=0.8,
                   label=f"greedy action settled for good at step {o.settle_step}")
    ax.axvline(200, color="tab:red", ls=":", lw=0.8, label="thesis: about 200 steps")
    ax.set_xlabel("learning step")
    ax.set_ylabel("Q(IW, a)")
    ax.set_title(f"{title} (seed {o.task.seed})")
    ax.legend(fontsize=8, loc="lower right")
    ax.grid(alpha=0.3)
    return _save(fig, path)


def quality_plot(r: Results, path: Path) -> Path:
    """Table 6.2 as bars: P per terrain under each reading, the thesis's figure marked."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(9, 4.5))
    x = np.arange(len(TERRAINS))
    readings: list[tuple[str, Any]] = [
        ("per tick", lambda o: o.quality_tick),
        ("per phase step (assist first)", lambda o: o.quality_priority),
        (f"per step, sampled at φ = {SAMPLING_PHASES[4]}", lambda o: o.quality_sampled[4]),
    ]
    w = 0.25
    for k, (name, get) in enumerate(readings):
        cis = [mean_ci([100 * get(o) for o in r.walks[t]]) for t in TERRAINS]
        ax.bar(x + (k - 1) * w, [c.mean for c in cis], w, label=name,
               yerr=[[c.mean - c.lo for c in cis], [c.hi - c.mean for c in cis]], capsize=3)
    ax.scatter(x, [100 * THESIS_P[t] for t in TERRAINS], marker="*", s=160, c="tab:red",
               zorder=5, label="thesis (table 6.2)")
    ax.set_xticks(x, TERRAINS)
    ax.set_ylabel("walking quality P (%)")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=8, loc="lower left")
    ax.grid(alpha=0.3, axis="y")
    return _save(fig, path)


def sampling_plot(r: Results, path: Path) -> Path:
    """P per phase step when each leg's code is sampled at φ of the step, per terrain."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for t in TERRAINS:
        rows = [np.array(o.quality_sampled) * 100 for o in r.walks[t]]
        _band(ax, np.array(SAMPLING_PHASES), rows, marker="o", ms=3, label=t)
        ax.axhline(100 * THESIS_P[t], ls=":", lw=0.8, color=ax.lines[-1].get_color())
    ax.set_xlabel("sampling instant φ (fraction of the phase step after the CPP fired)")
    ax.set_ylabel("P (%), one sample per leg per step")
    ax.set_ylim(0, 102)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def speed_plot(r: Results, path: Path) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4))
    thesis = {"flat": (6, 7), "decline": (10, 10), "incline": (3, 3), "uneven": (4, 5)}
    x = np.arange(len(TERRAINS))
    cis = [mean_ci(speeds(r, t)) for t in TERRAINS]
    ax.bar(x, [c.mean for c in cis], 0.5, yerr=[[c.mean - c.lo for c in cis],
                                                  [c.hi - c.mean for c in cis]], capsize=4,
           label="ours (mean, 95 % interval)")
    for i, t in enumerate(TERRAINS):
        lo, hi = thesis[t]
        ax.plot([i - 0.3, i + 0.3], [lo, lo], color="tab:red", lw=2,
                label="thesis (approximately)" if i == 0 else None)
        if hi != lo:
            ax.plot([i - 0.3, i + 0.3], [hi, hi], color="tab:red", lw=2)
    ax.set_xticks(x, TERRAINS)
    ax.set_ylabel("speed (m/min)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="y")
    return _save(fig, path)


def limits_plot(r: Results, path: Path) -> Path:
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(10, 3.8))
    for lim, ax in zip(LIMITS, axes, strict=True):
        bs = r.limits[lim.name]
        _seeds_and_mean(ax, 0.0, [b.estimate for b in bs], 0.15, "per seed",
                        label="mean, 95 %")
        ax.axhline(lim.thesis, color="tab:red", ls="--", label=f"thesis {lim.thesis:g}")
        ax.set_xlim(-0.5, 0.8)
        ax.set_xticks([])
        ax.set_title(f"{lim.name} limit ({lim.unit})", fontsize=9)
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3, axis="y")
    return _save(fig, path)


def interval_plot(r: Results, path: Path) -> Path:
    """The interval trade-off on flat ground: P, the assists and Stand against the WCI."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    wcis = sorted(r.sweep)
    x = np.array(wcis, dtype=float)
    series: tuple[tuple[str, Callable[[Outcome], float], str], ...] = (
        ("P per tick", lambda o: 100 * o.quality_tick, "k"),
        ("Stand", lambda o: 100 * o.share(5), "tab:orange"),
        ("Balance + LegDown + Protect", lambda o: 100 * o.share(6, 7, 8), "tab:blue"),
    )
    for name, get, colour in series:
        rows = [np.array([get(r.sweep[w][i]) for w in wcis]) for i in range(len(r.seeds))]
        _band(ax, x, rows, color=colour, marker="o", ms=3, label=name)
    ax.axvline(500, color="grey", ls=":", label="empirical 500 ms")
    ax.set_xlabel("walking cycle interval (ms)")
    ax.set_ylabel("% of leg-ticks")
    ax.set_ylim(0, 102)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def learning_speed_plot(r: Results, path: Path) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4))
    names = list(r.learners)
    for k, name in enumerate(names):
        _seeds_and_mean(ax, float(k), [float(o.settle_step or 0) for o in r.learners[name]],
                        0.12, color="tab:blue")
    ax.axhline(200, color="tab:red", ls="--", label="thesis: about 200 steps")
    ax.set_xticks(range(len(names)), names, fontsize=8)
    ax.set_ylabel("step after which the greedy WCI never changes")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="y")
    return _save(fig, path)


#: figure file -> caption
FIGURES: dict[str, str] = {
    "fig-6-2a-flat.png": "Figure 6.2-a: behaviour plot, flat ground",
    "fig-6-3a-decline.png": "Figure 6.3-a: behaviour plot, decline 5°",
    "fig-6-3b-incline.png": "Figure 6.3-b: behaviour plot, incline 3.5°",
    "fig-6-3c-uneven.png": "Figure 6.3-c: behaviour plot, uneven ground 31 mm",
    "fig-6-2b-autocorrelation.png": "Figure 6.2-b: autocorrelation",
    "fig-6-2c-cross-correlation.png": "Figure 6.2-c: cross-correlation",
    "fig-6-4a-learning-flat.png": "Figure 6.4-a: learning curve, flat ground",
    "fig-6-4b-learning-decline.png": "Figure 6.4-b: learning curve, decline",
    "fig-6-4c-learning-incline.png": "Figure 6.4-c: learning curve, incline",
    "fig-6-4d-learning-uneven.png": "Figure 6.4-d: learning curve, uneven ground",
    "table-6-2-quality.png": "Table 6.2: walking quality per terrain, three readings",
    "quality-sampling-instant.png": "Walking quality per phase step against the sampling "
    "instant",
    "speeds.png": "Walking speeds",
    "limits.png": "Limit searches",
    "interval-trade-off.png": "The interval trade-off (flat ground)",
    "learning-speed.png": "Learning speed: one-step Sarsa, Sarsa(λ), refinement",
}


def draw_all(r: Results, folder: Path) -> dict[str, Path]:
    """Every figure of :data:`FIGURES` into ``folder``; file name -> path."""
    folder.mkdir(parents=True, exist_ok=True)
    out: dict[str, Path] = {}
    names = {"flat": "6-2a", "decline": "6-3a", "incline": "6-3b", "uneven": "6-3c"}
    titles = {"flat": "flat ground", "decline": "decline 5°", "incline": "incline 3.5°",
              "uneven": "uneven ground 31 mm"}
    for t in TERRAINS:
        f = f"fig-{names[t]}-{t}.png"
        out[f] = behaviour_plot(r.walks[t][0], f"behaviour plot, {titles[t]}", folder / f)
    for t, k in zip(TERRAINS, "abcd", strict=True):
        f = f"fig-6-4{k}-learning-{t}.png"
        out[f] = learning_curves(r.learn[t][0], f"Q(IW, a), {titles[t]}", folder / f)
    for f, fn in (
        ("fig-6-2b-autocorrelation.png", autocorrelation_plot),
        ("fig-6-2c-cross-correlation.png", cross_correlation_plot),
        ("table-6-2-quality.png", quality_plot),
        ("quality-sampling-instant.png", sampling_plot),
        ("speeds.png", speed_plot),
        ("limits.png", limits_plot),
        ("interval-trade-off.png", interval_plot),
        ("learning-speed.png", learning_speed_plot),
    ):
        out[f] = fn(r, folder / f)
    assert set(out) == set(FIGURES), set(out) ^ set(FIGURES)
    return out
