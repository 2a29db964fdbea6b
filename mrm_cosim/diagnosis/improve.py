"""Add effects to the model, fit them on the first 70 % of a file, score the last 30 %.

The fit minimises the weighted equation-error residuals (``residuals.py``) of the training part
with :func:`scipy.optimize.least_squares` over the plant's own effect parameters (so the result
is a plant model: :func:`save_model` writes it, the FMU takes the same parameter names). The
error reported before and after is computed on the held-out part, with the weights of the
training part, so that overfitting cannot look like success: the RMS of the weighted residuals
*beyond what sensor noise explains* (per row, the residual variance minus the variance that
sensor noise alone gives, :func:`~mrm_cosim.diagnosis.residuals.noise_level` averaged over
:data:`NOISE_REALIZATIONS` quantization offsets, floored at 0). The total RMS, noise included,
is reported beside it (``total_before``, ``total_after``).

The weights and the noise level come from the model a run *starts* from (sensor noise reaches
the residuals through that model's equations), so the error is in units of that model's noise:
re-running with the saved model (``--model``) gives an ``error_before`` that differs from the
first run's ``error_after`` by design (issue 11, S4). Compare errors within one run.

Fit and error use the motor rows in their reversal-aware form (``speed_band``,
:func:`~mrm_cosim.diagnosis.residuals.band_motor_rows`): filtered consistently with the
acceleration estimate, and with the friction's sign taken as unknown where the estimated speed
is within :data:`~mrm_cosim.diagnosis.residuals.SPEED_BAND` of zero. With the plain equation
error even the true Stribeck model kept 0.42-0.53 of the reference model's held-out error
(reversal artefacts, exactly where Stribeck friction acts; on synthetic 60 s files, seeds 1-2);
now it keeps 0.03-0.14, and the other effects' figures did not fall.

The fitted parameters, their bounds and start values come from each effect's one definition
(``mrm_cosim/plant/effects.py``): friction effects marked ``refits_friction`` re-fit the nominal
Coulomb and viscous levels with them (a friction that varies with position or time also moves
its mean level); the others fit their own parameters. Nonlinear shape parameters without a good
local start (a harmonic number, a Stribeck speed, a hysteresis width) start from the best
variant of the diagnosis grid, or from the definition's ``grid`` of starts.

The model is the 2-DOF :class:`~mrm_cosim.params.ArmParams` with its
:class:`~mrm_cosim.params.Effects`, or an N-joint :class:`~mrm_cosim.arm.Arm` of an arm file
(docs/arm_file.md), which carries each joint's effects itself. For an arm the fit frees the
same parameters on every joint (named ``<stem>_<i>`` as the 2-DOF ``Effects`` fields, i = 1..N)
and the payload's ``m_p`` (the arm file's ``[payload] m``); the improved arm is written as an
arm file (:func:`mrm_cosim.arm.save_arm`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from mrm_cosim.arm import Arm
from mrm_cosim.diagnosis.candidates import CANDIDATES, make_context
from mrm_cosim.diagnosis.diagnose import DECIMATE
from mrm_cosim.diagnosis.residuals import (
    SMOOTH_WINDOW,
    SPEED_BAND,
    channels,
    estimate_signals,
    noise_level,
    residuals,
    smooth,
)
from mrm_cosim.params import EFFECT_NAMES, ArmParams, Effects, ParameterError, read_toml
from mrm_cosim.plant.effects import BY_NAME, EFFECTS, Effect

TRAIN_FRACTION = 0.7
#: offsets and draws averaged for the held-out error's sensor-noise level
NOISE_REALIZATIONS = 8


@dataclass
class Param:
    name: str  # an Effects field or "m_p"
    lo: float
    hi: float
    log: bool = False


def _free(effect: Effect, n: int = 2) -> list[Param]:
    """The fitted parameters of ``effect`` on an ``n``-joint arm: those of its definition with
    fit bounds (``plant/effects.py``), then, for a friction effect that re-fits the friction
    level, those of ``coulomb_viscous``; per joint, joint 1 to n."""
    own = [p for p in effect.params if p.fit is not None]
    if effect.refits_friction:
        own += [p for p in BY_NAME["coulomb_viscous"].params if p.fit is not None]
    out = []
    for p in own:
        names = [p.stem] if p.arm_field else [f"{p.stem}_{j}" for j in range(1, n + 1)]
        out += [Param(n, p.fit.lo, p.fit.hi, p.fit.log) for n in names]
    return out


#: effect -> its fitted parameters and their bounds (from the effect definitions), 2-DOF arm
FREE: dict[str, list[Param]] = {e.name: _free(e) for e in EFFECTS}


def joint_count(arm: ArmParams | Arm) -> int:
    """Joints of a model: an :class:`~mrm_cosim.arm.Arm`'s, 2 for ``ArmParams``."""
    return arm.n if isinstance(arm, Arm) else 2


