"""Compiled (numba) twin of ``powertrain.solve_for_battery_power`` + ``best_mode`` for the plant.

The plant steps B plants per call; numpy's per-call overhead on (B, 4) arrays dominated, so the
mode solve runs here as a scalar loop compiled by numba (cache=True: compiled once per machine).
It is the same arithmetic as the numpy functions in ``powertrain`` (tests/unit/test_plant.py
checks both agree); the numpy path stays the reference and the fallback (``backend="numpy"``).
"""

from __future__ import annotations

import math

import numpy as np

try:  # numba is a declared dependency; the numpy path is used if it cannot compile here
    from numba import njit
    HAVE_NUMBA = True
except Exception:  # pragma: no cover
    HAVE_NUMBA = False

RPM_PER_RADPS = 30.0 / math.pi
RADPS_PER_RPM = math.pi / 30.0

# indices into the float parameter vector
(P_EM_PMAX, P_EM_MIN, P_EM_IDLE, P_EM_MAX, P_RHO, P_RING, P_MOT_R, P_PAR_R, P_REGEN, P_G_MAX, P_M_MAX,
 P_B_DIS, P_B_CHG, P_AUX, P_EV_TOL, P_ETA, P_GEAR) = range(17)
N_PARAMS = 17


def pack(veh, aux_kw=None, ev_tol_kw=0.5, eta_guess=0.88):
    """Parameter vector and lookup tables of ``veh`` for :func:`solve_modes`."""
    em, mot, gen, bat = veh.engine_map, veh.mot_map, veh.gen_map, veh.battery
    p = np.zeros(N_PARAMS)
    p[P_EM_PMAX], p[P_EM_MIN], p[P_EM_IDLE], p[P_EM_MAX] = em.max_power_kw, em.min_speed_rpm, em.idle_speed_rpm, em.max_speed_rpm
    p[P_RHO], p[P_RING], p[P_MOT_R], p[P_PAR_R] = veh.driveline.r_pg, veh.ring_ratio, veh.mot_ratio, veh.eng_par_ratio
    p[P_REGEN] = veh.driveline.regen_fraction_max
    p[P_G_MAX], p[P_M_MAX] = gen.max_speed_rpm, mot.max_speed_rpm
    p[P_B_DIS], p[P_B_CHG] = bat.max_discharge_kw, bat.max_charge_kw
    p[P_AUX] = veh.aux_load_kw if aux_kw is None else aux_kw
    p[P_EV_TOL], p[P_ETA] = ev_tol_kw, eta_guess
    p[P_GEAR] = veh.driveline.gear_efficiency_frac

    def g1(u):
        return np.array([u.x0, u.dx]), u.y

    def g2(u):
        return np.array([u.x0, u.dx, u.nx, u.y0, u.dy, u.ny]), u.z

    mabs = 1.0 if mot.src_speed_min_rpm >= 0 else 0.0
    gabs = 1.0 if gen.src_speed_min_rpm >= 0 else 0.0
    return (p, np.array([mabs, gabs]), *g2(em._fuel), *g1(em._wot), *g1(em._ool_s), *g2(mot._loss), *g1(mot._env),
            *g2(gen._loss), *g1(gen._env), *g1(bat._ocv), *g1(bat._rd))


