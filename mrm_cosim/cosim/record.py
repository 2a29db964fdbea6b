"""Writing results: ``results.csv`` (time plus one ``instance.variable`` column each) and PNG
plots (matplotlib, Agg). Values are written with ``repr`` (shortest round-trip), so a run that
is repeated gives a byte-identical file."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from mrm_cosim.cosim.master import Results


def write_csv(res: Results, path: str | Path) -> Path:
    """Write ``time`` and every recorded column; atomically (``.part`` then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".part")
    names = list(res.columns)
    cols = [res.time] + [res.columns[n] for n in names]
    try:
        with tmp.open("w", newline="") as f:
            w = csv.writer(f, lineterminator="\n")
            w.writerow(["time", *names])
            for row in zip(*(c.tolist() for c in cols), strict=True):
                w.writerow([repr(v) for v in row])
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)  # a full disk or Ctrl-C leaves no stray .part
        raise
    return path


def read_csv(path: str | Path) -> dict[str, np.ndarray]:
    """The columns of a ``results.csv``."""
    a = np.genfromtxt(path, delimiter=",", names=True, deletechars="", dtype=float)
    return {n: np.atleast_1d(a[n]) for n in a.dtype.names}


def _groups(names: list[str]) -> dict[str, list[str]]:
    """Columns grouped per plot: by variable stem without the joint suffix (q_1, q_2 -> q),
    estimator/controller instances ``x_1``, ``x_2`` by variable."""
    out: dict[str, list[str]] = {}
    for n in names:
        inst, var = n.split(".", 1)
        stem = var.rsplit("_", 1)[0] if var[-2:] in ("_1", "_2") else var
        istem = inst.rsplit("_", 1)[0] if inst[-2:] in ("_1", "_2") else inst
        out.setdefault(f"{istem}.{stem}", []).append(n)
    return out


def plot(res: Results, out_dir: str | Path, title: str = "") -> list[Path]:
    """One PNG per group of columns (see :func:`_groups`), plus ``tracking.png`` with
    ``plant.q_i`` against ``trajectory.q_d_i`` when both are recorded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    t = res.time
    for key, names in _groups(list(res.columns)).items():
        fig, ax = plt.subplots(figsize=(8, 3.2))
        for n in names:
            ax.plot(t, res.columns[n], lw=0.8, label=n)
        ax.set_xlabel("time (s)")
        ax.set_title(f"{title} {key}".strip())
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
        fig.tight_layout()
        f = out_dir / f"{key.replace('.', '_')}.png"
        fig.savefig(f, dpi=90)
        plt.close(fig)
        files.append(f)
    pairs = [(f"plant.q_{i}", f"trajectory.q_d_{i}") for i in (1, 2)]
    pairs = [p for p in pairs if p[0] in res.columns and p[1] in res.columns]
    if pairs:
        fig, axs = plt.subplots(2, len(pairs), figsize=(8, 5), squeeze=False, sharex=True)
        for j, (q, qd) in enumerate(pairs):
            axs[0, j].plot(t, res.columns[qd], lw=0.8, label=qd)
            axs[0, j].plot(t, res.columns[q], lw=0.8, ls="--", label=q)
            axs[0, j].legend(fontsize=7)
            axs[1, j].plot(t, res.columns[q] - res.columns[qd], lw=0.8)
            axs[1, j].set_ylabel("q - q_d (rad)")
            axs[1, j].set_xlabel("time (s)")
        fig.tight_layout()
        f = out_dir / "tracking.png"
        fig.savefig(f, dpi=90)
        plt.close(fig)
        files.append(f)
    return files
