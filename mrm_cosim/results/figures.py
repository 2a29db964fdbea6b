"""The paper's Figs. 1-8 (CCDC 2022) as PNG files, from RECORDED results.

The figures, numbered as in the paper:

=====  =====  ============================================================================
Fig.   joint  content
=====  =====  ============================================================================
1, 2   1, 2   torque estimate: unfiltered eq. (13) ``tau_meas`` and the estimator's
              ``tau_hat`` (RARKF in the paper's run), with the true ``tau_f``
3      1      estimate error ``tau_hat - tau_f`` (RARKF)
4      1      estimate error of the second-order low-pass
5      2      estimate error ``tau_hat - tau_f`` (RARKF)
6      2      estimate error of the second-order low-pass
7, 8   1, 2   tracking: ``q`` and ``q_d`` (rad), and the error ``q - q_d`` (mrad)
=====  =====  ============================================================================

Results are a mapping of column name to array, in either naming scheme (see :data:`SIGNALS`):
the in-process one of :func:`mrm_cosim.monolithic.run_closed_loop` (``q_1``, ``tau_f_1``,
``q_d_1``, ``tau_hat_1``, ``tau_meas_1``) or the co-simulation ``results.csv`` one
(``plant.q_1``, ``plant.tau_f_1``, ``trajectory.q_d_1``, ``estimator_1.tau_hat``,
``estimator_1.tau_meas``), read by :func:`load_results_csv`. A missing column raises
``ValueError`` naming it and the names looked for.

Derived signals, when not recorded: ``tau_meas_i`` from the encoders ``theta_meas_i,
q_meas_i`` (eq. (13) with the estimator's compliance); the low-pass estimate ``tau_lp_i`` by
running the estimator's method-1 filter (:func:`mrm_cosim.estimator.lowpass_design`, ZOH, at rest
at the first sample, exactly as ``TorqueEstimator(method=1)`` does) over ``tau_meas_i`` at the
recorded time step.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np

from mrm_cosim.estimator import EstimatorParams, lowpass_design, tau_meas_np

JOINTS = (1, 2)

#: canonical signal -> column names looked for (``{i}`` is the joint), in order of preference
SIGNALS: dict[str, tuple[str, ...]] = {
    "q": ("q_{i}", "plant.q_{i}"),
    "q_d": ("q_d_{i}", "trajectory.q_d_{i}"),
    "tau_f": ("tau_f_{i}", "plant.tau_f_{i}"),
    "tau_hat": ("tau_hat_{i}", "estimator_{i}.tau_hat"),
    "tau_meas": ("tau_meas_{i}", "estimator_{i}.tau_meas"),
    "tau_lp": ("tau_lp_{i}", "lowpass_{i}.tau_hat"),
    "theta_meas": ("theta_meas_{i}", "plant.theta_meas_{i}"),
    "q_meas": ("q_meas_{i}", "plant.q_meas_{i}"),
}
TIME_NAMES = ("time", "t")

#: (figure number, kind, joint, file stem), in the paper's order
FIGURES: tuple[tuple[int, str, int, str], ...] = (
    (1, "torque", 1, "fig1_torque_joint1"),
    (2, "torque", 2, "fig2_torque_joint2"),
    (3, "est_error", 1, "fig3_estimate_error_joint1"),
    (4, "lp_error", 1, "fig4_lowpass_error_joint1"),
    (5, "est_error", 2, "fig5_estimate_error_joint2"),
    (6, "lp_error", 2, "fig6_lowpass_error_joint2"),
    (7, "tracking", 1, "fig7_tracking_joint1"),
    (8, "tracking", 2, "fig8_tracking_joint2"),
)

#: shared look of every figure (matplotlib rcParams)
STYLE: dict[str, object] = {
    "figure.figsize": (7.5, 3.6),
    "figure.dpi": 100,
    "font.size": 9,
    "axes.titlesize": 10,
    "axes.labelsize": 9,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "legend.fontsize": 8,
    "legend.framealpha": 0.85,
    "lines.linewidth": 0.8,
    "savefig.dpi": 100,
}
COLORS = {"true": "black", "meas": "#9bb7d4", "est": "#d62728", "lp": "#2ca02c", "des": "black"}


# --------------------------------------------------------------------------------------------
# Columns


def _candidates(canonical: str) -> tuple[str, ...]:
    """Column names looked for a canonical name (``time`` or ``<signal>_<joint>``)."""
    if canonical == "time":
        return TIME_NAMES
    sig, _, j = canonical.rpartition("_")
    if sig not in SIGNALS or not j.isdigit():
        raise KeyError(f"{canonical!r} is not a canonical signal name (time or <signal>_<joint>)")
    return tuple(n.format(i=j) for n in SIGNALS[sig])


def _missing(results: Mapping[str, object], canonical: str, extra: str = "") -> ValueError:
    looked = ", ".join(repr(n) for n in _candidates(canonical))
    have = sorted(str(k) for k in results)
    shown = ", ".join(have[:30]) + (", ..." if len(have) > 30 else "")
    return ValueError(
        f"results have no column for {canonical} (looked for {looked}{extra}); "
        f"available columns: {shown or 'none'}"
    )


def map_columns(
    results: Mapping[str, object],
    required: Iterable[str] = (),
    joints: Iterable[int] = JOINTS,
) -> dict[str, np.ndarray]:
    """The recorded signals under their canonical names (``time``, ``q_1``, ``tau_f_2``, ...).

    Parameters
    ----------
    results
        Column name -> array, in either naming scheme (:data:`SIGNALS`).
    required
        Canonical names that must be present.
    joints
        Joint numbers to look for.

    Returns
    -------
    dict
        Every canonical signal found, as a 1-D float array (the first candidate name present
        wins). Raises ``ValueError`` naming the first missing ``required`` signal and the
        column names looked for.
    """
    out: dict[str, np.ndarray] = {}
    names = ["time"] + [f"{s}_{i}" for i in joints for s in SIGNALS]
    for c in names:
        for n in _candidates(c):
            if n in results:
                out[c] = np.atleast_1d(np.asarray(results[n], dtype=float))
                break
    for c in required:
        if c not in out:
            _candidates(c)  # KeyError for a name that is not canonical
            raise _missing(results, c)
    return out


def load_results_csv(path: str | Path) -> dict[str, np.ndarray]:
    """The columns of a results CSV (header row, then numbers) with the names kept verbatim
    (dotted ``plant.q_1`` included). Empty cells read as NaN."""
    path = Path(path)
    with path.open(newline="") as f:
        rd = csv.reader(f)
        try:
            header = [h.strip() for h in next(rd)]
        except StopIteration:
            raise ValueError(f"{path}: empty file, no header row") from None
        rows = [r for r in rd if r]
    n = len(header)
    data = np.full((len(rows), n), np.nan)
    for k, r in enumerate(rows):
        if len(r) != n:
            raise ValueError(f"{path}: line {k + 2} has {len(r)} fields, the header {n}")
        data[k] = [float(v) if v.strip() else math.nan for v in r]
    return {h: data[:, j].copy() for j, h in enumerate(header)}


# --------------------------------------------------------------------------------------------
# Derived signals


def lowpass_offline(
    tau_meas: np.ndarray, h: float | None = None, params: EstimatorParams | None = None
) -> np.ndarray:
    """The estimator's second-order low-pass (method 1: ``omega, zeta`` of ``params``, ZOH at
    ``h``, default ``params.h_s``) over a recorded ``tau_meas``, at rest at its first sample."""
    from scipy.signal import lfilter, lfilter_zi

    p = params or EstimatorParams()
    y = np.asarray(tau_meas, dtype=float)
    if y.size == 0:
        return y.copy()
    b0, b1, b2, a1, a2 = lowpass_design(float(p.omega), float(p.zeta), float(h or p.h_s))
    b, a = [b0, b1, b2], [1.0, a1, a2]
    return lfilter(b, a, y, zi=lfilter_zi(b, a) * y[0])[0]


def _time_step(t: np.ndarray, default: float) -> float:
    if t.size < 2:
        return default
    dt = float(np.median(np.diff(t)))
    return dt if dt > 0 and math.isfinite(dt) else default


def _prepare(
    results: Mapping[str, object], params: EstimatorParams
) -> tuple[dict[str, np.ndarray], float]:
    """Canonical signals needed by the figures, with ``tau_meas_i`` and ``tau_lp_i`` derived
    when they are not recorded."""
    m = map_columns(results, required=("time",))
    t = m["time"]
    h = _time_step(t, float(params.h_s))
    for i in JOINTS:
        if f"tau_meas_{i}" not in m and f"theta_meas_{i}" in m and f"q_meas_{i}" in m:
            m[f"tau_meas_{i}"] = tau_meas_np(
                m[f"theta_meas_{i}"],
                m[f"q_meas_{i}"],
                params.gamma,
                params.k_f0,
                params.c_f,
                params.k_w0,
                params.c_w,
            )
        for s in ("q", "q_d", "tau_f", "tau_hat", "tau_meas"):
            c = f"{s}_{i}"
            if c not in m:
                extra = (
                    f"; or {', '.join(_candidates(f'theta_meas_{i}') + _candidates(f'q_meas_{i}'))}"
                    " to compute it by eq. (13)"
                    if s == "tau_meas"
                    else ""
                )
                raise _missing(results, c, extra)
            if m[c].shape != t.shape:
                raise ValueError(f"column for {c} has {m[c].size} samples, time has {t.size}")
        if f"tau_lp_{i}" not in m:
            m[f"tau_lp_{i}"] = lowpass_offline(m[f"tau_meas_{i}"], h, params)
    return m, h


# --------------------------------------------------------------------------------------------
# Figures


def _stats(e: np.ndarray) -> str:
    e = e[np.isfinite(e)]
    if e.size == 0:
        return "no finite samples"
    return f"RMS {np.sqrt(np.mean(e * e)):.3g}, max |.| {np.max(np.abs(e)):.3g}"


def _textbox(ax, text: str) -> None:
    ax.text(
        0.01,
        0.97,
        text,
        transform=ax.transAxes,
        va="top",
        ha="left",
        fontsize=8,
        bbox={"boxstyle": "round", "fc": "white", "ec": "0.7", "alpha": 0.85},
    )


def _new_figure(nrows: int = 1, height: float | None = None):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    w, h = STYLE["figure.figsize"]  # type: ignore[misc]
    fig = Figure(figsize=(w, height or h), layout="constrained")
    FigureCanvasAgg(fig)
    axs = fig.subplots(nrows, 1, sharex=True, squeeze=False)[:, 0]
    return fig, axs


def _err_limits(*errs: np.ndarray) -> tuple[float, float]:
    vals = [np.max(np.abs(e[np.isfinite(e)])) for e in errs if np.isfinite(e).any()]
    a = 1.1 * max(vals) if vals else 1.0
    return (-a, a) if a > 0 else (-1.0, 1.0)


def paper_figures(
    results: Mapping[str, np.ndarray],
    out_dir: str | Path,
    prefix: str = "",
    *,
    estimate_label: str = "RARKF",
    params: EstimatorParams | None = None,
    t_from: float = 2.0,
    dpi: int | None = None,
) -> list[Path]:
    """Write the paper's Figs. 1-8 (see the module docstring) as PNG files.

    Parameters
    ----------
    results
        Recorded columns, either naming scheme (:data:`SIGNALS`); needs ``time`` and per joint
        ``q, q_d, tau_f, tau_hat`` and ``tau_meas`` (or the encoders ``theta_meas, q_meas``).
        ``tau_lp_i`` is used if present, else computed (see :func:`lowpass_offline`).
    out_dir
        Directory (created if needed).
    prefix
        Prepended to every file name (``<prefix>fig1_torque_joint1.png``, ...).
    estimate_label
        Name of the estimator behind ``tau_hat`` in titles and legends.
    params
        Estimator parameters for the derived signals (compliance of eq. (13), low-pass
        ``omega, zeta``); default the reference :class:`EstimatorParams`.
    t_from
        Tracking-error statistics (Figs. 7-8) are taken from this time on (s), if the record
        reaches it, else over the whole record.
    dpi
        Resolution (default :data:`STYLE` ``savefig.dpi``).

    Returns
    -------
    list of Path
        The 8 files, in figure order.
    """
    import matplotlib

    p = params or EstimatorParams()
    m, _ = _prepare(results, p)
    t = m["time"]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    f_lp = float(p.omega) / (2.0 * math.pi)
    lp_label = f"2nd-order low-pass (f_n {f_lp:g} Hz, zeta {float(p.zeta):g})"
    err = {
        (kind, i): m[f"{'tau_hat' if kind == 'est_error' else 'tau_lp'}_{i}"] - m[f"tau_f_{i}"]
        for kind in ("est_error", "lp_error")
        for i in JOINTS
    }
    lim = {i: _err_limits(err[("est_error", i)], err[("lp_error", i)]) for i in JOINTS}
    files: list[Path] = []
    with matplotlib.rc_context(STYLE):
        for num, kind, i, stem in FIGURES:
            if kind == "torque":
                fig, (ax,) = _new_figure()
                ax.plot(t, m[f"tau_meas_{i}"], color=COLORS["meas"], label="No filter (eq. 13)")
                ax.plot(t, m[f"tau_hat_{i}"], color=COLORS["est"], label=f"{estimate_label} filter")
                ax.plot(t, m[f"tau_f_{i}"], color=COLORS["true"], lw=0.7, ls="--", label="True")
                ax.margins(y=0.18)
                ax.set_ylabel("Joint torque estimation (N·m)")
                ax.set_title(
                    f"Fig. {num}: estimated torque of joint {i}, unfiltered and "
                    f"{estimate_label} filtered"
                )
                ax.legend(loc="upper right", ncols=3)
                axes = [ax]
            elif kind in ("est_error", "lp_error"):
                fig, (ax,) = _new_figure()
                e = err[(kind, i)]
                name = estimate_label if kind == "est_error" else lp_label
                ax.plot(t, e, color=COLORS["est" if kind == "est_error" else "lp"])
                ax.axhline(0.0, color="0.4", lw=0.5)
                ax.set_ylim(*lim[i])
                ax.set_ylabel("Joint torque estimation error (N·m)")
                ax.set_title(f"Fig. {num}: joint {i} torque estimation error, {name}")
                _textbox(ax, f"{name} - true tau_f: {_stats(e)} N·m")
                axes = [ax]
            else:
                fig, (ax, ax_e) = _new_figure(2, height=4.8)
                ax.plot(t, m[f"q_d_{i}"], color=COLORS["des"], ls="--", label="Desired trajectory")
                ax.plot(t, m[f"q_{i}"], color=COLORS["est"], lw=0.7, label="Actual trajectory")
                ax.margins(y=0.18)
                ax.set_ylabel("Position tracking (rad)")
                ax.set_title(f"Fig. {num}: joint {i} trajectory tracking")
                ax.legend(loc="upper right", ncols=2)
                e = m[f"q_{i}"] - m[f"q_d_{i}"]
                ax_e.plot(t, 1e3 * e, color="#1f77b4", label="Trajectory error")
                ax_e.axhline(0.0, color="0.4", lw=0.5)
                ax_e.set_ylabel("Tracking error (mrad)")
                sel = t >= t_from
                if not sel.any() or not (t < t_from).any():
                    sel = np.ones_like(t, dtype=bool)
                    when = "whole record"
                else:
                    when = f"t >= {t_from:g} s"
                _textbox(ax_e, f"q - q_d, {when}: {_stats(1e3 * e[sel])} mrad")
                axes = [ax, ax_e]
            axes[-1].set_xlabel("Time (s)")
            if t.size:
                axes[-1].set_xlim(float(t[0]), float(t[-1]))
            path = out_dir / f"{prefix}{stem}.png"
            fig.savefig(path, dpi=dpi or STYLE["savefig.dpi"])
            files.append(path)
    return files
