"""Plots of recorded sessions (matplotlib, written to PNG/SVG/PDF by file suffix)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt

LEGS = ("LF", "RF", "LB", "RB")
CODE_LABELS = {1: "Backward@1", 2: "Backward@2", 3: "Backward@3", 4: "Forward", 5: "Stand",
               6: "Balance", 7: "LegDown", 8: "Protect"}


def behaviour_plot(t_s: npt.ArrayLike, codes: npt.ArrayLike, out: str | Path,
                   title: str = "") -> Path:
    """The thesis's behaviour plot (fig. 6.x): each leg's Table 6.1 code over time.

    Parameters
    ----------
    t_s
        Sample times in seconds, shape (n,).
    codes
        Behaviour codes, shape (n, 4), columns LF, RF, LB, RB.
    out
        File to write; the format follows its suffix.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.asarray(t_s, dtype=float)
    c = np.asarray(codes, dtype=int)
    if c.ndim != 2 or c.shape[1] != 4 or c.shape[0] != t.shape[0]:
        raise ValueError(f"codes must have shape (n, 4) matching t (n,); got {c.shape}, {t.shape}")
    fig, axes = plt.subplots(4, 1, sharex=True, figsize=(10, 7))
    for i, ax in enumerate(axes):
        ax.step(t, c[:, i], where="post", lw=1.0)
        ax.set_ylabel(LEGS[i])
        ax.set_ylim(0.5, 8.5)
        ax.set_yticks(list(CODE_LABELS), [CODE_LABELS[k] for k in CODE_LABELS], fontsize=6)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(title or "behaviours per leg (Table 6.1 codes)")
    fig.tight_layout()
    path = Path(out)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
