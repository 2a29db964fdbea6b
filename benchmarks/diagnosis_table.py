"""Diagnosis benchmark: synthetic data with each hidden effect at three amplitudes and several
seeds; prints how often ``diagnose`` ranks the right effect first, says ``none`` on nominal data,
and what ``improve`` gains with the right and a wrong effect.

Run: ``.venv/bin/python benchmarks/diagnosis_table.py [--seeds 3] [--duration 60] [--improve]``
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor

from mrm_cosim.diagnosis.diagnose import diagnose
from mrm_cosim.diagnosis.synth import synthesize
from mrm_cosim.params import EFFECT_NAMES
from mrm_cosim.plant.effects import BY_NAME, EFFECTS

AMPLITUDES = {"small": 0.5, "medium": 1.0, "large": 2.0}
WRONG = {  # a physically different effect to try with improve (see wrong_effect)
    "hysteresis": "cogging", "backlash": "cogging", "kinematic_error": "payload",
    "stiffness": "cogging", "cogging": "payload", "stribeck": "payload",
    "coulomb_viscous": "payload", "position_friction": "payload", "friction_drift": "payload",
    "payload": "cogging", "inertia": "cogging", "torque_constant": "backlash",
}


def wrong_effect(effect: str) -> str:
    """The effect of :data:`WRONG`, or for an effect added since, the first of another kind
    (``plant/effects.py``)."""
    return WRONG.get(effect) or next(e.name for e in EFFECTS
                                     if e.kind != BY_NAME[effect].kind)


def one(job):
    effect, amp_name, seed, duration, do_improve = job
    amp = AMPLITUDES.get(amp_name, 1.0)
    data = synthesize(None if effect == "none" else [effect], amplitude=amp, seed=seed,
                      duration=duration)
    t0 = time.perf_counter()
    r = diagnose(data)
    dt = time.perf_counter() - t0
    out = {"effect": effect, "amp": amp_name, "seed": seed, "found": r["missing_effects"],
           "seconds": dt}
    if do_improve and effect != "none":
        from mrm_cosim.diagnosis.improve import improve

        out["right"] = improve(data, [effect])["reduction"]
        out["wrong"] = improve(data, [wrong_effect(effect)])["reduction"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--improve", action="store_true")
    ap.add_argument("--effects", default=",".join(EFFECT_NAMES))
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    effects = a.effects.split(",")
    jobs = [("none", "-", s, a.duration, False) for s in range(a.seeds * 3)]
    jobs += [(e, amp, s, a.duration, a.improve and amp == "medium") for e in effects
             for amp in AMPLITUDES for s in range(a.seeds)]
    with ProcessPoolExecutor(a.workers) as ex:
        res = list(ex.map(one, jobs))
    none = [r for r in res if r["effect"] == "none"]
    ok_none = sum(r["found"] == ["none"] for r in none)
    print(f"nominal data: 'none' in {ok_none}/{len(none)} seeds "
          f"({[r['found'] for r in none if r['found'] != ['none']]})")
    print(f"{'effect':18s} " + " ".join(f"{k:>8s}" for k in AMPLITUDES)
          + ("   improve right / wrong (medium)" if a.improve else ""))
    total = hit = 0
    for e in effects:
        cells = []
        for amp in AMPLITUDES:
            rr = [r for r in res if r["effect"] == e and r["amp"] == amp]
            k = sum(r["found"][0] == e for r in rr)
            cells.append(f"{k}/{len(rr)}")
            if amp != "small":
                total += len(rr)
                hit += k
        line = f"{e:18s} " + " ".join(f"{c:>8s}" for c in cells)
        if a.improve:
            rr = [r for r in res if r["effect"] == e and "right" in r]
            line += "   " + " ".join(f"{r['right']:.2f}/{r['wrong']:.2f}" for r in rr)
        misses = [r["found"] for r in res if r["effect"] == e and r["found"][0] != e]
        if misses:
            line += f"   misses: {misses[:3]}"
        print(line)
    print(f"right effect first, medium and large: {hit}/{total} = {hit / max(total, 1):.0%}")
    print(f"diagnose time per 60 s file: max {max(r['seconds'] for r in res):.1f} s")


if __name__ == "__main__":
    main()
