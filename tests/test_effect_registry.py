"""Every table of the effects agrees with their one definition (``mrm_cosim/plant/effects.py``,
docs/adding_an_effect.md): the parameter classes, the arm file's joint fields, the kernel index
and the chain's layout, the plant terms and floors, ``improve``'s bounds and start values,
``synth``'s levels, the candidate builders and the alternative forms."""

from __future__ import annotations

import inspect
import math
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest

from mrm_cosim import arm as arm_mod
from mrm_cosim.diagnosis import alien, candidates, improve, synth
from mrm_cosim.params import EFFECT_NAMES, EFFECT_PARAMS, IDX, ArmParams, Effects, pack
from mrm_cosim.plant import _index as K
from mrm_cosim.plant import chain, compliance, dynamics, effects, stepper
from mrm_cosim.plant.effects import BY_NAME, EFFECT_STEMS, EFFECTS, JOINT_PARAMS

ROOT = Path(__file__).resolve().parents[1]
NAMES = [e.name for e in EFFECTS]


def test_effects_fields_are_generated_from_the_definitions():
    got = [(f.name, f.default, f.metadata["unit"], f.metadata["description"])
           for f in fields(Effects)]
    want = [(f"{p.stem}_{j}", p.default, p.unit, p.desc) for p in JOINT_PARAMS for j in (1, 2)]
    assert got == want
    for f in fields(Effects):
        p = next(q for q in JOINT_PARAMS if f"{q.stem}_{f.name[-1]}" == f.name)
        lo, hi, lo_open, hi_open = f.metadata["range"]
        assert (lo, hi, lo_open, hi_open) == (p.rng.get("lo", -math.inf), p.rng.get(
            "hi", math.inf), p.rng.get("lo_open", True), p.rng.get("hi_open", True))
    Effects().validate()  # every off state lies in its range
    assert Effects().active() == []


def test_effect_names_and_stems_are_the_definitions():
    assert list(EFFECT_NAMES) == NAMES == list(EFFECT_PARAMS)
    assert {n: EFFECT_PARAMS[n] for n in NAMES} == {e.name: e.stems for e in EFFECTS}
    arm_fields = {f.name for f in fields(ArmParams)}
    for e in EFFECTS:
        for p in e.params:
            if p.arm_field:  # payload: the arm's own field, with the arm's off state
                assert p.stem in arm_fields and getattr(ArmParams(), p.stem) == p.default


def test_arm_file_joint_fields_are_the_definitions():
    assert arm_mod.EFFECT_STEMS == EFFECT_STEMS
    jf = {f.name: f for f in fields(arm_mod.Joint)}
    for p in JOINT_PARAMS:
        f = jf[p.stem]
        assert (f.default, f.metadata["unit"], f.metadata["description"]) == (
            p.default, p.unit, p.desc)
        assert f.metadata["range"] == fields(Effects)[[g.name for g in fields(Effects)].index(
            f"{p.stem}_1")].metadata["range"]


def test_kernel_layouts_agree_with_the_definitions():
    """The friction kernel reads a module's fields from ``gamma`` on (``MODULE_HEAD``) and a
    joint's effect fields at ``e + s E_<stem>``: in the 2-DOF vector ``e = P_EFFECTS + j``,
    ``s = 2``; in the chain's ``e = o + C_EFFECTS``, ``s = 1``."""
    arm_order = [f.name for f in fields(ArmParams)]
    g = arm_order.index("gamma")
    assert tuple(arm_order[g:g + len(effects.MODULE_HEAD)]) == effects.MODULE_HEAD
    assert arm_mod.MODULE_FIELDS[:len(effects.MODULE_HEAD)] == effects.MODULE_HEAD
    assert K.P_gamma == IDX["gamma"]
    for stem, i in effects.STEM_INDEX.items():
        for j in (0, 1):
            assert K.P_EFFECTS + j + K.EFFECT_STRIDE * i == IDX[f"{stem}_{j + 1}"]
        assert chain.CHAIN_FIELDS[chain.C_EFFECTS + i] == stem
    for name, val in vars(effects).items():
        if name.startswith("E_"):
            assert val == effects.STEM_INDEX[name[2:]], name
        if name.startswith("M_") and name != "MODULE_HEAD":
            assert val == effects.MODULE_HEAD.index(name[2:]), name


