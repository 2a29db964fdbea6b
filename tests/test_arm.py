"""The arm file (mrm_cosim/arm.py, docs/arm_file.md): loading, refusals, the reference arm."""

from __future__ import annotations

import textwrap
from dataclasses import fields

import pytest

from mrm_cosim.arm import (
    EFFECT_STEMS,
    JOINT_FIELDS,
    MODULE_FIELDS,
    Arm,
    Joint,
    Link,
    default_arm_path,
    load_arm,
)
from mrm_cosim.params import ArmParams, Effects, ParameterError, load_reference

MINIMAL = """
g = 9.81
h_s = 0.001
[[joint]]
gamma = 100.0
[[link]]
m = 1.2
l = 0.30
lc = 0.15
I = 0.009
m_a = 0.6
[payload]
m = 0.0
"""

THREE_JOINTS = """
[module.big]
gamma = 100.0
[module.wrist]
gamma = 50.0
I_m = 1.0e-6
k_f0 = 800.0
tau_max = 0.04
[[joint]]
module = "big"
[[joint]]
module = "big"
hyst_tau = 0.02
[[joint]]
module = "wrist"
f_c = 0.002
[[link]]
m = 1.2
l = 0.3
lc = 0.15
I = 0.009
m_a = 0.6
[[link]]
m = 0.8
l = 0.25
lc = 0.12
I = 0.004
m_a = 0.3
[[link]]
m = 0.3
l = 0.1
lc = 0.05
I = 0.0003
"""


