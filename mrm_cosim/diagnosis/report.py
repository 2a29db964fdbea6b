"""Pictures of model versus measurement (``--report DIR`` of compare, diagnose and improve).

:func:`write_report` draws what :mod:`mrm_cosim.diagnosis.compare` computes, so that a person
can see where a model fails rather than read it: measured vs predicted signals on the
re-anchored windows with the failure windows shaded; the equation-error residuals (in units of
their sensor-noise level, with the band that noise explains) against speed, motor angle modulo
one revolution, joint position and time; the torque-torsion loop; and, given an improvement,
the held-out error before and after. ``index.html`` lists the pictures, one line each.
"""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np

from mrm_cosim.diagnosis.compare import FAIL_THRESHOLD, Analysis, analyse
from mrm_cosim.diagnosis.residuals import CHANNELS
from mrm_cosim.params import ArmParams, Effects

_NBINS = 30


def _n(x) -> float:
    """A figure for a title (None from the JSON-ready result -> nan)."""
    return float("nan") if x is None else float(x)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _shade(ax, windows: list[dict], t0: float | None = None, t1: float | None = None) -> None:
    for w in windows:
        if t0 is not None and (w["end"] < t0 or w["start"] > t1):
            continue
        ax.axvspan(w["start"], w["end"], color="tab:red", alpha=0.15, lw=0)


def _binned(ax, x: np.ndarray, y: np.ndarray, color: str = "k", nbins: int = _NBINS,
            label: str = "binned mean") -> None:
    if len(x) < 2 or not np.isfinite(x).all() or np.ptp(x) == 0:
        return
    edges = np.linspace(x.min(), x.max(), nbins + 1)
    k = np.clip(np.digitize(x, edges) - 1, 0, nbins - 1)
    cnt = np.bincount(k, minlength=nbins)
    s = np.bincount(k, weights=y, minlength=nbins)
    m = cnt > 3
    c = 0.5 * (edges[1:] + edges[:-1])
    ax.plot(c[m], s[m] / cnt[m], "-o", color=color, ms=3, lw=1.5, label=label)


def _band(ax) -> None:
    ax.axhspan(-1, 1, color="tab:green", alpha=0.12, lw=0, label="noise level (1 sigma)")
    for s in (-FAIL_THRESHOLD, FAIL_THRESHOLD):
        ax.axhline(s, color="tab:red", lw=0.8, ls="--")


def _focus(res: dict, t: np.ndarray, span: float = 4.0) -> tuple[float, float]:
    """A time span to zoom on: around the worst failure window, else after the first second."""
    wins = res["failures"]["windows"]
    if wins:
        w = max(wins, key=lambda w: w["peak"])
        c = w["peak_time"]
    else:
        c = min(t[0] + 1.0 + span / 2, 0.5 * (t[0] + t[-1]))
    t0 = max(t[0], c - span / 2)
    t1 = min(t[-1], t0 + span)
    return t0, t1


