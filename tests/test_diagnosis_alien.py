"""Alternative-form effects (``mrm_cosim.diagnosis.alien``): the integrator agrees with the
plant when no effect is added, and each form changes the data. Short files; the robustness
table is ``benchmarks/diagnosis_alien.py``."""

import numpy as np
import pytest

from mrm_cosim.diagnosis.alien import FORMS, form, synthesize_alien
from mrm_cosim.diagnosis.synth import synthesize
from mrm_cosim.params import EFFECT_NAMES

DUR = 3.0


@pytest.fixture(scope="module")
def alien_none():
    return synthesize_alien("none", seed=3, duration=DUR)


def test_alien_integrator_without_effect_is_the_plant(alien_none):
    """Equal up to the integrator (10 sub-steps everywhere; the plant takes 4 away from zero
    speed), which the quantized feedback carries on: well within one encoder count."""
    ref = synthesize(None, seed=3, duration=DUR)
    d_m = 2 * np.pi / 16384
    for k in ("theta_1", "theta_2"):
        assert np.abs(alien_none[k] - ref[k]).max() < 2 * d_m
    for k in ("q_1", "q_2"):
        assert np.abs(alien_none[k] - ref[k]).max() < 0.25 * 2 * np.pi / 131072


def test_every_form_names_a_class_of_the_vocabulary():
    assert {f.effect for f in FORMS} - {"none"} == set(EFFECT_NAMES)
    with pytest.raises(ValueError, match="unknown alien form"):
        form("dahl")


@pytest.mark.parametrize("name", ["bouc_wen", "maxwell_slip", "hard_deadzone", "strib_exp1",
                                  "cog_7_14", "drift_linear", "kt_saturating",
                                  "current_sensor_scale", "payload_offset"])
def test_each_form_changes_the_data(alien_none, name):
    d = synthesize_alien(name, seed=3, duration=DUR)
    col = "current_1" if name == "current_sensor_scale" else "theta_1"
    assert np.abs(d[col] - alien_none[col]).max() > 1e-3
    assert np.all(np.isfinite(d["theta_1"]))


@pytest.mark.parametrize("name", ["cog_7_14", "ke_n5", "maxwell_slip"])
def test_forms_off_the_plants_own_are_recognized_by_class(name):
    """A harmonic the plant's forms do not use (7 and 14, 5 per revolution), and a multi-element
    slip hysteresis that the Dahl basis explains only in part (so other classes take some of
    it too): the class is still ranked first."""
    from mrm_cosim.diagnosis.diagnose import diagnose

    d = synthesize_alien(name, seed=0, duration=30.0)
    assert diagnose(d)["missing_effects"][0] == form(name).effect
