"""Measurements and diagnosis for an N-joint arm of an arm file (issue 13 part 4).

The 3-joint round trip runs the tools as a user does (``synth --arm``, ``compare --arm``,
``diagnose --arm``) on a short file; the 2-DOF path is checked to be unchanged by comparing its
residuals with the chain's for the reference arm. Rates (right effect first, ``none`` on nominal
data) are benchmarks/diagnosis_table.py's ``--arm``, not unit tests.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from mrm_cosim.arm import Arm, load_arm
from mrm_cosim.cli import main
from mrm_cosim.diagnosis.residuals import channels, estimate_signals, noise_level, residuals
from mrm_cosim.diagnosis.synth import effect_values, synthesize, trajectory
from mrm_cosim.params import ArmParams, Effects

ARM3 = Path(__file__).parents[1] / "mrm_cosim" / "data" / "arms" / "example_3joint.toml"


def test_the_first_two_joints_of_an_n_joint_excitation_are_the_2dof_one():
    t = np.arange(3000) * 1e-3
    np.testing.assert_array_equal(trajectory(t, 5, 3)[:, :2], trajectory(t, 5))
    fields, _ = effect_values("cogging", 1.0, 3)
    assert {k for k in fields if k.startswith("cog_A")} == {"cog_A_1", "cog_A_2", "cog_A_3"}


def test_synthetic_levels_scale_with_each_joints_module():
    """``synth --arm`` hides an effect at the same size relative to each joint's module: the
    registry's ``Level.per`` fields, over the reference module's (hysteresis with the link-side
    torque capacity ``gamma tau_max``, its Dahl slope with ``k_f0``, friction with ``f_c``,
    cogging with ``tau_max``); angles, speeds and factors are the same on every module. The
    reference module gets exactly the reference level, so the 2-DOF files are unchanged."""
    from mrm_cosim.arm import MODULE_FIELDS
    from mrm_cosim.plant.effects import EFFECTS

    arm, ref = load_arm(ARM3), ArmParams()
    wrist, csf11 = arm.joints[2], arm.joints[1]
    assert wrist.gamma * wrist.tau_max < 0.5 * ref.gamma * ref.tau_max  # a small module
    for e in EFFECTS:
        scaled, _ = effect_values(e.name, 2.0, 3, list(arm.joints))
        plain, m_p = effect_values(e.name, 2.0, 3)
        assert effect_values(e.name, 2.0, 2, [ref, ref]) == effect_values(e.name, 2.0)
        for p in e.params:
            if p.level is None or p.arm_field:
                continue
            assert set(p.level.per) <= set(MODULE_FIELDS), (e.name, p.stem)
            assert scaled[f"{p.stem}_2"] == plain[f"{p.stem}_2"]  # csf11 is the reference's
            ratio = np.prod([getattr(wrist, f) / getattr(ref, f) for f in p.level.per])
            want = plain[f"{p.stem}_3"] * ratio if p.level.per else plain[f"{p.stem}_3"]
            assert scaled[f"{p.stem}_3"] == pytest.approx(want, rel=1e-12), (e.name, p.stem)
    assert csf11.f_c == ref.f_c and wrist.f_c < ref.f_c
    hyst = effect_values("hysteresis", 1.0, 3, list(arm.joints))[0]
    assert hyst["hyst_tau_3"] == pytest.approx(0.25 * 50 * 0.05 / (100 * 0.12), rel=1e-12)
    assert hyst["hyst_k_3"] == pytest.approx(3000.0 * 600.0 / 2500.0, rel=1e-12)
    with pytest.raises(ValueError, match="2 modules for 3 joints"):
        effect_values("stribeck", 1.0, 3, [ref, ref])


def test_the_speed_band_is_one_band_on_every_motor_shaft():
    """The reversal band of the motor rows (``residuals.SPEED_BAND``, rad/s of ``w`` on a module
    of the reference ratio) is the same band on each motor shaft: a joint of half the ratio
    takes the sign of ``w`` as unknown up to twice the ``w``."""
    from mrm_cosim.diagnosis.residuals import SPEED_BAND, _friction_band_chain
    from mrm_cosim.plant import chain

    arm = Arm.from_params(ArmParams()).with_joint(1, gamma=50.0)
    p = chain.pack(arm)
    n = arm.n
    x = np.zeros((1, 5 * n))
    w = 1.5 * SPEED_BAND  # outside joint 1's band, inside joint 2's
    x[0, 3 * n + 0] = w * 100.0
    x[0, 3 * n + 1] = w * 50.0
    lo, hi, f0 = _friction_band_chain(x, np.zeros(1), p, SPEED_BAND, 5)
    assert lo[0, 0] == hi[0, 0] == f0[0, 0]  # joint 1: the sign is resolved
    assert lo[0, 1] < f0[0, 1] and hi[0, 1] >= f0[0, 1]  # joint 2: within its band
    assert lo[0, 1] < 0 < hi[0, 1]


@pytest.fixture(scope="module")
def data_2dof():
    return synthesize(["hysteresis", "cogging"], seed=2, duration=1.5)


def test_chain_residuals_equal_the_2dof_ones_for_the_reference_arm(data_2dof):
    """The N-joint residual (chain kernels, the chain's A(q)) of the reference arm equals the
    2-DOF one to 1e-9 of each channel's range, with effects on (hysteresis states, cogging,
    Stribeck, payload, inertia), and so does the noise level derived from the sensors."""
    sig = estimate_signals(data_2dof)
    f = {**effect_values("hysteresis")[0], **effect_values("stribeck")[0],
         **effect_values("inertia")[0], **effect_values("cogging")[0]}
    arm, eff = ArmParams(m_p=0.2), Effects(**f)
    for band in (0.0, 0.001):
        r2 = residuals(sig, arm, eff, speed_band=band)
        rc = residuals(sig, Arm.from_params(arm, eff), speed_band=band)
        assert rc.shape == r2.shape == (len(sig.t), 6)
        np.testing.assert_allclose(rc, r2, rtol=0, atol=1e-9 * float(np.abs(r2).max()))
    np.testing.assert_allclose(noise_level(data_2dof, Arm.from_params(ArmParams())),
                               noise_level(data_2dof, ArmParams()), rtol=1e-9)


def test_an_arm_carries_its_own_effects(data_2dof):
    sig = estimate_signals(data_2dof)
    with pytest.raises(ValueError, match="an Arm carries its effects per joint"):
        residuals(sig, Arm.from_params(), Effects(cog_A_1=0.001))
    with pytest.raises(ValueError, match="the data have 2 joints, the arm 3"):
        residuals(sig, load_arm(ARM3))


def test_three_joint_round_trip(tmp_path, capsys):
    """synth -> compare -> diagnose with --arm on a 3 s file of a 3-joint arm with cogging on
    every joint: 9 channels, the periodicity flagged at the cogging's harmonic and cogging
    named first."""
    f = tmp_path / "arm3.csv"
    assert main(["synth", "--arm", str(ARM3), "--effect", "cogging", "--duration", "3",
                 "--seed", "1", "-o", str(f)]) == 0
    header = f.read_text().splitlines()[0].split(",")
    assert header[:4] == ["time", "q_ref_1", "q_ref_2", "q_ref_3"] and "q_meas_3" in header
    cj = tmp_path / "c.json"
    assert main(["compare", str(f), "--arm", str(ARM3), "--json", str(cj)]) == 0
    comp = json.loads(cj.read_text())  # the result of compare, with its verdict
    assert comp["equation_error"]["channels"] == list(channels(3))
    assert len(comp["equation_error"]["noise_kappa"]) == 9
    assert set(comp["regimes"]) == {"joint_1", "joint_2", "joint_3"}
    periodic = [g for g in comp["flagged"] if g["regime"] == "motor_angle_periodicity"]
    assert periodic and all(g["harmonic"] == 6 for g in periodic), comp["flagged"]
    dj = tmp_path / "d.json"
    assert main(["diagnose", str(f), "--arm", str(ARM3), "--json", str(dj),
                 "--report", str(tmp_path / "rep")]) == 0
    assert "cogging" in (tmp_path / "rep" / "index.html").read_text()
    out = capsys.readouterr().out
    assert "missing: cogging" in out and "improve --arm ARM.toml --add cogging" in out, out
    diag = json.loads(dj.read_text())
    assert diag["missing_effects"][0] == "cogging", diag["missing_effects"]
    assert len(diag["fit"]["residual_scale"]) == 9


def _refused(capsys, args, pattern):
    rc = main([str(a) for a in args])
    err = [x for x in capsys.readouterr().err.splitlines() if x.strip()]
    assert rc == 2 and len(err) == 1, err
    assert re.search(pattern, err[0]), err[0]


def test_the_tools_check_the_file_against_the_arm(tmp_path, capsys):
    f = tmp_path / "arm3.csv"
    assert main(["synth", "--arm", str(ARM3), "--duration", "1", "-o", str(f)]) == 0
    capsys.readouterr()
    _refused(capsys, ["diagnose", f], r"arm3\.csv: line 1 \(header\): column 'q_ref_3' is for "
                                      r"joint 3, but the arm has 2 joints")
    _refused(capsys, ["replay", f, "--out", tmp_path / "r"],
             r"column 'q_ref_3' is for joint 3, but the arm has 2 joints")
    _refused(capsys, ["compare", f, "--arm", ARM3, "--model", ARM3],
             r"--arm and --model both give the model")
    _refused(capsys, ["synth", "--arm", tmp_path / "none.toml", "-o", tmp_path / "x.csv"],
             r"none\.toml")
    _refused(capsys, ["diagnose", f, "--arm", ARM3],
             r"arm3\.csv: 1 s of data .*the diagnosis needs at least 2 s")


def test_an_arm_whose_model_diverges_is_one_line(tmp_path, capsys):
    # hostile6: a valid but absurd module (I_m 1e-12, gamma 1, tau_max 1e6) diverges at once;
    # synth --arm and replay --arm printed a DivergenceError traceback (rc 1)
    absurd = tmp_path / "absurd.toml"
    absurd.write_text(ARM3.read_text().replace("[[joint]]", "[[joint]]\nI_m = 1e-12\ngamma = 1\n"
                                               "tau_max = 1e6").replace("module = ", "#"))
    f = tmp_path / "arm3.csv"
    assert main(["synth", "--arm", str(ARM3), "--duration", "1", "-o", str(f)]) == 0
    capsys.readouterr()
    _refused(capsys, ["synth", "--arm", absurd, "--duration", "1", "-o", tmp_path / "x.csv"],
             r"^mrm-cosim: error: the model of arm file .*absurd\.toml: plant state diverged")
    _refused(capsys, ["replay", f, "--arm", absurd, "--out", tmp_path / "r"],
             r"absurd\.toml, driven by the tau_cmd of .*arm3\.csv: plant state diverged")
    assert not (tmp_path / "x.csv").exists() and not (tmp_path / "r").exists()


def test_an_output_onto_the_arm_file_is_refused(tmp_path, capsys):
    # hostile6: synth -o, replay --out, compare/diagnose --json and --report did not count the
    # --arm file as an input and overwrote it
    f = tmp_path / "arm3.csv"
    assert main(["synth", "--arm", str(ARM3), "--duration", "1", "-o", str(f)]) == 0
    capsys.readouterr()
    text = ARM3.read_text()
    cases = [
        ("arm.csv", ["synth", "--arm", "{a}", "--duration", "1", "-o", "{a}"], "-o"),
        ("r/results.csv", ["replay", f, "--arm", "{a}", "--out", tmp_path / "r"], "--out"),
        ("a.toml", ["compare", f, "--arm", "{a}", "--json", "{a}"], "--json"),
        ("rep/index.html", ["diagnose", f, "--arm", "{a}", "--report", tmp_path / "rep"],
         "--report"),
        ("rep/findings.json", ["compare", f, "--arm", "{a}", "--report", tmp_path / "rep"],
         "--report"),
    ]
    for name, args, opt in cases:
        a = tmp_path / name
        a.parent.mkdir(exist_ok=True)
        a.write_text(text)
        _refused(capsys, [str(a) if x == "{a}" else x for x in args],
                 rf"^mrm-cosim: error: {opt} .*: is the input file .*; refusing to overwrite it")
        assert a.read_text() == text
        a.unlink()


@pytest.mark.parametrize("n", [1, 3])
def test_every_candidate_covers_every_joint(n, tmp_path):
    # hostile6: the Stribeck candidate was for joints 1-2 only: diagnose --arm of a 1-joint arm
    # was an IndexError traceback, and a 3-joint arm's joint 3 had no Stribeck candidate
    from mrm_cosim.diagnosis import candidates

    if n == 3:
        arm = load_arm(ARM3)
    else:
        f = tmp_path / "one.toml"
        f.write_text("[[joint]]\n[[link]]\nm = 0.5\nl = 0.1\nlc = 0.05\nI = 0.001\n")
        arm = load_arm(f)
    data = synthesize(None, seed=1, duration=1.0, arm=arm)
    ctx = candidates.make_context(estimate_signals(data), arm, None)
    v = candidates.CANDIDATES["stribeck"](ctx)[0]
    assert v.names == [f"strib_f_{j}" for j in range(1, n + 1)]


@pytest.mark.parametrize("h_s, duration, pattern", [
    ("1e-7", "2", r"h_s = 1e-07 s is under 1e-06 s, the shortest sample period"),
    ("3", "2", r"--duration 2 s is shorter than one sample of the arm's h_s = 3 s"),
    ("1e-6", "10", r"--duration 10 s at the arm's h_s = 1e-06 s is 1e\+07 samples; at most"),
])
def test_synth_refuses_an_arm_sample_period_it_cannot_write(h_s, duration, pattern, tmp_path,
                                                             capsys):
    # hostile6: h_s = 1e-7 ran 2e7 samples (minutes, then a file the reader refuses);
    # h_s = 1000 wrote a 1-row file no tool reads
    arm = tmp_path / "a.toml"
    arm.write_text(f"h_s = {h_s}\n[[joint]]\n[[link]]\nm = 0.5\nl = 0.1\nlc = 0.05\nI = 0.001\n")
    _refused(capsys, ["synth", "--arm", arm, "--duration", duration, "-o", tmp_path / "x.csv"],
             pattern)
    assert not (tmp_path / "x.csv").exists()
