"""Diagnosis: synthetic data, ranking of missing effects, fitting them, the CLI around it.

Short files (30 s) keep this in CI; benchmarks/diagnosis_table.py runs the full table.
"""

import json
import subprocess
import sys

import numpy as np
import pytest

from mrm_cosim.diagnosis.diagnose import diagnose
from mrm_cosim.diagnosis.improve import fit_effects, improve, load_model, save_model
from mrm_cosim.diagnosis.residuals import estimate_signals, noise_level, residuals
from mrm_cosim.diagnosis.synth import effect_values, synthesize, write_measurements
from mrm_cosim.params import EFFECT_NAMES, ArmParams, Effects, ParameterError

pytestmark = pytest.mark.slow

DUR = 30.0


@pytest.fixture(scope="module")
def nominal():
    return synthesize(None, seed=4, duration=DUR)


def test_synth_is_seeded_and_exercises_the_arm(nominal):
    again = synthesize(None, seed=4, duration=DUR)
    for k in ("current_1", "theta_meas_2", "q_meas_1", "tau_cmd_2"):
        np.testing.assert_array_equal(nominal[k], again[k])
    other = synthesize(None, seed=5, duration=DUR)
    assert not np.array_equal(nominal["current_1"], other["current_1"])
    for j in (1, 2):
        w = np.diff(nominal[f"theta_{j}"]) / 1e-3 / 100
        assert np.sum(np.diff(np.sign(w)) != 0) >= 6  # velocity reversals
        assert np.ptp(nominal[f"theta_{j}"]) / (2 * np.pi) > 5  # several motor revolutions
        assert np.ptp(nominal[f"q_{j}"]) > 0.6  # a range of positions
        assert np.ptp(nominal[f"tau_f_{j}"]) > 1.0  # a range of torques


def test_every_effect_has_a_synthetic_level():
    for e in EFFECT_NAMES:
        fields, m_p = effect_values(e, 1.0)
        assert fields or m_p > 0, e
        Effects(**fields).validate()
    with pytest.raises(ValueError, match="unknown effect 'friction'"):
        effect_values("friction")


def test_true_model_leaves_only_noise():
    """The motor-row residual of the model that made the data is less than a fifth of the
    reference model's (the rest is sensor noise)."""
    eff_fields, _ = effect_values("coulomb_viscous", 1.0)
    d = synthesize(["coulomb_viscous"], seed=4, duration=DUR)
    sig = estimate_signals(d)
    wrong = residuals(sig, ArmParams())[100:-100]
    right = residuals(sig, ArmParams(), Effects(**eff_fields))[100:-100]
    assert np.std(right[:, 2]) < 0.2 * np.std(wrong[:, 2])


def test_nominal_data_says_none(nominal):
    assert diagnose(nominal)["missing_effects"] == ["none"]


@pytest.mark.parametrize("effect", ["payload", "cogging", "friction_drift"])
def test_hidden_effect_is_ranked_first(effect):
    d = synthesize([effect], seed=7, duration=DUR)
    res = diagnose(d)
    assert res["missing_effects"][0] == effect
    names = [c["effect"] for c in res["candidates"]]
    assert set(names) == set(EFFECT_NAMES)
    for c in res["candidates"]:
        assert {"effect", "score", "explained_fraction", "parameters"} <= set(c)


def test_two_effects_are_both_named():
    d = synthesize(["payload", "stribeck"], seed=5, duration=DUR)
    assert set(diagnose(d)["missing_effects"][:2]) == {"payload", "stribeck"}


def test_improve_right_effect_cuts_held_out_error_wrong_one_does_not():
    d = synthesize(["payload"], seed=8, duration=DUR)
    right = improve(d, ["payload"])
    wrong = improve(d, ["cogging"])
    assert right["reduction"] >= 0.7
    assert right["parameters"]["m_p"] == pytest.approx(effect_values("payload")[1], rel=0.05)
    assert wrong["reduction"] < 0.1
    for k in ("effects", "parameters", "error_before", "error_after", "reduction"):
        assert k in right
    assert right["reduction"] == pytest.approx(1 - right["error_after"] / right["error_before"])


def test_saved_model_round_trips_and_explains_the_data(tmp_path):
    d = synthesize(["coulomb_viscous"], seed=9, duration=DUR)
    res = fit_effects(d, ["coulomb_viscous"])
    path = save_model(tmp_path / "m.toml", res["_arm"], res["_effects"])
    arm, eff = load_model(path)
    assert eff == res["_effects"] and arm == res["_arm"]
    assert diagnose(d, arm, eff)["missing_effects"] == ["none"]


def test_bad_model_files_are_refused(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[effects]\nhyst_tau_3 = 1.0\n")
    with pytest.raises(ParameterError, match="unknown effect parameter hyst_tau_3"):
        load_model(p)
    p.write_text("[effects]\ndrift_a_1 = -3.0\n")
    with pytest.raises(ParameterError, match="drift_a_1"):
        load_model(p)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "mrm_cosim.cli", *args], capture_output=True,
                          text=True, timeout=300)


