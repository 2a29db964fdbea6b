"""The report of compare, diagnose and improve (``--report DIR``): one self-contained HTML file.

:func:`write_report` renders a :class:`~mrm_cosim.diagnosis.verdict.Findings` -- results
computed once by the command -- into ``DIR/index.html``: the verdict in words first
(:func:`~mrm_cosim.diagnosis.verdict.verdict`), then the evidence, with every picture inline as
a PNG data URI, so the file can be mailed or archived alone. The pictures:

* the re-anchored window fit over the whole file (prediction error per signal) and a zoom on
  the worst failure, titled with the span it draws;
* the equation-error residuals (in noise levels, with the band that noise explains) against
  time, joint speed, motor angle modulo one revolution and joint position. Friction-like
  effects flip sign with the direction of motion, so against anything but speed the residual
  is drawn and averaged per sign of the joint speed: a single binned mean would cancel them;
* the torque-torsion loop and the operating regimes;
* given an improvement, the held-out error per channel and the held-out residuals before and
  after.

``DIR/findings.json`` beside it is the JSON of the same findings: a later ``improve --report
DIR`` on the same file and model takes the diagnosis from it rather than computing it again.
"""

from __future__ import annotations

import base64
import html
import io
import json
from pathlib import Path

import numpy as np

from mrm_cosim.arm import Arm
from mrm_cosim.diagnosis.compare import FAIL_THRESHOLD, REVERSAL_SPEED, Analysis
from mrm_cosim.diagnosis.residuals import channels, modules
from mrm_cosim.diagnosis.verdict import EVERYWHERE, Findings, Verdict, verdict

_NBINS = 30
#: span of the zoomed fit picture (s)
ZOOM_SPAN = 4.0
FINDINGS_FILE = "findings.json"
_POS, _NEG = "tab:red", "tab:blue"


def _n(x) -> float:
    """A figure for a title (None from the JSON-ready result -> nan)."""
    return float("nan") if x is None else float(x)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _everywhere(res: dict) -> bool:
    return (res["failures"]["fraction_of_time"] or 0.0) >= EVERYWHERE


def _shade(ax, res: dict, t0: float | None = None, t1: float | None = None) -> None:
    """Failure windows in red, clipped to [t0, t1]; none when the model fails everywhere (the
    whole axis would be red and say nothing)."""
    if _everywhere(res):
        return
    for w in res["failures"]["windows"]:
        a, b = w["start"], w["end"]
        if t0 is not None:
            if b < t0 or a > t1:
                continue
            a, b = max(a, t0), min(b, t1)
        ax.axvspan(a, b, color="tab:red", alpha=0.15, lw=0)


def _shade_note(res: dict) -> str:
    if _everywhere(res):
        return ("the model fails everywhere, not in windows "
                f"({100 * res['failures']['fraction_of_time']:.0f} % of the time): no shading")
    return "red: failure windows"


def _binned(ax, x: np.ndarray, y: np.ndarray, color: str = "k", nbins: int = _NBINS,
            label: str = "binned mean", edges: np.ndarray | None = None) -> None:
    if len(x) < 2 or not np.isfinite(x).all() or np.ptp(x) == 0:
        return
    if edges is None:
        edges = np.linspace(x.min(), x.max(), nbins + 1)
    nb = len(edges) - 1
    k = np.clip(np.digitize(x, edges) - 1, 0, nb - 1)
    cnt = np.bincount(k, minlength=nb)
    s = np.bincount(k, weights=y, minlength=nb)
    m = cnt > 3
    c = 0.5 * (edges[1:] + edges[:-1])
    ax.plot(c[m], s[m] / cnt[m], "-o", color=color, ms=3, lw=1.5, label=label,
            markeredgecolor="k", markeredgewidth=0.4)


def _band(ax) -> None:
    ax.axhspan(-1, 1, color="tab:green", alpha=0.12, lw=0, label="noise level (1 sigma)")
    for s in (-FAIL_THRESHOLD, FAIL_THRESHOLD):
        ax.axhline(s, color="tab:red", lw=0.8, ls="--")


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    _plt().close(fig)
    return buf.getvalue()