def _fig_windows(an: Analysis, out: Path) -> Path:
    plt = _plt()
    res, t = an.result, an.sig.t
    t0, t1 = _focus(res, t)
    m = (t >= t0) & (t <= t1)
    fig, axes = plt.subplots(3, 2, figsize=(12, 8.5), sharex=True)
    wins = res["failures"]["windows"]
    rows = [("q_meas_{i}", "q_{i}", "link angle q_{i} (rad)", 1.0),
            ("theta_meas_{i}", "theta_{i}", "motor angle theta_{i} / gamma (rad)",
             1.0 / an.arm.gamma),
            ("torsion_{i}", "torsion_{i}", "torsion theta_{i}/gamma - q_{i} (mrad)", 1e3)]
    for j in range(2):
        i = j + 1
        for r, (mk, pk, lab, f) in enumerate(rows):
            ax = axes[r, j]
            y = an.meas[mk.format(i=i)]
            yh = an.pred[pk.format(i=i)]
            ax.plot(t[m], f * y[m], color="0.2", lw=1.0, label="measured")
            ax.plot(t[m], f * yh[m], color="tab:blue", lw=1.0, label="model (0.1 s windows)")
            for k0 in an.pred["starts"]:
                if t0 <= t[k0] <= t1:
                    ax.axvline(t[k0], color="0.85", lw=0.5, zorder=0)
            _shade(ax, wins, t0, t1)
            st = res["window_fit"]["signals"][mk.format(i=i)]
            ax.set_title(f"joint {i}: fit {_n(st['fit_percent']):.1f} %, "
                         f"NRMSE {_n(st['nrmse']):.3g}", fontsize=9)
            ax.set_ylabel(lab.format(i=i))
            if r == 2:
                ax.set_xlabel("time (s)")
    axes[0, 0].legend(fontsize=8, loc="best")
    fig.suptitle("Measured vs model, plant restarted from the measured state every "
                 f"{res['window_fit']['window_s']:g} s (red: failure windows)")
    fig.tight_layout()
    p = out / "fit_windows.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def _scatter_grid(an: Analysis, out: Path, name: str, title: str, xlabel: str, xfun) -> Path:
    """Residual (noise units) of the link and motor rows vs a per-joint variable."""
    plt = _plt()
    idx = an.idx
    fig, axes = plt.subplots(2, 2, figsize=(12, 7.5))
    for j in range(2):
        x = xfun(j)
        for r, c in enumerate((j, 2 + j)):
            ax = axes[r, j]
            y = an.u[idx, c]
            ax.plot(x, y, ".", ms=1.5, color="tab:blue", alpha=0.35, label="residual")
            _binned(ax, x, y)
            _band(ax)
            lim = max(5.0, float(np.nanpercentile(np.abs(y), 99.5)) * 1.1)
            ax.set_ylim(-lim, lim)
            ax.set_title(f"{CHANNELS[c]}", fontsize=9)
            ax.set_xlabel(xlabel.format(i=j + 1))
            ax.set_ylabel("residual (noise levels)")
    axes[0, 0].legend(fontsize=8, loc="upper right")
    fig.suptitle(title)
    fig.tight_layout()
    p = out / name
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def _fig_time(an: Analysis, out: Path) -> Path:
    plt = _plt()
    t = an.sig.t
    lo, hi = an.lo, an.hi
    fig, axes = plt.subplots(3, 2, figsize=(12, 8.5), sharex=True)
    wins = an.result["failures"]["windows"]
    for c, name in enumerate(CHANNELS):
        ax = axes[c // 2, c % 2]
        ax.plot(t[lo:hi], an.u[lo:hi, c], lw=0.6, color="tab:blue")
        _band(ax)
        _shade(ax, wins)
        blocks = np.array_split(np.arange(lo, hi), 10)
        ax.step([t[b[0]] for b in blocks] + [t[blocks[-1][-1]]],
                [an.u[b, c].mean() for b in blocks] + [an.u[blocks[-1], c].mean()],
                where="post", color="k", lw=1.5, label="mean per 10 % of the file")
        st = an.result["equation_error"]["per_channel"][name]
        ax.set_title(f"{name}: RMS {_n(st['rms_noise_units']):.2f} noise levels "
                     f"(noise level {_n(st['noise_level']):.3g} {st['unit']})", fontsize=9)
        ax.set_ylabel("residual (noise levels)")
        if c >= 4:
            ax.set_xlabel("time (s)")
    axes[0, 0].legend(fontsize=8, loc="upper right")
    fig.suptitle("Equation-error residuals over time (red: failure windows, green: noise band)")
    fig.tight_layout()
    p = out / "residual_vs_time.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def _fig_torque(an: Analysis, data: dict, out: Path) -> Path:
    plt = _plt()
    idx = an.idx
    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    for j in range(2):
        i = j + 1
        ax = axes[j]
        tors = 1e3 * an.meas[f"torsion_{i}"][idx]
        ax.plot(tors, an.tau_f[:, j], ".", ms=1.5, color="tab:blue",
                label="model torque phi^-1(measured torsion)")
        # the link row's residual is the link-side torque the model misses
        est = an.tau_f[:, j] + an.r[idx, j]
        ax.plot(tors, est, ".", ms=1.5, color="tab:orange", alpha=0.6,
                label="link-side estimate: model torque + link residual")
        if f"tau_sensor_{i}" in data:
            ax.plot(tors, np.asarray(data[f"tau_sensor_{i}"])[idx], ".", ms=1.0, color="k",
                    alpha=0.4, label="tau_sensor (measured)")
        ax.set_xlabel(f"measured torsion theta_{i}/gamma - q_{i} (mrad)")
        ax.set_ylabel(f"flexspline torque tau_f_{i} (Nm)")
        ax.set_title(f"joint {i}: torque vs torsion", fontsize=10)
        ax.legend(fontsize=8, loc="upper left", markerscale=5)
    fig.suptitle("Torque-torsion loop (a loop or a different slope: hysteresis, backlash, "
                 "stiffness)")
    fig.tight_layout()
    p = out / "torque_torsion.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def _fig_regimes(an: Analysis, out: Path) -> Path:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for j in range(2):
        reg = an.result["regimes"][f"joint_{j + 1}"]
        names = [k for k in reg if k not in ("motor_angle_periodicity", "drift")]
        vals = [reg[k]["ratio"] or 0.0 for k in names]
        cols = ["tab:red" if reg[k]["flagged"] else "tab:blue" for k in names]
        ax = axes[j]
        ax.barh(names, vals, color=cols)
        ax.axvline(1.0, color="k", lw=0.8)
        ax.axvline(an.result["thresholds"]["ratio_flag"], color="tab:red", ls="--", lw=0.8)
        pm, dr = reg["motor_angle_periodicity"], reg["drift"]
        ax.set_title(f"joint {j + 1}: periodicity h{pm['top_harmonic']} x{_n(pm['ratio']):.1f}"
                     f"{' FLAG' if pm['flagged'] else ''}; drift p={_n(dr['p_value']):.2g}"
                     f"{' FLAG' if dr['flagged'] else ''}", fontsize=9)
        ax.set_xlabel("residual RMS inside / outside the regime (1)")
    fig.suptitle("Operating regimes (red: flagged)")
    fig.tight_layout()
    p = out / "regimes.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def _improved_model(improvement: dict, arm: ArmParams, effects: Effects
                    ) -> tuple[ArmParams, Effects] | None:
    if "_arm" in improvement and "_effects" in improvement:
        return improvement["_arm"], improvement["_effects"]
    model = improvement.get("model")
    if not model:
        return None
    a = arm.replace(**{k: float(v) for k, v in model.get("arm", {}).items()})
    e = Effects().replace(**{k: float(v) for k, v in model.get("effects", {}).items()})
    return a, e