if HAVE_NUMBA:
    @njit(cache=True, inline="always")
    def _i1(g, y, x):
        u = (x - g[0]) / g[1]
        n = y.size
        if u <= 0.0:
            return y[0]
        if u >= n - 1:
            return y[n - 1]
        i = int(u)
        f = u - i
        return y[i] + f * (y[i + 1] - y[i])

    @njit(cache=True, inline="always")
    def _i2(g, z, x, y):
        nx = int(g[2])
        ny = int(g[5])
        u = (x - g[0]) / g[1]
        v = (y - g[3]) / g[4]
        u = min(max(u, 0.0), nx - 1.0)
        v = min(max(v, 0.0), ny - 1.0)
        i = min(int(u), nx - 2)
        j = min(int(v), ny - 2)
        fx = u - i
        fy = v - j
        a = z[i, j] + fy * (z[i, j + 1] - z[i, j])
        b = z[i + 1, j] + fy * (z[i + 1, j + 1] - z[i + 1, j])
        return a + fx * (b - a)

    @njit(cache=True)
    def _resolve(mode, ww, t_dem, p_req, soc, p, ab, gf, zf, gw, yw, go, yo, gml, zml, gme, yme, ggl, zgl, gge, yge,
                 gocv, yocv, grd, yrd, with_fuel, o):
        rho = p[P_RHO]
        p_e = 0.0 if mode == 0 else min(max(p_req, 0.0), p[P_EM_PMAX])
        ring_rpm = p[P_RING] * ww * RPM_PER_RADPS
        mot_rpm = p[P_MOT_R] * ww * RPM_PER_RADPS
        s_ool = _i1(go, yo, p_e)
        g_max = p[P_G_MAX]
        if mode == 0:
            s_e = 0.0
        elif mode == 2:
            s_e = p[P_PAR_R] * ww * RPM_PER_RADPS
        elif mode == 3:
            lo = (rho * ring_rpm - g_max) / (1 + rho)
            hi = (rho * ring_rpm + g_max) / (1 + rho)
            s_e = min(max(s_ool, lo), hi)
        else:
            s_e = s_ool
        s_floor = p[P_EM_MIN] if p_e > 0 else p[P_EM_IDLE]
        speed_ok = mode == 0 or (s_e >= s_floor - 1e-6 and s_e <= p[P_EM_MAX] + 1e-6)
        w_e = s_e * RADPS_PER_RPM
        t_max = _i1(gw, yw, s_e)
        t_e_req = p_e * 1000.0 / max(w_e, 1e-6)
        t_e = 0.0 if mode == 0 else min(t_e_req, max(t_max, 0.0))
        eng_ok = speed_ok and (t_e_req <= t_max + 1e-6)
        env_m = _i1(gme, yme, abs(mot_rpm))
        if mode == 2 or mode == 3:
            t_assist = (t_dem - p[P_MOT_R] * env_m) / p[P_PAR_R]
            if t_assist > t_e:
                t_e = min(t_assist, max(t_max, 0.0))
        if mode == 1:
            s_g, t_g = s_e, -t_e
        elif mode == 3:
            s_g, t_g = (1 + rho) * s_e - rho * ring_rpm, -t_e / (1 + rho)
        else:
            s_g, t_g = 0.0, 0.0
        gen_ok = abs(s_g) <= g_max + 1e-6 and abs(t_g) <= _i1(gge, yge, abs(s_g)) + 1e-6
        t_eng_wheel = p[P_PAR_R] * t_e if (mode == 2 or mode == 3) else 0.0
        t_need = (t_dem - t_eng_wheel) / p[P_MOT_R]
        if t_need < 0:
            t_need = t_need * p[P_REGEN]
        w_m = mot_rpm * RADPS_PER_RPM
        t_chg = p[P_B_CHG] * 1000.0 / max(w_m, 1e-3)
        t_mot = min(max(t_need, -min(env_m, t_chg)), env_m)
        if mot_rpm > p[P_M_MAX]:
            t_mot = 0.0
        short = max(t_need - t_mot, 0.0)
        unmet = short * w_m / 1000.0
        brake = max(t_mot - t_need, 0.0) * w_m / 1000.0 * p[P_GEAR]
        mot_ok = short <= 1e-4 and mot_rpm <= p[P_M_MAX] + 1e-6
        sm = abs(mot_rpm) if ab[0] > 0 else mot_rpm
        p_mot = t_mot * mot_rpm * (RADPS_PER_RPM / 1000.0) + _i2(gml, zml, sm, t_mot)
        sg = abs(s_g) if ab[1] > 0 else s_g
        p_gen = t_g * s_g * (RADPS_PER_RPM / 1000.0) + _i2(ggl, zgl, sg, t_g)
        p_bat = p_mot + p_gen + p[P_AUX]
        bat_ok = p_bat <= p[P_B_DIS] and p_bat >= -p[P_B_CHG] - 1e-6
        u = _i1(gocv, yocv, soc)
        bat_ok = bat_ok and (u * u >= 4.0 * _i1(grd, yrd, soc) * max(p_bat, 0.0) * 1000.0)
        fuel = 0.0
        if with_fuel and mode != 0 and s_e > 0:
            fuel = _i2(gf, zf, s_e, max(t_e, 0.0))
        o[0], o[1], o[2], o[3], o[4], o[5], o[6] = s_e, t_e, t_e * w_e / 1000.0, s_g, t_g, p_gen, mot_rpm
        o[7], o[8], o[9], o[10], o[11], o[12] = t_mot, p_mot, p_bat, unmet, brake, fuel
        return eng_ok, gen_ok, mot_ok, bat_ok

    @njit(cache=True)
    def solve_modes(ww_a, tdem_a, preq_a, soc_a, req_a, p, ab, gf, zf, gw, yw, go, yo, gml, zml, gme, yme, ggl, zgl,
                    gge, yge, gocv, yocv, grd, yrd, out_f, out_b, out_i):
        """For each of B plants: solve the four modes for the battery request, pick the mode.

        out_f (13, B): s_e, t_e, p_e, s_g, t_g, p_gen, s_m, t_m, p_mot, p_bat, unmet, brake, fuel
        out_b (6, B): feasible, engine limit hit, MG1 limit hit, MG2 limit hit, battery limit hit, request denied
        out_i (B,): mode  (rows of out_f/out_b are contiguous: the caller takes them as views)
        """
        B = ww_a.size
        res = np.zeros((4, 13))
        scratch = np.zeros(13)
        ok = np.zeros((4, 5), dtype=np.bool_)
        for b in range(B):
            ww, tdem, preq, soc = ww_a[b], tdem_a[b], preq_a[b], soc_a[b]
            mot_rpm = p[P_MOT_R] * ww * RPM_PER_RADPS
            sm = abs(mot_rpm) if ab[0] > 0 else mot_rpm
            t_ev = tdem / p[P_MOT_R]
            p_mot_ev = t_ev * mot_rpm * (RADPS_PER_RPM / 1000.0) + _i2(gml, zml, sm, t_ev)
            e = preq - p[P_AUX]
            for m in range(4):
                if m == 1:
                    pe0 = (p_mot_ev + p[P_AUX] - preq) / p[P_ETA]
                else:
                    pe0 = tdem * ww / 1000.0 - (e * p[P_ETA] if e > 0 else e / p[P_ETA])
                if m == 0:  # EV does not depend on the engine request: no first pass
                    pe1 = pe0
                else:
                    _resolve(m, ww, tdem, pe0, soc, p, ab, gf, zf, gw, yw, go, yo, gml, zml, gme, yme, ggl, zgl,
                             gge, yge, gocv, yocv, grd, yrd, False, scratch)
                    pe1 = pe0 + (scratch[9] - preq)
                f1, f2, f3, f4 = _resolve(m, ww, tdem, pe1, soc, p, ab, gf, zf, gw, yw, go, yo, gml, zml, gme, yme,
                                          ggl, zgl, gge, yge, gocv, yocv, grd, yrd, True, res[m])
                feas = f1 and f2 and f3 and f4
                if m == 0:
                    feas = feas and (res[m, 9] <= preq + p[P_EV_TOL])
                else:
                    feas = feas and (pe1 >= -1e-6)
                ok[m, 0] = feas
                ok[m, 1] = f1
                ok[m, 2] = f2
                ok[m, 3] = f3
                ok[m, 4] = f4
            # best feasible by fuel (first on ties), else least unmet (+1000 if the engine is out of range)
            k = -1
            best = np.inf
            for m in range(4):
                if ok[m, 0] and res[m, 12] < best:
                    best = res[m, 12]
                    k = m
            if k < 0:
                best = np.inf
                for m in range(4):
                    pen = res[m, 10] + (0.0 if ok[m, 1] else 1e3)
                    if pen < best:
                        best = pen
                        k = m
            denied = False
            rq = req_a[b]
            if rq >= 0:
                if ok[rq, 1] and ok[rq, 2] and ok[rq, 3] and ok[rq, 4]:
                    k = rq
                else:
                    denied = True
            for q in range(13):
                out_f[q, b] = res[k, q]
            out_b[0, b] = ok[k, 0]
            out_b[1, b] = not ok[k, 1]
            out_b[2, b] = not ok[k, 2]
            out_b[3, b] = not ok[k, 3]
            out_b[4, b] = not ok[k, 4]
            out_b[5, b] = denied
            out_i[b] = k