def test_cli_synth_diagnose_improve(tmp_path):
    data = tmp_path / "d.csv.gz"
    r = _cli("synth", "--effect", "torque_constant", "--seed", "2", "--duration", "20",
             "-o", str(data))
    assert r.returncode == 0, r.stderr
    r = _cli("diagnose", str(data), "--json", str(tmp_path / "d.json"))
    assert r.returncode == 0, r.stderr
    res = json.loads((tmp_path / "d.json").read_text())
    assert res["missing_effects"][0] == "torque_constant"
    r = _cli("improve", str(data), "--add", "torque_constant", "--json", str(tmp_path / "i.json"),
             "--save-model", str(tmp_path / "m.toml"))
    assert r.returncode == 0, r.stderr
    imp = json.loads((tmp_path / "i.json").read_text())
    assert imp["reduction"] > 0.7
    arm, eff = load_model(tmp_path / "m.toml")
    true_kt = effect_values("torque_constant")[0]["kt_scale_1"]  # synth's default amplitude
    assert eff.kt_scale_1 == pytest.approx(true_kt, abs=0.02)


@pytest.mark.parametrize("args,match", [
    (["synth", "--effect", "friction", "-o", "x.csv"], "unknown effect 'friction'"),
    (["synth", "--amplitude", "-1", "-o", "x.csv"], "--amplitude"),
    (["improve", "MISSING.csv", "--add", "payload"], "MISSING.csv"),
    (["improve", "DATA", "--add", "gearbox"], "--add gearbox"),
])
def test_cli_refuses_bad_input_in_one_line(tmp_path, nominal, args, match):
    data = write_measurements(tmp_path / "n.csv", nominal)
    args = [str(data) if a == "DATA" else a for a in args]
    r = _cli(*args)
    assert r.returncode == 2
    assert match in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x.csv").exists()


def test_residuals_at_samples_equal_the_full_residuals(nominal):
    sig = estimate_signals(nominal)
    idx = np.arange(60, len(sig.t) - 60, 10)
    for band in (0.0, 1e-3):
        full = residuals(sig, ArmParams(), speed_band=band)[idx]
        part = residuals(sig, ArmParams(), speed_band=band, at=idx)
        np.testing.assert_allclose(part, full, rtol=1e-9, atol=1e-12 * np.abs(full).max())


def test_speed_band_leaves_the_true_stribeck_model_only_noise():
    """With unquantized encoders the true model's banded motor rows are a small fraction of the
    sensor noise (the plain equation error leaves reversal artefacts above it)."""
    d = synthesize(["stribeck"], seed=1, duration=DUR)
    exact = dict(d)
    for i in (1, 2):
        exact[f"theta_meas_{i}"], exact[f"q_meas_{i}"] = d[f"theta_{i}"], d[f"q_{i}"]
    sig = estimate_signals(exact)
    idx = np.arange(2000, len(sig.t) - 60, 10)  # after the 1 s ramp from rest
    arm, true = ArmParams(), Effects(**effect_values("stribeck")[0])
    noise = noise_level(d, arm, true, idx, realizations=2, speed_band=1e-3)[2:4]
    plain = residuals(sig, arm, true)[idx, 2:4].std(axis=0) / noise
    banded = residuals(sig, arm, true, speed_band=1e-3, at=idx)[:, 2:4].std(axis=0) / noise
    nominal = residuals(sig, arm, Effects(), speed_band=1e-3, at=idx)[:, 2:4].std(axis=0) / noise
    assert np.all(plain > 1.0) and plain.max() > 3.0, plain  # measured 1.2, 4.7
    assert np.all(banded < 0.25), banded  # measured 0.15, 0.15
    assert np.all(nominal > 1.0), nominal  # the missing Stribeck excess still shows: 1.2, 3.2


def test_noise_level_with_several_offsets_is_stable(nominal):
    """One quantization offset gives a rough noise level (it sets the error pattern of a slow
    signal); the average over eight is stable against the draw."""
    idx = np.arange(60, len(nominal["time"]) - 60, 10)
    arm = ArmParams()
    one = noise_level(nominal, arm, None, idx)
    np.testing.assert_array_equal(one, noise_level(nominal, arm, None, idx, realizations=1))
    singles = np.array([noise_level(nominal, arm, None, idx, seed=s)[:2] for s in range(4)])
    a = noise_level(nominal, arm, None, idx, realizations=8)[:2]
    b = noise_level(nominal, arm, None, idx, seed=100, realizations=8)[:2]
    spread_8 = np.abs(a**2 / b**2 - 1)
    spread_1 = singles.max(axis=0) ** 2 / singles.min(axis=0) ** 2 - 1
    # measured: eight 0.24, 0.002; single offsets up to 8.9, 2.3
    assert np.all(spread_8 < 0.4) and np.all(spread_8 < 0.25 * spread_1), (spread_8, spread_1)


def test_improve_stribeck_right_effect_cuts_the_error_wrong_one_does_not():
    """Stribeck acts near reversals, where the plain equation error held reversal artefacts
    even for the true model (it gave 0.47-0.58 at best on 60 s files).

    The first three seeds, as they come: on 30 s files the reduction varies with the draw of
    the trajectory (measured 0.69, 0.79, 0.89); the 70 % target is the mean here, and for
    every 60 s file in ``benchmarks/diagnosis_table.py``."""
    reductions = []
    for seed in (1, 2, 3):
        d = synthesize(["stribeck"], seed=seed, duration=DUR)
        reductions.append(improve(d, ["stribeck"])["reduction"])
    assert min(reductions) >= 0.6 and np.mean(reductions) >= 0.7, reductions
    assert improve(d, ["payload"])["reduction"] < 0.1
