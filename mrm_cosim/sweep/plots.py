"""Plots of a sweep: every metric against every varied parameter, and their distributions.

``out/vs_<instance>.<parameter>.png`` (one panel per metric, a dot per sample; the bound
``r_ratio = 1`` and the 5e-4 rad tracking line drawn where they apply) and
``out/distribution.png`` (a histogram per metric). Failed samples are left out of the panels
and counted in the titles.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

#: metric stems plotted, with their axis labels
PLOTTED = {
    "e_max": "max |q - q_d| (rad)",
    "e_rms": "RMS q - q_d (rad)",
    "tau_err_rms": "RMS tau_hat - tau_f (Nm)",
    "r_ratio": "peak |r| / bound (51)",
    "sat_time": "saturated time (s)",
}
TRACK_LINE = 5e-4


def _num(v: Any) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def plot_sweep(rows: list[dict[str, Any]], specs, loops, out: str | Path) -> list[Path]:
    """Write the plots of the module doc; returns the files written (none without rows).

    Parameters
    ----------
    rows
        Summary rows (``Sweep._flat``), one per sample.
    specs
        The sweep's :class:`~mrm_cosim.sweep.spec.VarySpec` list.
    loops
        The joints (:func:`mrm_cosim.sweep.metrics.find_loop`).
    out
        Folder to write into.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    ok = [r for r in rows if r["status"] == "ok"]
    n_bad = len(rows) - len(ok)
    joints = [lp.j for lp in loops]
    if not ok or not joints:
        return []
    files: list[Path] = []
    stems = list(PLOTTED)
    for s in specs:
        for col in s.columns[:1]:  # targets of one spec share the value (or its factor)
            x = np.array([_num(r[col]) for r in ok])
            fig, axs = plt.subplots(len(stems), 1, figsize=(7, 2.0 * len(stems)), sharex=True)
            for ax, stem in zip(axs, stems, strict=True):
                for j in joints:
                    y = np.array([_num(r.get(f"{stem}_{j}")) for r in ok])
                    ax.plot(x, y, "o", ms=3, alpha=0.7, label=f"joint {j}")
                if stem == "r_ratio":
                    ax.axhline(1.0, color="k", lw=0.8, ls="--")
                if stem == "e_max":
                    ax.axhline(TRACK_LINE, color="k", lw=0.8, ls=":")
                ax.set_ylabel(PLOTTED[stem], fontsize=7)
                ax.grid(alpha=0.3)
            axs[0].legend(fontsize=7)
            axs[0].set_title(f"{s.text}  ({len(ok)} runs"
                             + (f", {n_bad} failed not shown" if n_bad else "") + ")",
                             fontsize=8)
            axs[-1].set_xlabel(col)
            fig.tight_layout()
            f = out / f"vs_{col}.png"
            fig.savefig(f, dpi=90)
            plt.close(fig)
            files.append(f)
    fig, axs = plt.subplots(1, len(stems), figsize=(3.0 * len(stems), 2.8))
    for ax, stem in zip(axs, stems, strict=True):
        for j in joints:
            y = np.array([_num(r.get(f"{stem}_{j}")) for r in ok])
            y = y[np.isfinite(y)]
            if len(y):
                ax.hist(y, bins=min(30, max(5, len(y) // 3)), alpha=0.6, label=f"joint {j}")
        if stem == "r_ratio":
            ax.axvline(1.0, color="k", lw=0.8, ls="--")
        if stem == "e_max":
            ax.axvline(TRACK_LINE, color="k", lw=0.8, ls=":")
        ax.set_xlabel(PLOTTED[stem], fontsize=7)
        ax.grid(alpha=0.3)
    axs[0].legend(fontsize=7)
    axs[0].set_ylabel("samples")
    fig.suptitle(f"distribution over {len(ok)} runs" + (f" ({n_bad} failed)" if n_bad else ""),
                 fontsize=9)
    fig.tight_layout()
    f = out / "distribution.png"
    fig.savefig(f, dpi=90)
    plt.close(fig)
    files.append(f)
    return files