# ---------------------------------------------------------------------------------------------
# the rest of a plant step (MVM Eq. 2-9, battery Eq. 21, coolant Eq. 10, oil, exhaust, ECU)
MVM_KEYS = ("stoich_afr", "lhv_kj_per_g", "mu", "xi", "coolant_target_c", "coolant_cold_ref_c", "throttle_cd",
            "throttle_diameter_mm", "throttle_closed_deg", "gamma", "gas_constant_jpkgk", "ambient_press_kpa",
            "intake_volume_l", "c1", "c2", "c3", "exhaust_press_ratio", "s1", "s2", "s3", "s4", "egr_max_frac",
            "egr_flow_coeff_gps_per_kpa", "egr_enable_coolant_c", "lambda_enrich", "lambda_enrich_load_frac")
TH_KEYS = ("exhaust_heat_frac", "radiator_ua_kw_per_k", "thermostat_open_c", "thermostat_full_c",
           "convection_ua_kw_per_k", "cabin_setpoint_c", "cabin_heater_kw_per_k", "cabin_heater_max_kw",
           "cabin_heater_min_coolant_c", "cabin_heater_full_coolant_c", "oil_heat_capacity_kj_per_k",
           "oil_coolant_ua_kw_per_k", "oil_friction_heat_frac", "oil_ambient_ua_kw_per_k", "intake_heating_frac",
           "exhaust_temp_idle_c", "exhaust_temp_full_c", "exhaust_temp_tau_s", "egr_cooler_effectiveness",
           "exhaust_cooldown_tau_s")