def _get(arm: ArmParams | Arm, effects: Effects | None, name: str) -> float:
    """A fitted parameter's present value: ``m_p``, or the effect field ``<stem>_<i>``."""
    if name == "m_p":
        return float(arm.m_p)
    if isinstance(arm, Arm):
        stem, i = name.rsplit("_", 1)
        return float(getattr(arm.joints[int(i) - 1], stem))
    return float(getattr(effects, name))


def _set(arm: ArmParams | Arm, effects: Effects | None, values: dict[str, float]
         ) -> tuple[ArmParams | Arm, Effects | None]:
    """The model with ``values`` (``m_p`` and effect fields ``<stem>_<i>``) set; an
    :class:`~mrm_cosim.arm.Arm` gets its effect fields on joint i."""
    arm_changes = {k: v for k, v in values.items() if k == "m_p"}
    eff_changes = {k: v for k, v in values.items() if k != "m_p"}
    if not isinstance(arm, Arm):
        return arm.replace(**arm_changes), effects.replace(**eff_changes)
    arm = arm.replace(**arm_changes)
    per_joint: dict[int, dict[str, float]] = {}
    for name, v in eff_changes.items():
        stem, i = name.rsplit("_", 1)
        per_joint.setdefault(int(i) - 1, {})[stem] = v
    for j, changes in per_joint.items():
        arm = arm.with_joint(j, **changes)
    return arm, effects


class _Problem:
    """Weighted, decimated residuals of a time slice of the file, for a parameter vector."""

    def __init__(self, data, arm: ArmParams | Arm, effects: Effects | None, lo: int, hi: int,
                 scale: np.ndarray | None = None, speed_band: float = SPEED_BAND,
                 realizations: int = NOISE_REALIZATIONS) -> None:
        part = {k: np.asarray(v)[lo:hi] for k, v in data.items()}
        part["time"] = part["time"] - part["time"][0] + data["time"][lo]
        self.sig = estimate_signals(part)
        self.arm, self.effects = arm, effects
        n = len(self.sig.t)
        # all samples, reversals included: the low-speed effects (Stribeck) live there
        self.idx = np.arange(SMOOTH_WINDOW, n - SMOOTH_WINDOW, DECIMATE)
        self.band = speed_band
        self.noise = noise_level(part, arm, effects, self.idx, realizations=realizations,
                                 speed_band=speed_band)
        self.scale = self.noise if scale is None else scale

    def vector(self, arm: ArmParams | Arm, effects: Effects | None) -> np.ndarray:
        r = residuals(self.sig, arm, effects, speed_band=self.band, at=self.idx) / self.scale
        r = r - r.mean(axis=0)  # offsets (sensor biases) are not what an effect explains
        return r.ravel()

    def error(self, arm: ArmParams | Arm, effects: Effects | None) -> float:
        """RMS of the residuals beyond what sensor noise explains (see module doc)."""
        r = self.vector(arm, effects).reshape(-1, 3 * self.sig.n)
        var = np.mean(r * r, axis=0)
        noise = (self.noise / self.scale) ** 2
        return float(np.sqrt(np.mean(np.maximum(var - noise, 0.0))))

    def total(self, arm: ArmParams | Arm, effects: Effects | None) -> float:
        v = self.vector(arm, effects)
        return float(np.sqrt(np.mean(v * v)))