def _fig_improvement(data: dict, arm: ArmParams, effects: Effects, improvement: dict,
                     out: Path) -> Path | None:
    from mrm_cosim.diagnosis.improve import TRAIN_FRACTION, _Problem

    plt = _plt()
    new = _improved_model(improvement, arm, effects)
    n = len(data["time"])
    frac = improvement.get("split", {}).get("train_fraction", TRAIN_FRACTION)
    cut = int(round(n * frac))
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.8), gridspec_kw={"width_ratios": [1, 1.6]})
    ax = axes[0]
    if new is not None:
        train = _Problem(data, arm, effects, 0, cut)
        test = _Problem(data, arm, effects, cut, n, scale=train.scale)

        def per_channel(a, e):
            r = test.vector(a, e).reshape(-1, 6)
            var = np.mean(r * r, axis=0)
            noise = (test.noise / test.scale) ** 2
            return np.sqrt(np.maximum(var - noise, 0.0)), r

        eb, rb = per_channel(arm, effects)
        ea, ra = per_channel(*new)
        x = np.arange(6)
        ax.bar(x - 0.2, eb, 0.4, label=f"before ({improvement['error_before']:.2f} overall)")
        ax.bar(x + 0.2, ea, 0.4, label=f"after ({improvement['error_after']:.2f} overall)")
        ax.set_xticks(x, CHANNELS, rotation=30)
        ax2 = axes[1]
        tt = test.sig.t[test.idx]
        for c in range(6):
            off = 0.0
            sb = 6.0
            ax2.plot(tt, rb[:, c] / sb + 2 * (5 - c) + off, color="tab:blue", lw=0.6,
                     label="before" if c == 0 else None)
            ax2.plot(tt, ra[:, c] / sb + 2 * (5 - c) + off, color="tab:orange", lw=0.6,
                     label="after" if c == 0 else None)
        ax2.set_yticks([2 * (5 - c) for c in range(6)], CHANNELS)
        ax2.set_xlabel("time (s), held-out part")
        ax2.set_ylabel("residual per channel (offset; 1 division = 12 noise levels)")
        ax2.set_title("held-out residuals before and after", fontsize=10)
        ax2.legend(fontsize=8, loc="upper right")
    else:
        ax.bar([0, 1], [improvement["error_before"], improvement["error_after"]],
               color=["tab:blue", "tab:orange"])
        ax.set_xticks([0, 1], ["before", "after"])
        axes[1].axis("off")
    ax.set_ylabel("held-out error beyond sensor noise (noise levels)")
    ax.set_title(f"added {', '.join(improvement.get('effects', []))}: reduction "
                 f"{improvement.get('reduction', 0.0):.0%}", fontsize=10)
    ax.legend(fontsize=8)
    fig.suptitle("Improvement on the held-out part of the file")
    fig.tight_layout()
    p = out / "improvement.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