ECU_KEYS = ("spark_adv_base_deg", "spark_adv_part_load_deg", "spark_cold_retard_deg", "inj_timing_base_deg",
            "inj_timing_per_krpm_deg", "valve_timing_max_deg", "oil_press_idle_kpa", "oil_press_per_krpm_kpa")
POST_COLS = ("intake_press_kpa", "exhaust_press_kpa", "throttle_air_gps", "egr_flow_gps", "cyl_air_gps",
             "egr_valve_frac", "throttle_deg", "lambda_ratio", "lambda_cmd", "vol_eff_frac", "fuel_rate_d_gps",
             "boost_press_kpa", "fuel_rate_q_gps", "fuel_rate_a_gps", "fuel_rate_gps", "bat_current_a",
             "bat_voltage_v", "soc_frac", "coolant_temp_c", "oil_temp_c", "exhaust_temp_c", "egr_temp_c",
             "q_exh_kw", "q_rad_kw", "q_cab_kw", "q_conv_kw", "q_net_kw", "spark_adv_deg", "inj_timing_deg",
             "valve_timing_deg", "oil_press_kpa", "bat_short", "t_max_nm")


def pack_post(veh):
    e = veh.engine
    q = np.array([getattr(e.mvm, k) for k in MVM_KEYS] + [getattr(e.thermal, k) for k in TH_KEYS]
                 + [getattr(veh.ecu, k) for k in ECU_KEYS]
                 + [e.thermal.mass_kg * e.thermal.cp_kj_per_kgk, veh.engine_map.max_power_kw, veh.battery.capacity_ah],
                 dtype=float)
    em, bat = veh.engine_map, veh.battery
    return (q, np.array([em._fuel.x0, em._fuel.dx, em._fuel.nx, em._fuel.y0, em._fuel.dy, em._fuel.ny]), em._fuel.z,
            np.array([em._wot.x0, em._wot.dx]), em._wot.y, np.array([bat._ocv.x0, bat._ocv.dx]), bat._ocv.y,
            np.array([bat._rd.x0, bat._rd.dx]), bat._rd.y, np.array([bat._rc.x0, bat._rc.dx]), bat._rc.y)


_NM, _NT, _NE = len(MVM_KEYS), len(TH_KEYS), len(ECU_KEYS)

