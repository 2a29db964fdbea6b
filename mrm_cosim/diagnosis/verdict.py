"""The verdict of ``compare``, ``diagnose`` and ``improve`` in words.

A command computes its results once and holds them in one :class:`Findings`: the comparison
(:class:`~mrm_cosim.diagnosis.compare.Analysis`), the diagnosis (the dict of
:func:`~mrm_cosim.diagnosis.diagnose.diagnose`) and the improvement
(:class:`~mrm_cosim.diagnosis.improve.Improvement`). :func:`verdict` reads them into a
:class:`Verdict`: where the model fails (channels, times, regimes, how far beyond sensor noise),
which effect is missing and the evidence, the runners-up and why they were not chosen, and what
adding the effect did to the held-out error. The terminal prints :meth:`Verdict.lines`, the JSON
stores :meth:`Findings.to_json`, the HTML report (``report.py``) shows both; none of them
computes anything again.

Every figure is in *noise levels*: the residual's RMS over the RMS that sensor noise alone gives
it (``compare.py``, equation-error residuals), so 1 is a perfect model.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

from mrm_cosim.arm import Arm
from mrm_cosim.diagnosis.compare import FAIL_THRESHOLD, Analysis
from mrm_cosim.params import ArmParams, Effects

#: a channel "fails" when its residual RMS exceeds this many noise levels (nominal synthetic
#: files give 0.7-1.4, tests/test_compare.py; a medium effect gives 10-50 on its rows)
CHANNEL_FAIL = 2.0
#: failure windows covering at least this fraction of the file are not windows: the model fails
#: everywhere
EVERYWHERE = 0.5
#: held-out error (noise levels beyond sensor noise) below which what is left counts as noise
LEFT_AS_NOISE = 0.5
#: a reduction of the held-out error below this counts as "little"
SMALL_REDUCTION = 0.2
#: runners-up named in the verdict
N_RUNNERS_UP = 3


@dataclass
class Findings:
    """What one command computed, once; every rendering (text, JSON, HTML) reads this."""

    source: str  # the measurement file, as the user named it
    fingerprint: str  # of the file and the model (:func:`fingerprint`)
    analysis: Analysis
    diagnosis: dict | None = None  # :func:`~mrm_cosim.diagnosis.diagnose.diagnose`
    improvement: object | None = None  # :class:`~mrm_cosim.diagnosis.improve.Improvement`
    #: where the diagnosis comes from when an earlier command computed it
    diagnosis_note: str | None = None

    def to_json(self) -> dict:
        """JSON-ready: the verdict, then the results it was read from."""
        out = {"source": self.source, "fingerprint": self.fingerprint,
               "verdict": asdict(verdict(self)), "compare": self.analysis.result}
        if self.diagnosis is not None:
            out["diagnosis"] = self.diagnosis
        if self.diagnosis_note:
            out["diagnosis_note"] = self.diagnosis_note
        if self.improvement is not None:
            out["improvement"] = self.improvement.to_dict()
        return out


@dataclass
class Verdict:
    """The verdict: one summary sentence per question, and the details behind each.

    The summaries are what the terminal prints (:meth:`lines`); the report opens with them and
    gives the details below.
    """

    where: str  # which channels fail, how far beyond noise
    when: str  # times (windows or everywhere) and regimes
    missing: str | None = None  # the missing effect and its evidence (diagnose)
    runners_up: str | None = None  # and why the others were not chosen (diagnose)
    improvement: str | None = None  # what adding it did to the held-out error (improve)
    hint: str | None = None  # what to run next
    where_details: list[str] = field(default_factory=list)
    missing_details: list[str] = field(default_factory=list)
    improvement_details: list[str] = field(default_factory=list)
    fails: bool = False

    def lines(self) -> list[str]:
        """The verdict in 3-5 lines for the terminal."""
        out = [f"where: {self.where}", f"when:  {self.when}"]
        if self.missing:
            out.append(f"missing: {self.missing}")
        if self.runners_up:
            out.append(f"runners-up: {self.runners_up}")
        if self.improvement:
            out.append(f"improvement: {self.improvement}")
        if self.hint and len(out) < 5:
            out.append(f"next: {self.hint}")
        return out


def fingerprint(path: str | Path, arm: ArmParams, effects: Effects) -> str:
    """SHA-256 of a measurement file's bytes and of the model: a later command in the same
    report folder reuses a diagnosis only when both are the same."""
    h = hashlib.sha256(Path(path).read_bytes())
    h.update(repr(arm).encode())
    h.update(repr(effects).encode())
    return h.hexdigest()


# --------------------------------------------------------------------------------------------


def _pct(x: float) -> str:
    x = 100.0 * x
    if x == 0:
        return "0 %"
    if abs(x) < 0.01:
        return "< 0.01 %"
    return f"{x:.1f} %" if abs(x) >= 1 else f"{x:.2g} %"


def _p(p: float | None) -> str:
    if p is None or not math.isfinite(p):
        return "p unknown"
    if p <= 1e-300:
        return "p < 1e-300"
    return f"p = {p:.2g}"


def _nl(x: float | None) -> str:
    if x is None or not math.isfinite(x):
        return "?"
    return f"{x:.3g}" if x < 10 else f"{x:.0f}"


def _and(items: list[str]) -> str:
    if len(items) <= 2:
        return " and ".join(items)
    return ", ".join(items[:-1]) + " and " + items[-1]


def _regime_words(item: dict, reg: dict, long: bool = False) -> str:
    """A flagged regime of :func:`compare.analyse` as words."""
    j, name, ch = item["joint"], item["regime"], item.get("channel")
    r = reg[f"joint_{j}"][name]
    if name == "motor_angle_periodicity":
        return (f"joint {j} periodically in the motor angle (harmonic {r['top_harmonic']}, "
                f"amplitude {_nl(r['amplitude_noise_units'])} noise levels on {ch})")
    if name == "drift":
        return (f"joint {j} drifting over the file ({ch} changes by "
                f"{_nl(r['change_over_file'])} noise levels)")
    where = {"reversal": "near velocity reversals", "high_torque": "at high torque",
             "high_speed": "at high speed", "position_low": "at low positions",
             "position_mid": "at middle positions",
             "position_high": "at high positions"}.get(name, name)
    how = f"{ch} {_nl(r.get('rms_inside'))} vs {_nl(r.get('rms_outside'))} noise levels elsewhere"
    if not long:
        return f"joint {j} {where} ({how})"
    return f"joint {j} {where}, {r.get('definition', '')}: {how}"


def _where(res: dict) -> tuple[str, str, list[str], bool]:
    eq = res["equation_error"]["per_channel"]
    fails = res["failures"]
    outside = fails["fraction_of_time_outside_band_per_channel"]
    rms = {c: st["rms_noise_units"] or 0.0 for c, st in eq.items()}
    bad = sorted((c for c in rms if rms[c] > CHANNEL_FAIL), key=lambda c: -rms[c])
    good = [c for c in rms if c not in bad]
    details = []
    for c in bad:
        details.append(f"{c}: residual RMS {_nl(rms[c])} noise levels, beyond +-{FAIL_THRESHOLD:g} "
                       f"noise levels {_pct(outside[c] or 0.0)} of the time")
    good_range = (f"{_nl(min(rms[c] for c in good))}-{_nl(max(rms[c] for c in good))}"
                  if good else "")
    if bad:
        where = (f"the model fails on {_and(bad)}: residual RMS "
                 f"{_and([_nl(rms[c]) for c in bad])} noise levels (1 = sensor noise)")
        if good:
            where += f"; the other channels are within noise ({good_range})"
    else:
        where = (f"the model fits within sensor noise on every channel (residual RMS "
                 f"{good_range} noise levels, 1 = sensor noise)")
    frac = fails["fraction_of_time"] or 0.0
    wins = fails["windows"]
    flagged = res["flagged"]
    if bad and frac >= EVERYWHERE:
        when = (f"it fails everywhere, not in windows: some channel is beyond "
                f"+-{FAIL_THRESHOLD:g} noise levels {_pct(frac)} of the time")
    elif wins:
        worst = sorted(wins, key=lambda w: -w["peak"])[:3]
        txt = "; ".join(f"{w['start']:.2f}-{w['end']:.2f} s ({w['channel']}, peak "
                        f"{_nl(w['peak'])} noise levels)" for w in worst)
        kind = "it fails in" if bad else "brief excursions only:"
        when = (f"{kind} {fails['n_windows']} window{'s' * (fails['n_windows'] != 1)} "
                f"covering {_pct(frac)} of the time; the largest at {txt}")
    else:
        when = (f"no channel leaves +-{FAIL_THRESHOLD:g} noise levels for "
                f"{fails['min_duration_s'] * 1e3:g} ms or more")
    if flagged:
        words = [_regime_words(g, res["regimes"]) for g in flagged]
        when += "; worst " + _and(words[:2])
        details += ["worse in a regime: " + _regime_words(g, res["regimes"], long=True)
                    for g in flagged]
    elif bad:
        when += "; no operating regime stands out (speed, torque, position, motor angle, time)"
    return where, when, details, bool(bad)


def _missing(diag: dict, fails: bool) -> tuple[str, str | None, list[str]]:
    alpha = diag["method"]["alpha"]
    min_frac = diag["method"]["min_fraction"]
    n_tests = diag["method"]["tests"]
    chosen = [c for c in diag["candidates"] if c.get("missing")]
    others = sorted((c for c in diag["candidates"] if not c.get("missing")
                     and c.get("identifiable", True)), key=lambda c: -c["score"])
    details = []
    if chosen:
        parts = []
        for c in chosen:
            k = c.get("conditional", c)
            given = " given the others" if len(chosen) > 1 else " of the residual the model leaves"
            parts.append(f"{c['effect']} explains {_pct(k['explained_fraction'])}{given} "
                         f"(F = {k['score']:.3g}, {_p(k['p_value'])})")
            details.append(f"{c['effect']}: best variant {k.get('variant', c.get('variant'))}, "
                           f"parameters " + ", ".join(f"{n} = {v:.3g}" for n, v in
                                                      k.get("parameters", {}).items()))
        total = diag["fit"]["explained_by_missing_effects"]
        test = f"p after Bonferroni over {n_tests} tests, alpha {alpha:g}"
        if len(chosen) == 1:
            missing = f"{parts[0]}; {test}"
        else:
            missing = (f"{_and([c['effect'] for c in chosen])}: {_and(parts)}; together "
                       f"{_pct(total)} of what the model leaves; {test}")
    elif fails:
        best = others[0] if others else None
        missing = ("no effect of the vocabulary explains the failure"
                   + (f": the best, {best['effect']}, explains {_pct(best['explained_fraction'])}"
                      f" ({_p(best['p_value'])})" if best else "")
                   + "; the cause may lie outside the vocabulary of effects")
    else:
        missing = (f"nothing is missing beyond sensor noise: no candidate is both significant "
                   f"(alpha {alpha:g} over {n_tests} tests) and explains {_pct(min_frac)} or more "
                   "of the residual")
    ru = []
    for c in others[:N_RUNNERS_UP]:
        g = c.get("given_missing")
        alone = f"alone {_pct(c['explained_fraction'])}"
        if chosen and g:
            names = _and(g["given"])
            why = {"p_value": "not significant", "fraction": f"below {_pct(min_frac)}",
                   "outranked": "passes, but the selection stopped before it"}[g["rejected_by"]]
            verb = "leaves" if len(g["given"]) == 1 else "leave"
            ru.append(f"{c['effect']} ({alone}, {_pct(g['explained_fraction'])} of what "
                      f"{names} {verb}{'' if g['rejected_by'] == 'outranked' else ': ' + why})")
        else:
            why = ("not significant" if (c.get("p_value") or 1.0) >= alpha
                   else f"below {_pct(min_frac)}")
            ru.append(f"{c['effect']} ({_pct(c['explained_fraction'])}, {_p(c.get('p_value'))}: "
                      f"{why})")
    runners = "; ".join(ru) if ru else None
    if chosen and others:
        details.append(f"runners-up explain part of the same residual alone, little once "
                       f"{_and([c['effect'] for c in chosen])} "
                       f"{'is' if len(chosen) == 1 else 'are'} in the model")
    return missing, runners, details


def _improvement(imp, diag: dict | None) -> tuple[str, list[str]]:
    names = _and(imp.effects)
    b, a, red = imp.error_before, imp.error_after, imp.reduction
    part = f"last {_pct(1 - imp.train_fraction)} of the file, not used by the fit"
    if red >= SMALL_REDUCTION:
        txt = (f"adding {names} cut the held-out error from {_nl(b)} to {_nl(a)} noise levels "
               f"beyond sensor noise ({_pct(red)} less; {part})")
    elif red >= 0:
        txt = (f"adding {names} changed the held-out error little: {_nl(b)} -> {_nl(a)} noise "
               f"levels beyond sensor noise ({_pct(red)} less; {part})")
    else:
        txt = (f"adding {names} made the held-out error worse: {_nl(b)} -> {_nl(a)} noise "
               f"levels beyond sensor noise ({part})")
    txt += ("; what is left is sensor noise" if a < LEFT_AS_NOISE
            else "; a misfit beyond sensor noise remains")
    pb, pa = imp.before.per_channel, imp.after.per_channel
    details = [f"{c}: {_nl(pb[k])} -> {_nl(pa[k])} noise levels beyond noise"
               for k, c in enumerate(imp.channels) if max(pb[k], pa[k]) > 0.1]
    details.append(f"training part: {_nl(imp.train_error_before)} -> "
                   f"{_nl(imp.train_error_after)}")
    if diag is not None:
        named = [e for e in diag["missing_effects"] if e != "none"]
        if set(named) != set(imp.effects):
            details.append(f"the diagnosis named {_and(named) if named else 'nothing'}; "
                           f"this run added {names}")
    return txt, details


def verdict(f: Findings) -> Verdict:
    """Read the findings into words (see the module doc)."""
    where, when, wd, fails = _where(f.analysis.result)
    v = Verdict(where=where, when=when, where_details=wd, fails=fails)
    if f.diagnosis is not None:
        v.missing, v.runners_up, v.missing_details = _missing(f.diagnosis, fails)
    if f.improvement is not None:
        v.improvement, v.improvement_details = _improvement(f.improvement, f.diagnosis)
    if f.diagnosis is None and f.improvement is None:
        v.hint = ("`mrm-cosim diagnose` names the missing effect" if fails
                  else "nothing to diagnose")
    elif f.improvement is None and f.diagnosis and f.diagnosis["missing_effects"] != ["none"]:
        adds = " --add ".join(f.diagnosis["missing_effects"])
        if isinstance(f.analysis.arm, Arm):  # an arm file's model (--arm)
            v.hint = (f"`mrm-cosim improve --arm ARM.toml --add {adds}` fits it on every joint "
                      "and scores it on held-out data")
        else:
            v.hint = (f"`mrm-cosim improve --add {adds}` fits it and scores it on held-out "
                      "data")
    return v