_DESCRIPTIONS = {
    "fit_windows.png": "measured vs model signals (link angle, motor angle, torsion) on 0.1 s "
                       "windows restarted from the measured state, around the worst failure; "
                       "failure windows shaded red",
    "residual_vs_time.png": "equation-error residuals of the six channels over the file, in "
                            "noise levels, with the noise band, failure windows and the mean "
                            "per tenth of the file (drift)",
    "residual_vs_velocity.png": "residuals vs joint speed w = theta_dot/gamma, with binned "
                                "means (friction: reversals, Coulomb/viscous, Stribeck)",
    "residual_vs_motor_angle.png": "residuals vs motor angle modulo one revolution (cogging, "
                                   "kinematic error)",
    "residual_vs_position.png": "residuals vs joint position (payload, position-dependent "
                                "friction)",
    "torque_torsion.png": "model torque and link-side torque estimate vs measured torsion "
                          "(hysteresis, backlash, stiffness)",
    "regimes.png": "residual RMS inside vs outside each operating regime, flagged in red",
    "improvement.png": "held-out error per channel and held-out residuals before and after "
                       "the improvement",
}


def _index(out: Path, paths: list[Path], res: dict, diagnosis: dict | None) -> Path:
    lines = ["<!doctype html>", "<html><head><meta charset='utf-8'>",
             "<title>mrm-cosim report</title></head><body>", "<h1>Model vs measurement</h1>"]
    flagged = res["flagged"]
    summ = ", ".join(f"joint {g['joint']} {g['regime']}" for g in flagged) or "none"
    lines.append(f"<p>Flagged regimes: {html.escape(summ)}. Failure windows: "
                 f"{res['failures']['n_windows']} "
                 f"({100 * (res['failures']['fraction_of_time'] or 0):.1f} % of the time).</p>")
    if diagnosis:
        lines.append("<p>Diagnosis, missing effects: "
                     f"{html.escape(', '.join(diagnosis.get('missing_effects', [])))}</p>")
    lines.append("<ul>")
    for p in paths:
        d = html.escape(_DESCRIPTIONS.get(p.name, p.name))
        lines.append(f"<li><a href='{p.name}'>{p.name}</a>: {d}<br>"
                     f"<img src='{p.name}' width='900'></li>")
    lines += ["</ul>", "</body></html>"]
    ip = out / "index.html"
    ip.write_text("\n".join(lines) + "\n")
    return ip


def write_report(data: dict[str, np.ndarray], out_dir: str | Path, arm: ArmParams | None = None,
                 effects: Effects | None = None, compare_result: dict | None = None,
                 diagnosis: dict | None = None, improvement: dict | None = None) -> list[Path]:
    """Write the pictures and ``index.html`` into ``out_dir``; returns their paths.

    ``compare_result`` is not needed (the arrays are recomputed; when given, its failure windows
    and flags are drawn instead of the recomputed ones). ``improvement`` is the dict of
    ``improve.fit_effects`` (or ``improve.improve``: the model is rebuilt from its ``model``).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    arm = (arm or ArmParams()).validate()
    effects = (effects or Effects()).validate()
    an = analyse(data, arm, effects)
    if compare_result is not None:
        an.result["failures"] = compare_result.get("failures", an.result["failures"])
    idx = an.idx
    paths = [_fig_windows(an, out), _fig_time(an, out)]
    paths.append(_scatter_grid(an, out, "residual_vs_velocity.png",
                               "Residual vs joint speed", "joint speed w_{i} (rad/s)",
                               lambda j: an.w[idx, j]))
    paths.append(_scatter_grid(an, out, "residual_vs_motor_angle.png",
                               "Residual vs motor angle modulo one revolution",
                               "motor angle theta_{i} mod 2 pi (rad)",
                               lambda j: np.mod(an.sig.x[idx, 2 + j], 2 * np.pi)))
    paths.append(_scatter_grid(an, out, "residual_vs_position.png",
                               "Residual vs joint position", "joint position q_{i} (rad)",
                               lambda j: an.sig.x[idx, j]))
    paths.append(_fig_torque(an, data, out))
    paths.append(_fig_regimes(an, out))
    if improvement:
        p = _fig_improvement(data, arm, effects, improvement, out)
        if p is not None:
            paths.append(p)
    paths.append(_index(out, paths, an.result, diagnosis))
    return paths
