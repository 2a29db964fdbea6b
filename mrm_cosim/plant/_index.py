"""Index of every plant parameter in the packed vector (generated from mrm_cosim.params).

Numba reads module-level integers as compile-time constants; tests/test_params.py checks that
this file matches ``mrm_cosim.params.IDX``. Regenerate with ``python -m mrm_cosim.plant._index``.
"""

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
P_hyst_tau_1 = 32
P_hyst_tau_2 = 33
P_hyst_k_1 = 34
P_hyst_k_2 = 35
P_backlash_1 = 36
P_backlash_2 = 37
P_backlash_eps_1 = 38
P_backlash_eps_2 = 39
P_ke_A_1 = 40
P_ke_A_2 = 41
P_ke_n_1 = 42
P_ke_n_2 = 43
P_ke_phi_1 = 44
P_ke_phi_2 = 45
P_stiff_scale_1 = 46
P_stiff_scale_2 = 47
P_stiff_c3_1 = 48
P_stiff_c3_2 = 49
P_cog_A_1 = 50
P_cog_A_2 = 51
P_cog_n_1 = 52
P_cog_n_2 = 53
P_cog_phi_1 = 54
P_cog_phi_2 = 55
P_strib_f_1 = 56
P_strib_f_2 = 57
P_strib_v_1 = 58
P_strib_v_2 = 59
P_fc_delta_1 = 60
P_fc_delta_2 = 61
P_b_delta_1 = 62
P_b_delta_2 = 63
P_pf_A_1 = 64
P_pf_A_2 = 65
P_pf_k_1 = 66
P_pf_k_2 = 67
P_pf_phi_1 = 68
P_pf_phi_2 = 69
P_drift_a_1 = 70
P_drift_a_2 = 71
P_drift_tau_1 = 72
P_drift_tau_2 = 73
P_link_inertia_scale_1 = 74
P_link_inertia_scale_2 = 75
P_motor_inertia_scale_1 = 76
P_motor_inertia_scale_2 = 77
P_kt_scale_1 = 78
P_kt_scale_2 = 79


def _generate() -> str:
    from mrm_cosim.params import ALL_FIELDS

    body = "\n".join(f"P_{n} = {i}" for i, n in enumerate(ALL_FIELDS))
    return body


if __name__ == "__main__":
    print(_generate())
