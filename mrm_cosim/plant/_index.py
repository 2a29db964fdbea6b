"""Index of every plant parameter in the packed vector (``mrm_cosim.params.pack``).

Numba reads module-level integers as compile-time constants. The reference arm's fields are
written out (generated from ``ArmParams``; regenerate with ``python -m mrm_cosim.plant._index``);
the effect fields ``P_<stem>_<j>`` follow them and are derived from the effect definitions
(``plant/effects.py``): for each stem, joint 1 then joint 2, as ``params.Effects`` orders them.
tests/test_params.py checks that every ``P_<name>`` equals ``mrm_cosim.params.IDX[name]``.
"""

from mrm_cosim.plant.effects import EFFECT_STEMS as _STEMS

P_g = 0
P_m1 = 1
P_l1 = 2
P_lc1 = 3
P_I1 = 4
P_m2 = 5
P_l2 = 6
P_lc2 = 7
P_I2 = 8
P_m_a2 = 9
P_m_p = 10
P_gamma = 11
P_I_m = 12
P_k_f0 = 13
P_c_f = 14
P_k_w0 = 15
P_c_w = 16
P_A_ke = 17
P_phi_ke = 18
P_f_c = 19
P_f_s = 20
P_f_tau = 21
P_b = 22
P_eps_w = 23
P_K_t = 24
P_tau_max = 25
P_h_s = 26
P_N_m = 27
P_N_l = 28
P_sigma_i = 29
P_lsb_i = 30
P_seed = 31

#: index of the first effect field; joint j's (0-based) effect stem ``E_<stem>`` of
#: ``plant/effects.py`` is at ``P_EFFECTS + j + 2 E_<stem>``
P_EFFECTS = 32
#: stride between the effect stems of one joint
EFFECT_STRIDE = 2
for _i, _stem in enumerate(_STEMS):
    for _j in (1, 2):
        globals()[f"P_{_stem}_{_j}"] = P_EFFECTS + EFFECT_STRIDE * _i + _j - 1
del _i, _j, _stem


def _generate() -> str:
    from mrm_cosim.params import ARM_FIELDS

    return "\n".join(f"P_{n} = {i}" for i, n in enumerate(ARM_FIELDS)) + (
        f"\n\n#: index of the first effect field; joint j's (0-based) effect stem "
        f"``E_<stem>`` of\n#: ``plant/effects.py`` is at ``P_EFFECTS + j + 2 E_<stem>``\n"
        f"P_EFFECTS = {len(ARM_FIELDS)}")


if __name__ == "__main__":
    print(_generate())
