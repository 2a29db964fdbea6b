"""FMUs built by one version and run by another keep their meaning: the value reference,
causality and type of every variable an FMU of commit 9ab4c98 declared are unchanged, and a
variable added since has a value reference of its own.

An FMU's ``modelDescription.xml`` is written at build time, but its slave is the installed
package's code, which binds the value references by declaration order (``mrm_cosim.fmi.slave
.declare``). A parameter inserted in the middle of a parameter class therefore shifts every
reference after it: an FMU built before would have its host's ``f_v`` set into the new field
and ``tau_max`` into ``f_v``, silently (the hostile pass of session 8 found it so). New fields
go at the end. ``tests/data/fmu_interface_9ab4c98.json`` is ``fmpy.read_model_description`` of
the FMUs ``mrm-cosim build`` wrote at that commit.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from fmpy import read_model_description

STORED = Path(__file__).parent / "data" / "fmu_interface_9ab4c98.json"
MODELS = json.loads(STORED.read_text())["models"]


@pytest.mark.parametrize("model", sorted(MODELS))
def test_value_references_of_older_builds_keep_their_meaning(fmu_dir, model):
    md = read_model_description(str(fmu_dir / f"{model}.fmu"))
    now = {v.name: [v.valueReference, v.causality, v.type] for v in md.modelVariables}
    old = MODELS[model]
    moved = {n: (old[n], now.get(n)) for n in old if now.get(n) != old[n]}
    assert not moved, f"{model}: variables whose reference, causality or type changed: {moved}"
    taken = {(vr, t) for vr, _, t in old.values()}
    clash = [n for n, (vr, _, t) in now.items() if n not in old and (vr, t) in taken]
    assert not clash, f"{model}: new variables on references an older FMU uses: {clash}"