def test_terms_and_floors_name_plant_kernels():
    kernels = {}
    for mod in (effects, dynamics, chain, compliance, stepper):
        kernels.update({n: getattr(mod, n) for n in dir(mod) if callable(getattr(mod, n))})
    for e in EFFECTS:
        assert e.terms, e.name
        for n in e.terms + e.floors:
            assert n in kernels, (e.name, n)


@pytest.mark.parametrize("name", [e.name for e in EFFECTS if e.kind == "friction"])
def test_friction_effects_reach_the_friction_law_and_its_floor(name):
    """A friction effect at its synthetic level changes ``friction_total``, and the peak level
    of ``friction_peak``, from which the integrator floors the friction pole, bounds the law's
    slope at zero speed at every position and time (an effect left out of ``friction_peak``
    would let the sub-steps fall short silently)."""
    m, e, s = K.P_gamma, K.P_EFFECTS, K.EFFECT_STRIDE
    eps_w = ArmParams().eps_w
    rng = np.random.default_rng(3)
    qs, ts = rng.uniform(-3, 3, 200), rng.uniform(0, 100, 200)
    for amplitude in (1.0, 3.0):
        vals, _ = synth.effect_values(name, amplitude)
        p0, p1 = pack(ArmParams()), pack(ArmParams(), Effects(**vals))
        moved = False
        for w, q, t in zip(rng.uniform(-0.2, 0.2, 50), qs, ts, strict=False):
            moved |= effects.friction_total(w, q, t, p1, m, e, s) != effects.friction_total(
                w, q, t, p0, m, e, s)
        assert moved
        level, visc = effects.friction_peak(p1, m, e, s)
        # the slope on w is level / eps_w + (b + b_delta); friction_peak's viscous part is
        # that over gamma (dynamics.friction_substeps divides by gamma once more: a viscous
        # pole too slow by gamma, 1e-3 of the reference's, kept so that its floors stay 10/5)
        bound = abs(level) / eps_w + visc * ArmParams().gamma
        dw = 1e-4 * eps_w
        for q, t in zip(qs, ts, strict=True):
            f0 = effects.friction_total(0.0, q, t, p1, m, e, s)
            for side in (-dw, dw):  # one-sided: a term may have a kink at zero speed
                slope = (effects.friction_total(side, q, t, p1, m, e, s) - f0) / side
                assert slope <= bound * (1 + 1e-3), (name, q, t, slope, bound)
    src = inspect.getsource(effects.friction_total.py_func)
    assert any(f"E_{p.stem}" in src for p in BY_NAME[name].params), name


@pytest.mark.parametrize("name", NAMES)
def test_each_effect_moves_the_plant_and_the_chain_alike(name):
    """At its synthetic level on joint 1 only, every effect changes the 2-DOF plant's
    right-hand side, and the chain of the same arm gives the same derivatives (1e-12)."""
    vals, m_p = synth.effect_values(name)
    eff = Effects(**{k: v for k, v in vals.items() if k.endswith("_1")})
    ap = ArmParams(m_p=m_p)
    x = np.zeros(10)
    x[:4] = [0.3, -0.5, 30.0 + 0.3, -50.0 - 0.2]
    x[4:8] = [0.2, -0.3, 2.5, -2.8]  # motor speeds w of 0.025 rad/s: Stribeck's range
    x[8] = 0.01 if BY_NAME[name].params[0].stem == "hyst_tau" else 0.0
    tm = np.array([0.02, -0.01])
    base, dx, dc = np.empty(10), np.empty(10), np.empty(10)
    dynamics.rhs(3.0, x, tm, pack(ArmParams(), Effects()), base, np.zeros(2))
    dynamics.rhs(3.0, x, tm, pack(ap, eff), dx, np.zeros(2))
    if name != "torque_constant":  # it scales the command before the right-hand side
        assert np.any(dx != base), name
    arm = arm_mod.Arm.from_params(ap, eff)
    xc = np.concatenate([x[0:2], x[2:4], x[4:6], x[6:8], x[8:10]])
    chain.rhs(3.0, xc, tm, chain.pack(arm), dc, np.zeros(8), np.empty(16))
    np.testing.assert_allclose(dc, dx, rtol=1e-12, atol=1e-12)