# --------------------------------------------------------------------------------------------
# pictures: each returns PNG bytes


_FIT_ROWS = [("q_meas_{i}", "q_{i}", "link angle q_{i}", 1.0, "mrad", 1e3),
             ("theta_meas_{i}", "theta_{i}", "motor angle theta_{i} / gamma", None, "mrad", 1e3),
             ("torsion_{i}", "torsion_{i}", "torsion theta_{i}/gamma - q_{i}", 1.0, "mrad", 1e3)]


def _gamma(an: Analysis, j: int) -> float:
    """Joint j's (0-based) reduction ratio in the model."""
    return modules(an.arm)[j].gamma


def _width(an: Analysis) -> float:
    """Figure width (in): 6 per joint column, as the 2-DOF figures' 12."""
    return 6.0 * max(an.sig.n, 2)


def _fig_fit(an: Analysis) -> bytes:
    """Prediction error of the re-anchored windows over the whole file."""
    plt = _plt()
    res, t = an.result, an.sig.t
    valid = an.pred["valid"]
    fig, axes = plt.subplots(3, an.sig.n, figsize=(_width(an), 8), sharex=True, squeeze=False)
    for j in range(an.sig.n):
        i = j + 1
        for r, (mk, pk, lab, f, unit, uf) in enumerate(_FIT_ROWS):
            f = 1.0 / _gamma(an, j) if f is None else f
            ax = axes[r, j]
            e = np.where(valid, f * (an.meas[mk.format(i=i)] - an.pred[pk.format(i=i)]), np.nan)
            ax.plot(t, uf * e, color="tab:blue", lw=0.5)
            ax.axhline(0.0, color="k", lw=0.6)
            _shade(ax, res)
            st = res["window_fit"]["signals"][mk.format(i=i)]
            ax.set_title(f"joint {i} {lab.format(i=i)}: fit {_n(st['fit_percent']):.1f} %, "
                         f"NRMSE {_n(st['nrmse']):.3g}", fontsize=9)
            ax.set_ylabel(f"measured - model ({unit})")
            if r == 2:
                ax.set_xlabel("time (s)")
    fig.suptitle(f"Prediction error over the whole file ({t[0]:g}-{t[-1]:g} s), plant restarted "
                 f"from the measured state every {res['window_fit']['window_s']:g} s\n"
                 f"({_shade_note(res)})", fontsize=10)
    fig.tight_layout()
    return _png(fig)


def zoom_span(res: dict, t: np.ndarray, span: float = ZOOM_SPAN) -> tuple[float, float]:
    """The span the zoomed fit picture draws: around the worst failure window's peak, else
    (no window, or the model fails everywhere) the middle of the file."""
    wins = res["failures"]["windows"]
    if wins and not _everywhere(res):
        c = max(wins, key=lambda w: w["peak"])["peak_time"]
    else:
        c = 0.5 * (t[0] + t[-1])
    t0 = max(t[0], c - span / 2)
    t1 = min(t[-1], t0 + span)
    return t0, t1