def _write(tmp_path, text, name="arm.toml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def test_the_minimal_form_of_the_issue_is_accepted_with_the_reference_module(tmp_path):
    arm = load_arm(_write(tmp_path, MINIMAL))
    assert arm.n == 1 and len(arm.links) == 1
    ref = ArmParams()
    for n in MODULE_FIELDS:
        assert getattr(arm.joints[0], n) == getattr(ref, n), n
    assert arm.links[0] == Link(m=1.2, l=0.3, lc=0.15, I=0.009, m_a=0.6)
    assert arm.m_p == 0.0 and arm.g == 9.81 and arm.h_s == 0.001


def test_named_modules_are_shared_and_a_joint_overrides_its_module(tmp_path):
    arm = load_arm(_write(tmp_path, THREE_JOINTS))
    j1, j2, j3 = arm.joints
    assert j1.gamma == j2.gamma == 100.0 and j3.gamma == 50.0
    assert j3.I_m == 1e-6 and j3.k_f0 == 800.0 and j3.f_c == 0.002
    assert j3.c_f == ArmParams().c_f  # not given by the module: the reference module's
    assert j2.hyst_tau == 0.02 and j1.hyst_tau == 0.0
    assert arm.links[2].m_a == 0.0  # not given: no actuator


def test_the_shipped_reference_arm_equals_armparams_and_the_reference_toml():
    arm = load_arm()
    assert default_arm_path().name == "reference_2dof.toml"
    assert arm == Arm.from_params(ArmParams())
    assert arm.to_params() == (ArmParams(), Effects())
    assert arm.to_params()[0] == load_reference()


def test_conversion_both_ways_keeps_per_joint_effects():
    a = ArmParams(m_p=0.3, gamma=80.0)
    e = Effects(hyst_tau_1=0.1, cog_A_2=0.003, kt_scale_2=1.1)
    arm = Arm.from_params(a, e)
    assert arm.joints[0].hyst_tau == 0.1 and arm.joints[1].hyst_tau == 0.0
    assert arm.joints[1].cog_A == 0.003 and arm.joints[1].kt_scale == 1.1
    assert arm.to_params() == (a, e)


def test_an_arm_that_is_not_the_reference_layout_is_not_converted(tmp_path):
    arm = load_arm(_write(tmp_path, THREE_JOINTS))
    with pytest.raises(ParameterError, match="3 joints, not 2"):
        arm.to_params()
    two = Arm.from_params().with_joint(1, gamma=50.0)
    with pytest.raises(ParameterError, match=r"different modules \(gamma\)"):
        two.to_params()


def test_ranges_are_those_of_armparams_and_effects():
    """Derived, not copied: every field carries the metadata of its source field."""
    src = {f.name: f for f in fields(ArmParams)}
    eff = {f.name: f for f in fields(Effects)}
    jf = {f.name: f for f in fields(Joint)}
    assert tuple(jf) == JOINT_FIELDS
    for n in MODULE_FIELDS:
        assert jf[n].metadata["range"] == src[n].metadata["range"], n
        assert jf[n].default == src[n].default
    for s in EFFECT_STEMS:
        assert jf[s].metadata["range"] == eff[f"{s}_1"].metadata["range"] == \
            eff[f"{s}_2"].metadata["range"], s
        assert jf[s].default == eff[f"{s}_1"].default
    lf = {f.name: f for f in fields(Link)}
    for n, s in (("m", "m1"), ("l", "l1"), ("lc", "lc1"), ("I", "I1"), ("m_a", "m_a2")):
        assert lf[n].metadata["range"] == src[s].metadata["range"], n


def test_a_bad_file_is_refused_with_every_problem_at_once(tmp_path):
    bad = """
    g = 9.81
    colour = "red"
    [[joint]]
    gamma = 0.5
    k_f0 = nan
    f_c = true
    eps_w = "small"
    wobble = 1.0
    [[joint]]
    module = "nosuch"
    [[link]]
    m = 1.0
    l = 0.3
    lc = 0.15
    """
    path = _write(tmp_path, bad, "bad_arm.toml")
    with pytest.raises(ParameterError) as exc:
        load_arm(path)
    msg = str(exc.value)
    assert "\n" not in msg
    for expected in (
        "bad_arm.toml",
        "unknown key 'colour'",
        "[[joint]] 1: gamma = 0.5 is outside its allowed range",
        "[[joint]] 1: k_f0 = nan is not a number",
        "[[joint]] 1: f_c = True is a boolean, not a number",
        "[[joint]] 1: eps_w = 'small' is not a number",
        "[[joint]] 1: unknown key 'wobble'",
        "[[joint]] 2: module = 'nosuch' is not a [module.NAME] table",
        "[[link]] 1: missing I",
        "2 [[joint]] tables but 1 [[link]] tables",
    ):
        assert expected in msg, (expected, msg)
    assert msg.startswith(f"arm file {path}: 9 problems")


def test_joint_counts_outside_one_to_seven_are_refused(tmp_path):
    link = "[[link]]\nm = 0.5\nl = 0.1\nlc = 0.05\nI = 0.001\n"
    with pytest.raises(ParameterError, match="no \\[\\[joint\\]\\] table"):
        load_arm(_write(tmp_path, "g = 9.81\n"))
    eight = "[[joint]]\n" * 8 + link * 8
    with pytest.raises(ParameterError, match="8 joints: an arm has 1 to 7"):
        load_arm(_write(tmp_path, eight))
    seven = "[[joint]]\n" * 7 + link * 7
    assert load_arm(_write(tmp_path, seven)).n == 7


def test_out_of_range_and_geometry_problems_name_the_table(tmp_path):
    text = MINIMAL.replace("lc = 0.15", "lc = 4.0").replace("h_s = 0.001", "h_s = -1.0")
    text = text.replace("m = 0.0", "m = -2")
    with pytest.raises(ParameterError) as exc:
        load_arm(_write(tmp_path, text))
    msg = str(exc.value)
    assert "arm h_s = -1.0 is outside its allowed range (0, inf)" in msg
    assert "arm m_p = -2.0 is outside its allowed range [0, inf)" in msg
    assert "[[link]] 1: lc = 4.0 is more than ten link lengths" in msg


def test_a_massless_link_is_refused(tmp_path):
    text = MINIMAL.replace("m = 1.2", "m = 1e-12").replace("I = 0.009", "I = 0.0")
    text = text.replace("m_a = 0.6", "m_a = 0.0")
    with pytest.raises(ParameterError, match="joint 1 moves a link inertia of 2.25e-14 kg.m2"):
        load_arm(_write(tmp_path, text))


def test_unreadable_and_invalid_toml_are_refused_by_name(tmp_path):
    with pytest.raises(ParameterError, match="arm file .*nosuch.toml: cannot read"):
        load_arm(tmp_path / "nosuch.toml")
    with pytest.raises(ParameterError, match="arm file .*: cannot read: Is a directory"):
        load_arm(tmp_path)
    with pytest.raises(ParameterError, match="broken.toml: not valid TOML"):
        load_arm(_write(tmp_path, "[[joint]\n", "broken.toml"))
    latin = tmp_path / "latin.toml"
    latin.write_bytes("g = 9.81\n# caf\u00e9\n".encode("latin-1"))
    with pytest.raises(ParameterError, match=r"latin.toml: line 2: not UTF-8 text \(byte 0xe9"):
        load_arm(latin)
    big = tmp_path / "big.toml"
    big.write_text("g = 9.81\n" + "# padding\n" * 120_000)
    with pytest.raises(ParameterError, match="big.toml: larger than 1 MB"):
        load_arm(big)


def test_infinite_values_are_refused_where_the_range_is_finite(tmp_path):
    text = MINIMAL.replace("gamma = 100.0", "gamma = 100.0\nhyst_tau = inf")
    with pytest.raises(ParameterError, match=r"\[\[joint\]\] 1: hyst_tau = inf is outside"):
        load_arm(_write(tmp_path, text))