def _apply(arm: ArmParams | Arm, effects: Effects | None, params: list[Param], x: np.ndarray
           ) -> tuple[ArmParams | Arm, Effects | None]:
    return _set(arm, effects, {p.name: float(math.exp(v) if p.log else v)
                               for p, v in zip(params, x, strict=True)})


def _start_values(effect: str, ctx_problem: _Problem, effects: Effects | None,
                  arm: ArmParams | Arm) -> dict[str, float]:
    """Starting values: the effect definition's ``start`` (``plant/effects.py``) of the best
    diagnosis variant's shape and linear coefficients; none for an effect started from its
    ``grid`` only (:func:`_grid_starts`)."""
    spec = BY_NAME[effect]
    if spec.start is None:
        return {}
    ctx = make_context(ctx_problem.sig, arm, effects)
    idx, scale = ctx_problem.idx, ctx_problem.scale
    y = (smooth(ctx.base_residual)[idx] / scale)
    y = (y - y.mean(axis=0)).T.ravel()
    best = None
    for v in CANDIDATES[effect](ctx):
        g = smooth(v.columns)[idx] / scale[None, :, None]
        g = g - g.mean(axis=0)
        g = g.transpose(1, 0, 2).reshape(-1, g.shape[2])
        beta, *_ = np.linalg.lstsq(g, y, rcond=None)
        rss = float(np.sum((y - g @ beta) ** 2))
        if best is None or rss < best[0]:
            best = (rss, v, beta)
    _, v, beta = best
    coef = dict(zip(v.names, beta, strict=True))

    def lookup(suffix: str) -> Callable[[str], float]:
        def get(name: str) -> float:
            try:
                return float(coef[name + suffix])
            except KeyError:
                raise KeyError(f"effect {effect}: its start values read the coefficient "
                               f"{name + suffix}, which its candidate builder does not make "
                               f"(it makes {', '.join(v.names)})") from None
        return get

    if any(p.arm_field for p in spec.params):  # payload: the arm's own field
        return spec.start(lookup(""), v.shape, lambda stem: float(getattr(arm, stem)))
    s: dict[str, float] = {}
    for j in range(1, joint_count(arm) + 1):
        vals = spec.start(lookup(f"_{j}"), v.shape,
                          lambda stem, j=j: _get(arm, effects, f"{stem}_{j}"))
        s.update({f"{k}_{j}": val for k, val in vals.items()})
    return s


def _grid_starts(effect: str, n: int = 2) -> list[dict[str, float]]:
    """Several starts for effects whose plant form is not linear in a shape parameter (the
    ``grid`` of its definition, for every joint of an ``n``-joint arm)."""
    grid = BY_NAME[effect].grid
    if not grid:
        return [{}]
    return [{f"{k}_{j}": val for j in range(1, n + 1) for k, val in g.items()} for g in grid]


@dataclass
class HeldOut:
    """Weighted residuals of one model on the held-out part (decimated samples x 3n channels,
    :func:`~mrm_cosim.diagnosis.residuals.channels` of the n joints)."""

    residual: np.ndarray  # in units of the training part's noise levels, mean removed
    noise: np.ndarray  # per channel, the share of sensor noise in those units

    @property
    def per_channel(self) -> np.ndarray:
        """RMS beyond what sensor noise explains, per channel (floored at 0)."""
        var = np.mean(self.residual ** 2, axis=0)
        return np.sqrt(np.maximum(var - self.noise ** 2, 0.0))

    @property
    def error(self) -> float:
        """The held-out error of the module doc: the channels' excess variances averaged."""
        return float(np.sqrt(np.mean(self.per_channel ** 2)))

    @property
    def total(self) -> float:
        """RMS of the residuals, sensor noise included."""
        return float(np.sqrt(np.mean(self.residual ** 2)))


