"""Plots of recorded sessions (matplotlib, written to PNG/SVG/PDF by file suffix)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt

LEGS = ("LF", "RF", "LB", "RB")
CODE_LABELS = {1: "Backward@1", 2: "Backward@2", 3: "Backward@3", 4: "Forward", 5: "Stand",
               6: "Balance", 7: "LegDown", 8: "Protect"}


def plot_path(out: str | Path) -> Path:
    """The file a plot to ``out`` is written to: ``out`` itself, or ``out.png`` if it has no
    suffix (as matplotlib does).  Raises :class:`ValueError` saying why for a folder, a
    missing folder to write it in, or a suffix matplotlib cannot write."""
    from matplotlib.backend_bases import FigureCanvasBase

    path = Path(out)
    if path.is_dir():
        raise ValueError(f"{path} is a folder: name the plot's file (e.g. {path / 'plot.png'})")
    if not path.parent.is_dir():
        raise ValueError(f"{path}: there is no folder {path.parent} to write it in")
    if not path.suffix:
        return path.with_name(path.name + ".png")
    formats = FigureCanvasBase.get_supported_filetypes()
    if path.suffix[1:].lower() not in formats:
        raise ValueError(f"{path}: cannot write a plot as {path.suffix!r} (one of "
                         f"{', '.join('.' + f for f in sorted(formats))})")
    return path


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
        File to write; the format follows its suffix (see :func:`plot_path`).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = plot_path(out)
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
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