if HAVE_NUMBA:
    @njit(cache=True)
    def post_step(dt, s_e_a, t_e_a, p_e_a, p_bat_a, fuel_q_a, eng_on_a, loss_a, fuel_eff_a, q_eff_a, heat_fuel_a,
                  soc_a, tc_a, to_a, ta_a, texh_a, pint_a, q, gf, zf, gw, yw, gocv, yocv, grd, yrd, grc, yrc, out):
        """Vectorised over B plants: writes the POST_COLS rows of ``out`` (len(POST_COLS), B)."""
        (L_th, lhv, mu, xi, t_star, t_c0, cd, dia, th0, gam, R, p_amb, v_int, c1, c2, c3, eps, s1, s2, s3, s4, egr_max,
         k_egr, egr_on_c, lam_en, lam_load) = q[0:26]
        (x_exh, ua_rad, t_open, t_full, ua_conv, cab_set, cab_k, cab_max, cab_lo, cab_hi, c_oil, ua_oc, f_oil, ua_oa,
         f_int, t_idle, t_fullx, tau_exh, egr_eff, tau_cool) = q[26:46]
        (sa_base, sa_part, sa_cold, inj_base, inj_krpm, vt_max, poil_idle, poil_krpm) = q[46:54]
        cap, pmax, cap_ah = q[54], q[55], q[56]
        a_bore = math.pi / 4.0 * (dia / 1000.0) ** 2
        psi_c = math.sqrt(1.0 - 1.0 / eps)
        for b in range(s_e_a.size):
            on = eng_on_a[b]
            s_e, t_e, p_e = s_e_a[b], t_e_a[b], p_e_a[b]
            tc, ta, to = tc_a[b], ta_a[b], to_a[b]
            loss = loss_a[b]
            t_int = ta + f_int * (tc - ta)
            fuel_q = fuel_q_a[b]
            if loss > 0.0:
                fuel_q = _i2(gf, zf, s_e, max(t_e + loss, 0.0)) if (on and s_e > 0) else 0.0
            t_ind = t_e + loss
            t_max = _i1(gw, yw, s_e)
            # MVM
            w = s_e * (math.pi / 30.0)
            tmax1 = max(t_max, 1.0)
            load = t_ind / tmax1
            xl = min(max((load - lam_load) / (1.0 - lam_load), 0.0), 1.0)
            lam = 1.0 - (1.0 - lam_en) * xl
            m_air = fuel_q * lam * L_th
            win = min(max(min((load - 0.1) / 0.2, (0.85 - load) / 0.25), 0.0), 1.0)
            x_egr = egr_max * win if tc >= egr_on_c else 0.0
            m_egr_t = m_air * x_egr / (1.0 - x_egr)
            w1 = max(w, 1.0)
            p_ss = (c1 * (m_air + m_egr_t) + c3 * w1) / (c2 * w1)
            t_k = t_int + 273.15
            tau = v_int / 1000.0 * 1e6 * c1 / (R * t_k * c2 * w1)
            p_prev = pint_a[b]
            if on:
                p_int = p_ss + (p_prev - p_ss) * math.exp(-dt / tau)
            else:
                p_int = p_amb
            unit = k_egr * 1.0 * eps * p_int * psi_c
            vp = min(m_egr_t / max(unit, 1e-9), 1.0) if (on and unit > 0) else 0.0
            m_egr = vp * unit if on else 0.0
            store = (v_int / 1000.0) * (p_int - p_prev) * 1e6 / (R * t_k * dt)
            m_at = max(m_air + store, 0.0) if on else 0.0
            m_ac = m_at + m_egr - store if on else 0.0
            p0 = max(p_amb, p_int / 0.95)
            theta = 0.0
            if on:
                t0 = ta + 273.15
                kk = cd * math.sqrt(gam) / math.sqrt(R * t0)
                r_ = min(p_int / p0, 1.0)
                psi = math.sqrt(max(2.0 * gam / (gam - 1.0) * (1.0 - r_ ** ((gam - 1.0) / gam)), 0.0))
                den = kk * a_bore * p_int * 1e6 * psi
                omc = m_at / den if den > 0 else 1.0
                cc = min(max(1.0 - omc, 0.0), 1.0)
                theta = min(th0 + math.degrees(math.acos(cc)), 90.0)
            xc = (t_star - tc) / (t_star - t_c0)
            cold = 1.0 + mu * max(xc, 0.0) ** xi
            m_d = max(m_at, 0.0) / (lam * L_th) * cold if on else 0.0
            fresh = max(m_ac - m_egr, 0.0)
            lam_meas = fresh / (L_th * max(m_d, 1e-9)) if (on and m_d > 1e-6) else 1.0
            veff = (s1 + s2 * w + s3 * w ** 3 + s4 * p_int) if on else 0.0
            fuel_a = 0.5 * (m_d + fuel_q)
            fuel = max(fuel_a + fuel_eff_a[b], 0.0) if on else 0.0
            # battery (Eq. 21)
            soc = soc_a[b]
            p_bat = p_bat_a[b]
            u_oc = _i1(gocv, yocv, soc)
            r_int = _i1(grd, yrd, soc) if p_bat >= 0 else _i1(grc, yrc, soc)
            disc = u_oc * u_oc - 4.0 * r_int * p_bat * 1000.0
            cur = (u_oc - math.sqrt(max(disc, 0.0))) / (2.0 * r_int)
            # coolant (Eq. 10) and oil
            # heat fuel: burnt beyond the model's fuel, heats the engine, not reported (HybridPlant)
            waste = max((fuel + (heat_fuel_a[b] if on else 0.0)) * lhv - p_e, 0.0)
            q_exh = x_exh * waste
            opening = min(max((tc - t_open) / (t_full - t_open), 0.0), 1.0)
            q_rad = ua_rad * opening * max(tc - ta, 0.0)
            dem = min(max(cab_k * (cab_set - ta), 0.0), cab_max)
            q_cab = dem * min(max((tc - cab_lo) / (cab_hi - cab_lo), 0.0), 1.0)
            q_conv = ua_conv * (tc - ta)
            q_net = waste - (q_exh + q_rad + q_cab + q_conv) + q_eff_a[b]
            tc_new = tc + dt * q_net / cap
            to_new = to + dt * ((ua_oc * (tc - to) + f_oil * waste - ua_oa * (to - ta)) / c_oil)
            if on:
                xe = math.sqrt(min(max(p_e / pmax, 0.0), 1.0))
                t_tgt = t_idle + (t_fullx - t_idle) * xe
            else:
                t_tgt = ta
            t_exh = t_tgt + (texh_a[b] - t_tgt) * math.exp(-dt / (tau_exh if on else tau_cool))
            # ECU schedules
            ld = min(t_ind / tmax1, 1.0)
            krpm = s_e / 1000.0
            o = out[:, b]
            o[0], o[1], o[2], o[3], o[4], o[5] = p_int, (eps * p_int if on else p_amb), m_at, m_egr, m_ac, vp
            o[6], o[7], o[8], o[9], o[10], o[11] = theta, lam_meas, (lam if on else 1.0), veff, m_d, (p0 if on else p_amb)
            o[12], o[13], o[14], o[15], o[16] = fuel_q, fuel_a, fuel, cur, u_oc - cur * r_int
            o[17] = soc - cur * dt / (3600.0 * cap_ah)
            o[18], o[19], o[20] = tc_new, to_new, t_exh
            o[21] = (t_exh - egr_eff * (t_exh - tc)) if on else ta
            o[22], o[23], o[24], o[25], o[26] = q_exh, q_rad, q_cab, q_conv, q_net
            if on:
                o[27] = sa_base + sa_part * (1.0 - ld) - (sa_cold if tc < 40.0 else 0.0)
                o[28] = inj_base + inj_krpm * krpm
                o[29] = vt_max * 4.0 * ld * (1.0 - ld)
                o[30] = (poil_idle + poil_krpm * krpm) * (1.0 - 0.003 * min(max(to - 40.0, -60.0), 80.0))
            else:
                o[27], o[28], o[29], o[30] = 0.0, 0.0, 0.0, 0.0
            o[31] = 1.0 if disc < 0 else 0.0
            o[32] = t_max