def _fig_zoom(an: Analysis) -> tuple[bytes, tuple[float, float]]:
    plt = _plt()
    res, t = an.result, an.sig.t
    t0, t1 = zoom_span(res, t)
    m = (t >= t0) & (t <= t1)
    fig, axes = plt.subplots(3, an.sig.n, figsize=(_width(an), 7.5), sharex=True,
                             squeeze=False)
    for j in range(an.sig.n):
        i = j + 1
        for r, (mk, pk, lab, f, _unit, _uf) in enumerate(_FIT_ROWS):
            f = 1.0 / _gamma(an, j) if f is None else f
            ax = axes[r, j]
            scale = 1e3 if r == 2 else 1.0
            ax.plot(t[m], scale * f * an.meas[mk.format(i=i)][m], color="0.2", lw=1.0,
                    label="measured")
            ax.plot(t[m], scale * f * an.pred[pk.format(i=i)][m], color="tab:orange", lw=1.0,
                    label=f"model ({res['window_fit']['window_s']:g} s windows)")
            _shade(ax, res, t0, t1)
            ax.set_xlim(t0, t1)
            ax.set_title(f"joint {i}: {lab.format(i=i)}", fontsize=9)
            ax.set_ylabel("mrad" if r == 2 else "rad")
            if r == 2:
                ax.set_xlabel("time (s)")
    axes[0, 0].legend(fontsize=8, loc="best")
    fig.suptitle(f"Zoom: measured vs model from {t0:.2f} to {t1:.2f} s of the "
                 f"{t[0]:g}-{t[-1]:g} s file\n({_shade_note(res)})", fontsize=10)
    fig.tight_layout()
    return _png(fig), (t0, t1)


def _scatter_grid(an: Analysis, title: str, xlabel: str, xfun, by_sign: bool = True) -> bytes:
    """Residual (noise levels) of the link and motor rows vs a per-joint variable.

    ``by_sign``: points and binned means per sign of the joint's speed (samples slower than
    the reversal speed left out of the means), because a friction-like residual has opposite
    signs in the two directions and its plain mean cancels.
    """
    plt = _plt()
    idx = an.idx
    nj = an.sig.n
    names = channels(nj)
    fig, axes = plt.subplots(2, nj, figsize=(_width(an), 7.5), squeeze=False)
    for j in range(nj):
        x = xfun(j)
        w = an.w[idx, j]
        for r, c in enumerate((j, nj + j)):
            ax = axes[r, j]
            y = an.u[idx, c]
            if by_sign:
                edges = np.linspace(x.min(), x.max(), _NBINS + 1) if np.ptp(x) > 0 else None
                for sel, col, sgn in ((w > 0, _POS, "> 0"), (w < 0, _NEG, "< 0")):
                    ax.plot(x[sel], y[sel], ".", ms=1.5, color=col, alpha=0.25)
                    fast = sel & (np.abs(w) >= REVERSAL_SPEED)
                    _binned(ax, x[fast], y[fast], color=col, edges=edges,
                            label=f"binned mean, w_{j + 1} {sgn}")
            else:
                ax.plot(x, y, ".", ms=1.5, color="tab:blue", alpha=0.35, label="residual")
                _binned(ax, x, y)
            _band(ax)
            lim = max(5.0, float(np.nanpercentile(np.abs(y), 99.5)) * 1.1)
            ax.set_ylim(-lim, lim)
            ax.set_title(f"{names[c]}", fontsize=9)
            ax.set_xlabel(xlabel.format(i=j + 1))
            ax.set_ylabel("residual (noise levels)")
            ax.legend(fontsize=7, loc="upper right")
    fig.suptitle(title + (" (red: joint moving forward, blue: backward)" if by_sign else ""),
                 fontsize=10)
    fig.tight_layout()
    return _png(fig)


