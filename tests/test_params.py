"""The tables derived from the parameter classes agree with them: the compiled kernels' index
file, the fit bounds of ``improve`` and the effect vocabulary."""

from __future__ import annotations

import math
import re
from dataclasses import fields
from pathlib import Path

import pytest

from mrm_cosim.diagnosis.improve import FREE
from mrm_cosim.params import (
    ALL_FIELDS,
    ARM_FIELDS,
    EFFECT_NAMES,
    EFFECT_PARAMS,
    IDX,
    ArmParams,
    Effects,
)
from mrm_cosim.plant import _index
from mrm_cosim.plant.effects import BY_NAME


def test_kernel_index_file_is_the_generated_one():
    """Numba reads ``plant/_index.py``'s integers as constants: a stale file would mis-index
    every kernel silently. Its written-out part must be what ``_generate()`` makes from
    ``ARM_FIELDS``, and every ``P_<name>``, the effect fields' derived ones included, must be
    ``IDX[name]``."""
    text = Path(_index.__file__).read_text()
    assigned = dict(re.findall(r"^P_(\w+) = (\d+)$", text, flags=re.M))
    assert list(assigned) == list(ARM_FIELDS) + ["EFFECTS"]
    assert {k: int(v) for k, v in assigned.items() if k != "EFFECTS"} == {
        n: IDX[n] for n in ARM_FIELDS}
    assert _index._generate() in text
    for name, i in IDX.items():
        assert getattr(_index, f"P_{name}") == i
    assert list(IDX) == list(ALL_FIELDS) and sorted(IDX.values()) == list(range(len(IDX)))


def test_every_parameter_field_is_packed_once():
    names = [f.name for f in fields(ArmParams)] + [f.name for f in fields(Effects)]
    assert sorted(names) == sorted(ALL_FIELDS) and len(set(ALL_FIELDS)) == len(ALL_FIELDS)


def test_effect_stems_name_fields_of_the_parameter_classes():
    eff = {f.name for f in fields(Effects)}
    for effect, stems in EFFECT_PARAMS.items():
        for s in stems:
            if s == "m_p":
                assert s in {f.name for f in fields(ArmParams)}
            else:
                assert {f"{s}_1", f"{s}_2"} <= eff, (effect, s)
    covered = {f"{s}_{j}" for st in EFFECT_PARAMS.values() for s in st for j in (1, 2)}
    assert eff <= covered, sorted(eff - covered)


def test_fit_bounds_cover_exactly_the_effect_names():
    assert set(FREE) == set(EFFECT_NAMES)


@pytest.mark.parametrize("effect", EFFECT_NAMES)
def test_fit_bounds_are_fields_of_their_effect_within_their_ranges(effect):
    """A fitted parameter belongs to its effect (friction effects also refit the friction
    level of ``coulomb_viscous``), and its bounds lie inside the field's allowed range."""
    own = set(EFFECT_PARAMS[effect])
    if BY_NAME[effect].refits_friction:
        own |= set(EFFECT_PARAMS["coulomb_viscous"])
    ranges = {f.name: f.metadata["range"] for f in fields(Effects) + fields(ArmParams)}
    assert FREE[effect], effect
    for p in FREE[effect]:
        stem = p.name if p.name == "m_p" else p.name.rsplit("_", 1)[0]
        assert stem in own, (effect, p.name)
        lo, hi, lo_open, hi_open = ranges[p.name]
        assert p.lo < p.hi
        assert (p.lo > lo if lo_open else p.lo >= lo), (p.name, p.lo, lo)
        assert (p.hi < hi if hi_open else p.hi <= hi), (p.name, p.hi, hi)
        if p.log:
            assert p.lo > 0 and math.isfinite(p.hi), p.name