def test_fit_bounds_come_from_the_definitions():
    for e in EFFECTS:
        names = [p.name for p in improve.FREE[e.name]]
        own = [p for p in e.params if p.fit]
        assert names[:len(own) * (1 if own[0].arm_field else 2)] == [
            n for p in own for n in ([p.stem] if p.arm_field else [f"{p.stem}_1", f"{p.stem}_2"])]
        if e.refits_friction:
            assert {"fc_delta_1", "b_delta_2"} <= set(names)


def test_synthetic_levels_come_from_the_definitions():
    assert set(synth.MEDIUM) == set(NAMES)
    for e in EFFECTS:
        vals, m_p = synth.effect_values(e.name, 0.5)
        want = {}
        for p in e.params:
            if p.level is None:
                continue
            v = p.level.value * (0.5 if p.level.scales else 1.0)
            v = max(1.0 + v if p.level.relative else v, p.level.lo)
            if p.arm_field:
                assert m_p == v
            else:
                want |= {f"{p.stem}_1": v, f"{p.stem}_2": v}
        assert vals == want
        Effects(**vals).validate()
        assert Effects(**vals).active() == ([] if e.name == "payload" else [e.name])


def test_candidates_and_alternative_forms_cover_every_effect():
    assert list(candidates.CANDIDATES) == NAMES
    assert {f.effect for f in alien.FORMS} - {"none"} == set(NAMES)


@pytest.fixture(scope="module")
def context():
    from mrm_cosim.diagnosis.residuals import estimate_signals

    data = synth.synthesize(None, seed=4, duration=1.5)
    return candidates.make_context(estimate_signals(data), ArmParams(), Effects())


@pytest.mark.parametrize("name", NAMES)
def test_start_values_read_coefficients_their_candidate_makes(name, context):
    """No silent "no start values": an effect has a start or a grid of starts, and its start
    reads only coefficients (and shape parameters) that its candidate's variants have, and gives
    only its own or the friction-level parameters, within the fit bounds' parameters."""
    e = BY_NAME[name]
    assert e.start is not None or e.grid
    fitted = {p.name.rsplit("_", 1)[0] if not p.name == "m_p" else "m_p"
              for p in improve.FREE[name]}
    for g in e.grid:
        assert set(g) <= set(e.stems)
    if e.start is None:
        return
    variants = candidates.CANDIDATES[name](context)
    assert variants
    for v in variants:
        suffix = "" if any(p.arm_field for p in e.params) else "_1"
        got = e.start(lambda n, v=v, suffix=suffix: float(dict.fromkeys(v.names, 0.5)[n + suffix]),
                      v.shape, lambda stem: 1.0)
        assert set(got) <= set(e.stems), (name, got)
        assert set(got) & fitted, name
        assert all(math.isfinite(x) for x in got.values())


def test_the_vocabulary_documents_every_effect():
    """docs/measurements.md section 4 is the one table of the vocabulary: a row per effect
    naming its parameters; the module docstring of plant/effects.py defines each."""
    doc = (ROOT / "docs" / "measurements.md").read_text()
    rows = {line.split("|")[1].strip().strip("`"): line for line in doc.splitlines()
            if line.startswith("| `")}
    assert set(NAMES) | {"none"} <= set(rows)
    for e in EFFECTS:
        for stem in e.stems:
            assert f"`{stem}`" in rows[e.name].split("|")[5], (e.name, stem)
        assert f"\n{e.name} -- " in effects.__doc__, e.name
    model = (ROOT / "docs" / "model.md").read_text()
    assert not any(f"| `{n}` |" in model for n in NAMES)  # no second table