def _fig_time(an: Analysis) -> bytes:
    plt = _plt()
    t = an.sig.t
    lo, hi = an.lo, an.hi
    res = an.result
    nj = an.sig.n
    fig, axes = plt.subplots(3, nj, figsize=(_width(an), 8.5), sharex=True, squeeze=False)
    blocks = np.array_split(np.arange(lo, hi), 10)
    edges = [t[b[0]] for b in blocks] + [t[blocks[-1][-1]]]
    for c, name in enumerate(channels(nj)):
        ax = axes[c // nj, c % nj]
        w = an.w[:, c % nj]
        ax.plot(t[lo:hi], an.u[lo:hi, c], lw=0.5, color="0.55")
        _band(ax)
        _shade(ax, res)
        # per direction of motion: a friction level that drifts keeps a zero mean
        for sign, col, lab in ((1, _POS, "forward"), (-1, _NEG, "backward")):
            means = []
            for b in blocks:
                sel = b[np.sign(w[b]) == sign]
                means.append(an.u[sel, c].mean() if len(sel) else np.nan)
            ax.step(edges, means + [means[-1]], where="post", color=col, lw=1.5,
                    label=f"mean per 10 % of the file, moving {lab}")
        st = res["equation_error"]["per_channel"][name]
        ax.set_title(f"{name}: RMS {_n(st['rms_noise_units']):.2f} noise levels "
                     f"(noise level {_n(st['noise_level']):.3g} {st['unit']})", fontsize=9)
        ax.set_ylabel("residual (noise levels)")
        if c >= 2 * nj:
            ax.set_xlabel("time (s)")
    axes[0, 0].legend(fontsize=7, loc="upper right")
    fig.suptitle("Equation-error residuals over the whole file (grey; green: noise band)\n"
                 f"({_shade_note(res)})", fontsize=10)
    fig.tight_layout()
    return _png(fig)


def _fig_torque(an: Analysis, tau_sensor: dict[str, np.ndarray]) -> bytes:
    plt = _plt()
    idx = an.idx
    fig, axes = plt.subplots(1, an.sig.n, figsize=(_width(an), 5), squeeze=False)
    for j in range(an.sig.n):
        i = j + 1
        ax = axes[0, j]
        tors = 1e3 * an.meas[f"torsion_{i}"][idx]
        ax.plot(tors, an.tau_f[:, j], ".", ms=1.5, color="tab:blue",
                label="model torque phi^-1(measured torsion)")
        # the link row's residual is the link-side torque the model misses
        est = an.tau_f[:, j] + an.r[idx, j]
        ax.plot(tors, est, ".", ms=1.5, color="tab:orange", alpha=0.6,
                label="link-side estimate: model torque + link residual")
        if f"tau_sensor_{i}" in tau_sensor:
            ax.plot(tors, tau_sensor[f"tau_sensor_{i}"][idx], ".", ms=1.0, color="k",
                    alpha=0.4, label="tau_sensor (measured)")
        ax.set_xlabel(f"measured torsion theta_{i}/gamma - q_{i} (mrad)")
        ax.set_ylabel(f"flexspline torque tau_f_{i} (Nm)")
        ax.set_title(f"joint {i}: torque vs torsion", fontsize=10)
        ax.legend(fontsize=8, loc="upper left", markerscale=5)
    fig.suptitle("Torque-torsion loop (a loop or a different slope: hysteresis, backlash, "
                 "stiffness)", fontsize=10)
    fig.tight_layout()
    return _png(fig)


def _fig_regimes(an: Analysis) -> bytes:
    plt = _plt()
    fig, axes = plt.subplots(1, an.sig.n, figsize=(_width(an), 4.5), squeeze=False)
    for j in range(an.sig.n):
        reg = an.result["regimes"][f"joint_{j + 1}"]
        names = [k for k in reg if k not in ("motor_angle_periodicity", "drift")]
        vals = [reg[k]["ratio"] or 0.0 for k in names]
        cols = ["tab:red" if reg[k]["flagged"] else "tab:blue" for k in names]
        ax = axes[0, j]
        ax.barh(names, vals, color=cols)
        ax.axvline(1.0, color="k", lw=0.8)
        ax.axvline(an.result["thresholds"]["ratio_flag"], color="tab:red", ls="--", lw=0.8)
        pm, dr = reg["motor_angle_periodicity"], reg["drift"]
        ax.set_title(f"joint {j + 1}: periodicity h{pm['top_harmonic']} x{_n(pm['ratio']):.1f}"
                     f"{' FLAG' if pm['flagged'] else ''}; drift p={_n(dr['p_value']):.2g}"
                     f"{' FLAG' if dr['flagged'] else ''}", fontsize=9)
        ax.set_xlabel("residual RMS inside / outside the regime (1)")
    fig.suptitle("Operating regimes (red: flagged)", fontsize=10)
    fig.tight_layout()
    return _png(fig)


def _fig_improvement(imp) -> bytes:
    """Held-out error per channel and held-out residuals, before and after (from the
    :class:`~mrm_cosim.diagnosis.improve.Improvement`: nothing is evaluated again)."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.8), gridspec_kw={"width_ratios": [1, 1.6]})
    ax = axes[0]
    names = imp.channels
    nc = len(names)
    x = np.arange(nc)
    ax.bar(x - 0.2, imp.before.per_channel, 0.4, label=f"before ({imp.error_before:.3g} overall)")
    ax.bar(x + 0.2, imp.after.per_channel, 0.4, label=f"after ({imp.error_after:.3g} overall)")
    ax.set_xticks(x, names, rotation=30)
    ax.set_ylabel("held-out error beyond sensor noise (noise levels)")
    ax.set_title(f"added {', '.join(imp.effects)}: reduction {imp.reduction:.1%}", fontsize=10)
    ax.legend(fontsize=8)
    ax2 = axes[1]
    tt = imp.held_out_time
    rb, ra = imp.before.residual, imp.after.residual
    # one common scale for every channel, so that the rows compare
    sb = max(3.0, float(np.nanpercentile(np.abs(rb), 99)))
    for c in range(nc):
        ax2.plot(tt, rb[:, c] / sb + 2 * (nc - 1 - c), color="tab:blue", lw=0.6,
                 label="before" if c == 0 else None)
        ax2.plot(tt, ra[:, c] / sb + 2 * (nc - 1 - c), color="tab:orange", lw=0.6,
                 label="after" if c == 0 else None)
    ax2.set_yticks([2 * (nc - 1 - c) for c in range(nc)], names)
    ax2.set_xlabel("time (s), held-out part")
    ax2.set_title(f"held-out residuals (offset per channel; one division = {sb:.3g} noise "
                  "levels)", fontsize=10)
    ax2.legend(fontsize=8, loc="upper right")
    fig.suptitle(f"Improvement on the held-out part ({tt[0]:.1f}-{tt[-1]:.1f} s, not used by "
                 "the fit)", fontsize=10)
    fig.tight_layout()
    return _png(fig)


# --------------------------------------------------------------------------------------------
# HTML


_CSS = """
body { font-family: sans-serif; max-width: 1250px; margin: 1em auto; color: #222; }
#verdict { border: 2px solid #444; padding: 0.6em 1.2em; background: #fafaf5; }
#verdict li { margin: 0.35em 0; }
.label { font-weight: bold; }
figure { margin: 1.2em 0; }
figcaption { font-size: 0.9em; color: #444; }
img { max-width: 100%; }
table { border-collapse: collapse; font-size: 0.9em; }
td, th { border: 1px solid #bbb; padding: 2px 8px; text-align: right; }
td:first-child, th:first-child { text-align: left; }
tr.missing { background: #fde8e8; }
"""


def _e(s: str) -> str:
    return html.escape(s, quote=True)


def _sentence(s: str) -> str:
    first = s.split(" ", 1)[0]
    if first.isalpha() and first.islower():  # not a channel or effect name such as motor_1
        s = s[:1].upper() + s[1:]
    return _e(s + ("" if s.endswith(".") else "."))


def _figure(png: bytes, name: str, caption: str) -> str:
    b64 = base64.b64encode(png).decode("ascii")
    return (f"<figure id='{name}'><img alt='{_e(name)}' src='data:image/png;base64,{b64}'>"
            f"<figcaption><b>{_e(name)}</b>: {_e(caption)}</figcaption></figure>")


def verdict_html(v: Verdict) -> str:
    """The verdict box: the summary sentences, in the order of :meth:`Verdict.lines`."""
    items = [("Where", v.where), ("When", v.when), ("Missing", v.missing),
             ("Runners-up", v.runners_up), ("Improvement", v.improvement), ("Next", v.hint)]
    li = "".join(f"<li><span class='label'>{k}:</span> {_sentence(s)}</li>"
                 for k, s in items if s)
    return f"<section id='verdict'><h2>Verdict</h2><ul>{li}</ul></section>"


def _candidates_table(diag: dict) -> str:
    rows = ["<table><tr><th>effect</th><th>score (F)</th><th>explains alone</th>"
            "<th>p (alone)</th><th>given the chosen effects</th><th></th></tr>"]
    for c in diag["candidates"]:
        if not c.get("identifiable", True):
            rows.append(f"<tr><td>{_e(c['effect'])}</td><td colspan='5'>"
                        f"{_e(c.get('note', ''))}</td></tr>")
            continue
        if c.get("missing"):
            k = c["conditional"]
            given, note = f"{100 * k['explained_fraction']:.1f} %", "missing"
        elif "given_missing" in c:
            g = c["given_missing"]
            given = f"{100 * g['explained_fraction']:.2g} % (p {g['p_value']:.2g})"
            note = diag["method"].get("rejected_by", {}).get(g["rejected_by"], g["rejected_by"])
        else:
            given, note = "", ""
        cls = " class='missing'" if c.get("missing") else ""
        rows.append(f"<tr{cls}><td>{_e(c['effect'])}</td><td>{c['score']:.4g}</td>"
                    f"<td>{100 * c['explained_fraction']:.2g} %</td>"
                    f"<td>{c.get('p_value', float('nan')):.2g}</td><td>{_e(given)}</td>"
                    f"<td>{_e(note)}</td></tr>")
    rows.append("</table>")
    return "".join(rows)


def _fit_table(res: dict) -> str:
    rows = ["<table><tr><th>signal</th><th>fit (%)</th><th>NRMSE</th><th>reference</th></tr>"]
    for name, st in res["window_fit"]["signals"].items():
        rows.append(f"<tr><td>{_e(name)}</td><td>{_n(st['fit_percent']):.2f}</td>"
                    f"<td>{_n(st['nrmse']):.3g}</td><td>{_e(st['reference'])}</td></tr>")
    rows.append("</table>")
    return "".join(rows)


def render_html(f: Findings, data: dict[str, np.ndarray] | None = None) -> str:
    """The whole report as one HTML string (pictures inline). ``data`` only supplies the
    optional ``tau_sensor_i`` columns to the torque-torsion picture."""
    an = f.analysis
    res = an.result
    v = verdict(f)
    idx = an.idx
    tau_sensor = {k: np.asarray(val, float) for k, val in (data or {}).items()
                  if k.startswith("tau_sensor_")}
    zoom_png, (z0, z1) = _fig_zoom(an)
    parts = ["<!doctype html>", "<html><head><meta charset='utf-8'>",
             f"<title>mrm-cosim report: {_e(f.source)}</title><style>{_CSS}</style></head><body>",
             f"<h1>Model vs measurement: {_e(f.source)}</h1>",
             f"<p>{res['duration_s']:.3g} s at {1 / res['sample_period_s']:.4g} Hz; model: "
             + (f"the {an.sig.n}-joint arm file" if isinstance(an.arm, Arm) else "reference arm")
             + f" (payload {res['model']['m_p']:g} kg)"
             + (f" with {_e(', '.join(res['model']['effects']))}" if res["model"]["effects"]
                else "") + ". Residuals are in noise levels: 1 is what sensor noise alone "
             "gives.</p>",
             verdict_html(v),
             "<h2>Where the model fails</h2><ul>"
             + "".join(f"<li>{_sentence(d)}</li>" for d in v.where_details) + "</ul>",
             _figure(_fig_time(an), "residual_vs_time", "equation-error residuals of the six "
                     "channels over the whole file, with the noise band and the mean per tenth "
                     "of the file for each direction of motion (drift)"),
             _figure(_fig_fit(an), "fit_windows", "prediction error (measured - model) of the "
                     f"plant restarted from the measured state every "
                     f"{res['window_fit']['window_s']:g} s, over the whole file"),
             _figure(zoom_png, "fit_zoom", f"measured vs model from {z0:.2f} to {z1:.2f} s "
                     "(around the worst failure window, else the middle of the file)"),
             _figure(_fig_regimes(an), "regimes", "residual RMS inside vs outside each "
                     "operating regime, flagged in red"),
             "<h3>Fit per signal</h3>", _fit_table(res)]
    parts.append("<h2>Which effect is missing</h2>")
    if f.diagnosis is not None:
        if f.diagnosis_note:
            parts.append(f"<p>{_sentence(f.diagnosis_note)}</p>")
        parts.append("<ul>" + "".join(f"<li>{_sentence(d)}</li>" for d in v.missing_details)
                     + "</ul>")
        parts.append(_candidates_table(f.diagnosis))
    else:
        parts.append("<p>No diagnosis in this report: run <code>mrm-cosim diagnose FILE "
                     "--report DIR</code> (before <code>improve</code>, with the same DIR) to "
                     "name the missing effect.</p>")
    parts += [
        _figure(_scatter_grid(an, "Residual vs joint speed", "joint speed w_{i} (rad/s)",
                              lambda j: an.w[idx, j], by_sign=False), "residual_vs_velocity",
                "residuals vs joint speed w = theta_dot/gamma with binned means (friction: "
                "Coulomb/viscous steps and slopes, Stribeck near zero)"),
        _figure(_scatter_grid(an, "Residual vs motor angle modulo one revolution",
                              "motor angle theta_{i} mod 2 pi (rad)",
                              lambda j: np.mod(an.sig.x[idx, an.sig.n + j], 2 * np.pi)),
                "residual_vs_motor_angle", "residuals vs motor angle modulo one revolution, "
                "per direction of motion (cogging, kinematic error)"),
        _figure(_scatter_grid(an, "Residual vs joint position", "joint position q_{i} (rad)",
                              lambda j: an.sig.x[idx, j]), "residual_vs_position",
                "residuals vs joint position, per direction of motion (payload: same in both "
                "directions; position-dependent friction: opposite)"),
        _figure(_fig_torque(an, tau_sensor), "torque_torsion", "model torque and link-side "
                "torque estimate vs measured torsion (hysteresis, backlash, stiffness)"),
    ]
    if f.improvement is not None:
        parts.append("<h2>What adding it did</h2><ul>"
                     + "".join(f"<li>{_sentence(d)}</li>" for d in v.improvement_details)
                     + "</ul>")
        parts.append(_figure(_fig_improvement(f.improvement), "improvement",
                             "held-out error per channel and held-out residuals before and "
                             "after the improvement"))
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


def write_report(findings: Findings, out_dir: str | Path,
                 data: dict[str, np.ndarray] | None = None) -> Path:
    """Write ``out_dir/index.html`` (self-contained) and ``out_dir/findings.json``.

    Parameters
    ----------
    findings
        What the command computed.
    out_dir
        Report folder (created).
    data
        The measurement columns, for the optional ``tau_sensor_i`` columns only.

    Returns
    -------
    Path
        The HTML file.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    page = render_html(findings, data)
    ip = out / "index.html"
    tmp = ip.with_name(ip.name + ".part")
    tmp.write_text(page)
    tmp.replace(ip)
    jp = out / FINDINGS_FILE
    tmp = jp.with_name(jp.name + ".part")
    tmp.write_text(json.dumps(findings.to_json(), indent=1, default=float) + "\n")
    tmp.replace(jp)
    return ip


def earlier_diagnosis(out_dir: str | Path, fingerprint: str) -> dict | None:
    """The diagnosis of an earlier command in ``out_dir`` on the same file and model, if any."""
    p = Path(out_dir) / FINDINGS_FILE
    try:
        doc = json.loads(p.read_text())
    except (OSError, ValueError):
        return None
    if doc.get("fingerprint") != fingerprint:
        return None
    return doc.get("diagnosis")