@dataclass
class Improvement:
    """What :func:`fit_model` found: the fitted model and its held-out error before and after.

    :meth:`to_dict` is the JSON-ready form (``mrm-cosim improve --json``); the report draws the
    held-out residuals kept here, so nothing is fitted or evaluated again.
    """

    effects: list[str]
    parameters: dict[str, float]  # fitted and fixed (start) values
    arm: ArmParams | Arm  # the improved model (an Arm carries its effects per joint)
    model_effects: Effects | None  # None with an Arm
    before: HeldOut  # the model given to fit_model, on the held-out part
    after: HeldOut  # the improved model, same samples and weights
    held_out_time: np.ndarray  # time of the held-out decimated samples (s)
    train_error_before: float
    train_error_after: float
    train_samples: int
    test_samples: int
    train_fraction: float

    @property
    def error_before(self) -> float:
        return self.before.error

    @property
    def error_after(self) -> float:
        return self.after.error

    @property
    def reduction(self) -> float:
        """Fraction of the held-out error that the added effects removed (< 0: it grew)."""
        b = self.error_before
        return 1.0 - self.error_after / b if b > 0 else 0.0

    @property
    def channels(self) -> tuple[str, ...]:
        """The residual channels of the per-channel errors (link, motor, current rows)."""
        return channels(self.before.residual.shape[1] // 3)

    def model_dict(self) -> dict:
        """The improved model as JSON: ``m_p`` and the effect fields that are not off, named
        ``<stem>_<i>`` (for an arm too, from its joints)."""
        if isinstance(self.arm, Arm):
            from mrm_cosim.arm import EFFECT_STEMS, Joint

            off = Joint()
            eff = {f"{s}_{i}": getattr(jt, s) for s in EFFECT_STEMS
                   for i, jt in enumerate(self.arm.joints, 1)
                   if getattr(jt, s) != getattr(off, s)}
            return {"arm": {"m_p": self.arm.m_p}, "effects": eff}
        ref = Effects()
        return {"arm": {"m_p": self.arm.m_p},
                "effects": {f.name: getattr(self.model_effects, f.name)
                            for f in fields(Effects)
                            if getattr(self.model_effects, f.name) != getattr(ref, f.name)}}

    def to_dict(self) -> dict:
        """JSON-ready result (the keys of :func:`improve`)."""
        chans = self.channels
        return {
            "effects": list(self.effects),
            "parameters": dict(self.parameters),
            "error_before": self.error_before,
            "error_after": self.error_after,
            "reduction": self.reduction,
            "total_before": self.before.total,
            "total_after": self.after.total,
            "per_channel_before": dict(zip(chans, self.before.per_channel.tolist(),
                                           strict=True)),
            "per_channel_after": dict(zip(chans, self.after.per_channel.tolist(),
                                          strict=True)),
            "train_error_before": self.train_error_before,
            "train_error_after": self.train_error_after,
            "split": {"train_samples": self.train_samples, "test_samples": self.test_samples,
                      "train_fraction": self.train_fraction},
            "error_definition": "held-out RMS of the equation-error residuals (link, motor, "
                                "current rows; each in units of its noise level; motor rows "
                                "filtered consistently with the acceleration estimate and with "
                                "the friction's sign unknown within SPEED_BAND of zero speed) "
                                "beyond the part that sensor noise explains",
            "model": self.model_dict(),
        }


def fit_effects(data: dict[str, np.ndarray], effects_to_add: list[str],
                arm: ArmParams | Arm | None = None, effects: Effects | None = None,
                train_fraction: float = TRAIN_FRACTION, max_nfev: int = 60) -> dict:
    """:func:`fit_model` as a dict: its :meth:`~Improvement.to_dict` and the improved model
    under ``_arm`` and ``_effects``."""
    res = fit_model(data, effects_to_add, arm, effects, train_fraction, max_nfev)
    return res.to_dict() | {"_arm": res.arm, "_effects": res.model_effects}


def fit_model(data: dict[str, np.ndarray], effects_to_add: list[str],
              arm: ArmParams | Arm | None = None, effects: Effects | None = None,
              train_fraction: float = TRAIN_FRACTION, max_nfev: int = 60) -> Improvement:
    """Fit ``effects_to_add`` on the first ``train_fraction`` of ``data``, score the rest.

    Parameters
    ----------
    data
        Measurement columns (``load_measurements``).
    effects_to_add
        Effect names (``params.EFFECT_NAMES``).
    arm, effects
        The model to improve (default: the reference arm, no effects): the 2-DOF
        ``ArmParams`` with its ``Effects``, or an N-joint :class:`~mrm_cosim.arm.Arm`
        (``effects`` None or without any effect on: the arm carries its joints' effects).
        ``data`` must have the arm's joints.
    train_fraction
        Share of the file used for the fit; the error is reported on the rest.
    max_nfev
        Residual evaluations of the final least-squares run.

    Returns
    -------
    Improvement
    """
    for e in effects_to_add:
        if e not in EFFECT_NAMES:
            raise ParameterError(f"unknown effect {e!r}; known: {', '.join(EFFECT_NAMES)}")
    arm = arm or ArmParams()
    if isinstance(arm, Arm):
        if effects is not None and effects.active():
            raise ParameterError("an Arm carries its effects per joint: give them in its "
                                 "joints, not as Effects")
        effects = None
    else:
        effects = effects or Effects()
    n_joints = joint_count(arm)
    n = len(data["time"])
    cut = int(round(n * train_fraction))
    train = _Problem(data, arm, effects, 0, cut)
    test = _Problem(data, arm, effects, cut, n, scale=train.scale)
    params: list[Param] = []
    for e in effects_to_add:
        for p in _free(BY_NAME[e], n_joints):
            if p.name not in {q.name for q in params}:
                params.append(p)
    start = {}
    for e in effects_to_add:
        start.update(_start_values(e, train, effects, arm))
    # the start values of what is not fitted (a harmonic number, say) are fixed in the model
    cur_arm, cur_eff = _set(arm, effects, {k: v for k, v in start.items()
                                           if k != "m_p" and k not in {p.name for p in params}})

    def x_of(values: dict[str, float]) -> np.ndarray:
        out = []
        for p in params:
            if p.name in values:
                v = values[p.name]
            else:
                v = _get(cur_arm, cur_eff, p.name)
            v = min(max(v, p.lo), p.hi)
            out.append(math.log(max(v, 1e-300)) if p.log else v)
        return np.array(out)

    lo = np.array([math.log(p.lo) if p.log else p.lo for p in params])
    hi = np.array([math.log(p.hi) if p.log else p.hi for p in params])

    def fun(x: np.ndarray) -> np.ndarray:
        a, e = _apply(cur_arm, cur_eff, params, x)
        return train.vector(a, e)

    best = None
    starts = [start]
    for e in effects_to_add:
        extra = _grid_starts(e, n_joints)
        if extra != [{}]:
            starts = [s | g for s in starts for g in extra]
    for s in starts:
        x0 = np.clip(x_of(s), lo + 1e-12 * (hi - lo), hi - 1e-12 * (hi - lo))
        nfev = max_nfev if len(starts) == 1 else 8
        sol = least_squares(fun, x0, bounds=(lo, hi), x_scale="jac", max_nfev=nfev,
                            diff_step=1e-4)
        if best is None or sol.cost < best.cost:
            best = sol
    if len(starts) > 1:
        best = least_squares(fun, best.x, bounds=(lo, hi), x_scale="jac", max_nfev=max_nfev,
                             diff_step=1e-4)
    new_arm, new_eff = _apply(cur_arm, cur_eff, params, best.x)
    new_arm = new_arm.validate()
    new_eff = None if new_eff is None else new_eff.validate()
    fitted = {p.name: _get(new_arm, new_eff, p.name) for p in params}
    fixed = {k: v for k, v in start.items() if k not in fitted}
    noise = test.noise / test.scale
    c = 3 * n_joints
    return Improvement(
        effects=list(effects_to_add), parameters={**fixed, **fitted}, arm=new_arm,
        model_effects=new_eff,
        before=HeldOut(test.vector(arm, effects).reshape(-1, c), noise),
        after=HeldOut(test.vector(new_arm, new_eff).reshape(-1, c), noise),
        held_out_time=test.sig.t[test.idx].copy(),
        train_error_before=train.error(arm, effects),
        train_error_after=train.error(new_arm, new_eff),
        train_samples=cut, test_samples=n - cut, train_fraction=train_fraction)


def improve(data: dict[str, np.ndarray], effects_to_add: list[str],
            arm: ArmParams | Arm | None = None, effects: Effects | None = None) -> dict:
    """Public API: :func:`fit_model`'s JSON-ready result (:meth:`Improvement.to_dict`)."""
    return fit_model(data, effects_to_add, arm, effects).to_dict()


def save_model(path: str | Path, arm: ArmParams, effects: Effects) -> Path:
    """Write a model file (TOML): the arm fields and effect fields that differ from the
    reference. ``compare``, ``diagnose``, ``improve`` (``--model``) and FMU parameters take it.
    Missing parent folders are created (as ``--json`` does); the write is atomic."""
    from mrm_cosim.paths import atomic_write

    path = Path(path)
    ref_a, ref_e = ArmParams(), Effects()
    lines = ["# mrm-cosim model: differences from the reference arm (docs/model.md)", "[arm]"]
    lines += [f"{f.name} = {getattr(arm, f.name)!r}" for f in fields(ArmParams)
              if getattr(arm, f.name) != getattr(ref_a, f.name)]
    lines += ["", "[effects]"]
    lines += [f"{f.name} = {getattr(effects, f.name)!r}" for f in fields(Effects)
              if getattr(effects, f.name) != getattr(ref_e, f.name)]
    return atomic_write(path, "\n".join(lines) + "\n")


def save_improved(path: str | Path, imp: Improvement, data: str | Path,
                  arm_file: str | Path | None = None) -> Path:
    """Write the improved model of ``imp``, fitted on the measurement file ``data``: for an
    N-joint arm the arm file ``arm_file`` with the fitted fields set in its joints
    (:func:`mrm_cosim.arm.save_arm`, marked ``# fitted``, with a header saying what the fit
    did); for the 2-DOF model a model file (:func:`save_model`). Returns ``path``."""
    if not isinstance(imp.arm, Arm):
        return save_model(path, imp.arm, imp.model_effects)
    from mrm_cosim.arm import save_arm

    src = Path(arm_file).name if arm_file is not None else "the arm"
    header = [f"{src} improved by `mrm-cosim improve --add {' --add '.join(imp.effects)}` "
              f"on {Path(data).name}:",
              f"fitted on the first {imp.train_fraction:.0%} of the file, held-out error "
              f"{imp.error_before:.3g} -> {imp.error_after:.3g} noise levels beyond sensor "
              "noise (docs/arm_file.md).",
              "The fitted fields are marked; the rest is the original arm file's."]
    return save_arm(path, imp.arm, base=arm_file, header=header, mark="fitted")


def load_model(path: str | Path) -> tuple[ArmParams, Effects]:
    """Read a model file written by :func:`save_model`.

    Raises
    ------
    ParameterError
        One line naming the file and what is wrong: unreadable or not UTF-8, not TOML, a
        section other than ``[arm]`` and ``[effects]`` or one that is not a table, an unknown
        name, a value that is not a number (strings, lists, tables and booleans are refused:
        ``true`` is no friction level), or a value outside its range.
    """
    p = str(path)
    doc = read_toml(path, "model file")
    unknown = set(doc) - {"arm", "effects"}
    if unknown:
        raise ParameterError(f"model file {p}: unknown section [{sorted(unknown)[0]}] (known: "
                             "[arm], [effects])")
    values: dict[str, dict[str, float]] = {}
    for section, names in (("arm", {f.name for f in fields(ArmParams)}),
                           ("effects", {f.name for f in fields(Effects)})):
        table = doc.get(section, {})
        if not isinstance(table, dict):
            raise ParameterError(f"model file {p}: {section} must be a table ([{section}]), "
                                 f"found {type(table).__name__} {table!r:.40}")
        values[section] = {}
        for k, v in table.items():
            if k not in names:
                what = "arm parameter" if section == "arm" else "effect parameter"
                raise ParameterError(f"model file {p}: unknown {what} {k}")
            if isinstance(v, bool) or not isinstance(v, int | float):
                shown = str(v).lower() if isinstance(v, bool) else f"{v!r:.40}"
                raise ParameterError(f"model file {p}: [{section}] {k} = {shown}: a number "
                                     f"is expected, found {type(v).__name__}")
            values[section][k] = float(v)
    try:
        return (ArmParams(**values["arm"]).validate(), Effects(**values["effects"]).validate())
    except ParameterError as exc:
        raise ParameterError(f"model file {p}: {exc}") from None
