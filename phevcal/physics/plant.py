"""The physics plant: road load + Eq. (1) powertrain + engine map/MVM + thermal + battery, stepped in time.

>>> plant = PhysicsPlant(veh, dt_s=1.0, effects=[...])            # scalar plant
>>> plant.reset(soc_frac=0.34, coolant_temp_c=20.0, ambient_temp_c=20.0)
>>> out = plant.step(speed_mps, accel_mps2, p_bat_req_kw, mode_req=None)
>>> plant = PhysicsPlant(veh, batch=64)                             # 64 plants, inputs of shape (64,)

Input: the power split -- requested battery power (kW, + = discharge) and an optional mode request
(None / -1 = let the plant choose; 0 EV, 1 series, 2 parallel, 3 power-split, or the names of
``powertrain.MODES``). The plant solves all four modes for the request
(``powertrain.solve_for_battery_power``). A requested mode is honoured when its component limits
hold (then the battery delivers what that mode needs: EV takes its actual need, whatever the
request); otherwise, and without a request, the plant takes the feasible mode with the least fuel
for the requested battery power (``mode_req_denied`` says when a request was not honoured). It
resolves the engine point (on the OOL where the mode allows), the machine torques within their
limits, and reports demand it could not meet (``unmet_power_kw``). ``limit_violation``: a
component limit (engine, MG1, MG2, battery power) or the SOC window was left in this step.

Per step, in order: operating point -> effects (called with this step's operating point and the
states at the step's start) -> engine torque loss and electrical load of the effects act in the same
step (the engine burns the fuel of brake + loss torque, the battery supplies the extra load; the
split is not re-solved, as a VCU unaware of them would not) -> ṁ^q (map), MVM (ṁ^d, air path),
ṁ^a = (ṁ^d + ṁ^q)/2 (Eq. 11) + the effects' fuel -> battery current and SOC (Eq. 21) -> coolant
(Eq. 10) and oil temperatures (explicit Euler over dt; the time constants are >= 30 s) -> outputs.
Reported temperatures and SOC are those at the end of the step.

Speed: everything is numpy over arrays of shape (B,) (B = 1 for the scalar plant) with maps
pre-sampled on uniform grids (phevcal.physics.interp); see benchmarks/bench_plant.py.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from phevcal.errors import PhevcalError
from phevcal.physics import _kernel
from phevcal.physics import engine_mvm as mvm_mod
from phevcal.physics import thermal as th_mod
from phevcal.physics.effects import EffectSet
from phevcal.physics.powertrain import ALL_MODES, MODES, S1, S2, best_mode, pick, solve_for_battery_power

NEVER_S = 1.0e6  # clock value for "no such event since reset"


@dataclass
class PlantState:
    """The plant's dynamic state (arrays of shape (B,))."""

    time_s: np.ndarray
    soc_frac: np.ndarray
    coolant_temp_c: np.ndarray
    oil_temp_c: np.ndarray
    ambient_temp_c: np.ndarray
    exhaust_temp_c: np.ndarray
    intake_press_kpa: np.ndarray
    eng_on: np.ndarray
    mode: np.ndarray
    t_since_engine_start_s: np.ndarray
    t_since_engine_stop_s: np.ndarray
    t_since_mode_change_s: np.ndarray
    n_engine_starts: np.ndarray
    n_mode_changes: np.ndarray
    fuel_used_g: np.ndarray
    distance_m: np.ndarray
    bat_current_a: np.ndarray  # of the last step (what effects see as the current at a step's start)

    def copy(self) -> "PlantState":
        return PlantState(**{f.name: np.array(getattr(self, f.name), copy=True) for f in fields(self)})

    def to_dict(self) -> dict:
        return {f.name: np.asarray(getattr(self, f.name)).tolist() for f in fields(self)}


def _mode_codes(mode_req, B):
    if mode_req is None:
        return None
    if isinstance(mode_req, str):
        mode_req = [mode_req] * B
    arr = np.asarray(mode_req, dtype=object).reshape(-1) if not isinstance(mode_req, np.ndarray) or \
        mode_req.dtype == object else mode_req.reshape(-1)
    if arr.dtype == object:
        out = np.empty(arr.size, dtype=np.int64)
        for i, m in enumerate(arr):
            if m is None:
                out[i] = -1
            elif isinstance(m, str):
                if m.lower() in ("auto", ""):
                    out[i] = -1
                elif m.lower() in MODES:
                    out[i] = MODES[m.lower()]
                else:
                    raise PhevcalError(f"unknown mode request '{m}'", channel="mode_req",
                                       fix=f"use None/-1 (plant chooses) or one of {list(MODES)}")
            else:
                out[i] = int(m)
        arr = out
    arr = arr.astype(np.int64)
    if arr.size == 1 and B > 1:
        arr = np.full(B, arr[0])
    if np.any((arr < -1) | (arr > 3)):
        raise PhevcalError(f"mode request out of range: {arr[(arr < -1) | (arr > 3)][:3]}", channel="mode_req",
                           fix="use -1 (plant chooses), 0 EV, 1 series, 2 parallel, 3 power-split")
    return arr


class PhysicsPlant:
    def __init__(self, veh, dt_s: float = 1.0, effects=None, batch: int | None = None, backend: str = "auto"):
        if not (dt_s > 0 and np.isfinite(dt_s)):
            raise PhevcalError(f"dt_s must be > 0, got {dt_s}", channel="dt_s", fix="e.g. dt_s=1.0")
        self.veh = veh
        self.dt_s = float(dt_s)
        self.batch = batch
        self.B = 1 if batch is None else int(batch)
        if self.B < 1:
            raise PhevcalError(f"batch must be >= 1, got {batch}", channel="batch", fix="use None or a positive int")
        self.effects = EffectSet(effects)
        self._state: PlantState | None = None
        e = veh.engine
        self._mvm, self._th = e.mvm, e.thermal
        self._cap = th_mod.heat_capacity_kj_per_k(e.thermal)
        rd = veh.road
        self._road = (veh.mass_kg, veh.mass_kg * rd.gravity_mps2 * rd.crr, veh.mass_kg * veh.inertia_mass_factor,
                      0.5 * rd.air_density_kgpm3 * rd.cd * rd.frontal_area_m2, veh.wheel_radius_m,
                      rd.standstill_speed_mps)
        if backend not in ("auto", "numba", "numpy"):
            raise PhevcalError(f"unknown backend '{backend}'", channel="backend", fix="use auto, numba or numpy")
        self.backend = "numpy"
        if backend in ("auto", "numba"):
            if _kernel.HAVE_NUMBA:
                self.backend = "numba"
                self._tabs = _kernel.pack(veh)
                self._ptabs = _kernel.pack_post(veh)
                self._npost = len(_kernel.POST_COLS)
                self._pcol = {name: i for i, name in enumerate(_kernel.POST_COLS)}
                self._zeros = np.zeros(self.B)
            elif backend == "numba":
                raise PhevcalError("numba is not available", channel="backend", fix="pip install numba or use backend='numpy'")
        self.reset()

    # ------------------------------------------------------------------ state
    @property
    def state(self) -> PlantState:
        return self._state

    @state.setter
    def state(self, st: PlantState):
        self._state = st.copy()

    def _arr(self, x, name):
        a = np.asarray(x, dtype=float).reshape(-1)
        if a.size == 1:
            return np.full(self.B, float(a[0]))
        if a.size != self.B:
            raise PhevcalError(f"'{name}' has {a.size} values for a batch of {self.B}", channel=name,
                               fix=f"pass a scalar or an array of shape ({self.B},)")
        return a.copy()

    def reset(self, soc_frac=0.34, coolant_temp_c=90.0, ambient_temp_c=25.0, oil_temp_c=None) -> PlantState:
        B = self.B
        soc = self._arr(soc_frac, "soc_frac")
        if np.any((soc < 0) | (soc > 1)):
            raise PhevcalError("initial SOC outside 0..1", channel="soc_frac", fix="give SOC as a fraction, e.g. 0.34")
        tc = self._arr(coolant_temp_c, "coolant_temp_c")
        ta = self._arr(ambient_temp_c, "ambient_temp_c")
        to = tc.copy() if oil_temp_c is None else self._arr(oil_temp_c, "oil_temp_c")
        z = np.zeros(B)
        self._state = PlantState(time_s=z.copy(), soc_frac=soc, coolant_temp_c=tc, oil_temp_c=to, ambient_temp_c=ta,
                                 exhaust_temp_c=ta.copy(), intake_press_kpa=np.full(B, self._mvm.ambient_press_kpa),
                                 eng_on=np.zeros(B, bool), mode=np.zeros(B, np.int64),
                                 t_since_engine_start_s=np.full(B, NEVER_S), t_since_engine_stop_s=np.full(B, NEVER_S),
                                 t_since_mode_change_s=np.full(B, NEVER_S), n_engine_starts=np.zeros(B, np.int64),
                                 n_mode_changes=np.zeros(B, np.int64), fuel_used_g=z.copy(), distance_m=z.copy(),
                                 bat_current_a=z.copy())
        self.effects.reset()
        return self._state

    # ------------------------------------------------------------------ step
    def step(self, speed_mps, accel_mps2, p_bat_req_kw, mode_req=None, grade_rad=0.0, heat_fuel_gps=None) -> dict:
        """``heat_fuel_gps``: fuel burnt beyond the model's (g/s, scalar or (B,)) whose waste heat enters
        the engine's heat balance while it runs but which is not reported as fuel -- the hybrid plant's
        fuel correction of the previous step, when its coolant is heated by its corrected fuel."""
        veh, st, dt, B = self.veh, self._state, self.dt_s, self.B
        mvm, th = self._mvm, self._th
        em, bat = veh.engine_map, veh.battery
        v = self._arr(speed_mps, "speed_mps")
        a = self._arr(accel_mps2, "accel_mps2")
        p_req = self._arr(p_bat_req_kw, "p_bat_req_kw")
        if not np.isfinite(v.sum() + a.sum() + p_req.sum()):
            raise PhevcalError("non-finite plant input", channel="speed_mps/accel_mps2/p_bat_req_kw",
                               fix="pass finite numbers")
        # --- road load and the four modes (as road_load.wheel_demand)
        m_kg, crr_n, m_eff, aero, r_w, v_stand = self._road
        rolling = np.where(v > v_stand, crr_n, 0.0)
        if np.any(grade_rad):
            g = self._arr(grade_rad, "grade_rad")
            rolling = rolling * np.cos(g) + m_kg * veh.road.gravity_mps2 * np.sin(g)
        force = m_eff * a + rolling + aero * v * v
        ww = v / r_w
        t_w = force * r_w
        req = _mode_codes(mode_req, B)
        if self.backend == "numba":
            eta = veh.driveline.gear_efficiency_frac
            t_sh = np.where(t_w > 0, t_w / eta, t_w * eta)
            # fresh buffers every step: the outputs are views of them (no copies)
            of, ob, oi = np.empty((13, B)), np.empty((6, B), bool), np.empty(B, np.int64)
            _kernel.solve_modes(ww, t_sh, p_req, st.soc_frac, np.full(B, -1, np.int64) if req is None else req,
                                   *self._tabs, of, ob, oi)
            k = oi
            op = {name: of[i] for i, name in enumerate(_KERNEL_COLS)}
            op["feasible"] = ob[0]
            flags = {"engine": ob[1], "mg1": ob[2], "mg2": ob[3], "battery": ob[4]}
            denied = ob[5]
        else:
            r = solve_for_battery_power(veh, ww[:, None], t_w[:, None], p_req[:, None], ALL_MODES,
                                        soc_frac=st.soc_frac[:, None])
            k = best_mode(r)
            denied = np.zeros(B, bool)
            if req is not None:
                want = req >= 0
                if np.any(want):
                    rq = np.where(want, req, 0)
                    ok = np.take_along_axis(r["limits_ok"], rq[:, None], axis=1)[:, 0]
                    honour = want & ok
                    k = np.where(honour, rq, k)
                    denied = want & ~ok
            fl = r.pop("limit_flags")
            op = pick(r, k, 4)
            rows = np.arange(B)
            flags = {kk: vv[rows, k] if vv.ndim == 2 and vv.shape[1] == 4 else np.broadcast_to(vv, (B, 4))[rows, k]
                     for kk, vv in fl.items()}
        mode = k
        eng_on = mode != 0
        # --- clocks
        started = eng_on & ~st.eng_on
        stopped = ~eng_on & st.eng_on
        changed = mode != st.mode
        t_start = np.where(started, 0.0, st.t_since_engine_start_s + dt)
        t_stop = np.where(stopped, 0.0, st.t_since_engine_stop_s + dt)
        t_mode = np.where(changed, 0.0, st.t_since_mode_change_s + dt)
        s_e, t_e = op["eng_speed_rpm"], op["eng_torque_nm"]
        p_e = op["eng_power_kw"]
        p_bat = op["p_bat_kw"] + np.where(started, veh.engine.start_energy_kj / dt, 0.0)
        fuel_q = op["fuel_rate_gps"]
        t_int = th_mod.intake_temp_c(th, st.coolant_temp_c, st.ambient_temp_c)
        # --- effects
        eff = None
        if self.effects:
            s = {"time_s": st.time_s, "dt_s": dt, "veh_speed_mps": v, "accel_mps2": a, "eng_speed_rpm": s_e,
                 "eng_torque_nm": t_e, "eng_power_kw": p_e, "eng_on": eng_on, "coolant_temp_c": st.coolant_temp_c,
                 "oil_temp_c": st.oil_temp_c, "ambient_temp_c": st.ambient_temp_c, "intake_temp_c": t_int,
                 "soc_frac": st.soc_frac, "bat_current_a": st.bat_current_a, "bat_power_kw": p_bat,
                 "fuel_rate_gps": np.where(eng_on, fuel_q, 0.0), "t_since_engine_start_s": t_start,
                 "t_since_engine_stop_s": t_stop, "t_since_mode_change_s": t_mode, "mode": mode}
            if self.batch is None:
                s = {kk: (vv if isinstance(vv, float) else (bool(vv[0]) if vv.dtype == bool else
                          (int(vv[0]) if vv.dtype.kind == "i" else float(vv[0])))) for kk, vv in s.items()}
            eff = self.effects(s)
            loss = np.maximum(np.broadcast_to(np.asarray(eff["eng_torque_loss_nm"], float), (B,)), 0.0)
            if np.any(loss):
                fuel_q = np.where(eng_on, em.fuel_rate_gps(s_e, t_e + loss), 0.0)
            p_bat = p_bat + eff["elec_load_kw"]
        else:
            loss = 0.0
        tc, ta = st.coolant_temp_c, st.ambient_temp_c
        if self.backend == "numba":
            o = np.empty((self._npost, B))
            z = self._zeros
            if eff is None:
                lossv, fe, qe = z, z, z
            else:
                lossv = np.broadcast_to(np.asarray(loss, float), (B,)).astype(float)
                fe = np.broadcast_to(np.asarray(eff["fuel_rate_gps"], float), (B,)).astype(float)
                qe = np.broadcast_to(np.asarray(eff["coolant_heat_kw"], float), (B,)).astype(float)
            hfv = z if heat_fuel_gps is None else self._arr(heat_fuel_gps, "heat_fuel_gps")
            _kernel.post_step(dt, s_e, t_e, p_e, np.asarray(p_bat, float), fuel_q, eng_on, lossv, fe, qe, hfv,
                                 st.soc_frac, st.coolant_temp_c, st.oil_temp_c, st.ambient_temp_c, st.exhaust_temp_c,
                                 st.intake_press_kpa, *self._ptabs, o)
            c = self._pcol
            mv = {kk: o[c[kk]] for kk in ("intake_press_kpa", "exhaust_press_kpa", "throttle_air_gps",
                                                    "egr_flow_gps", "cyl_air_gps", "egr_valve_frac", "throttle_deg",
                                                    "lambda_ratio", "lambda_cmd", "vol_eff_frac", "boost_press_kpa")}
            fuel_q, fuel_d, fuel_a, fuel = (o[c[kk]] for kk in
                                            ("fuel_rate_q_gps", "fuel_rate_d_gps", "fuel_rate_a_gps", "fuel_rate_gps"))
            cur, u_term, soc = o[c["bat_current_a"]], o[c["bat_voltage_v"]], o[c["soc_frac"]]
            tc_new, to_new, t_exh = o[c["coolant_temp_c"]], o[c["oil_temp_c"]], o[c["exhaust_temp_c"]]
            egr_t = o[c["egr_temp_c"]]
            q_exh, q_rad, q_cab, q_conv, q_net = (o[c[kk]] for kk in ("q_exh_kw", "q_rad_kw", "q_cab_kw",
                                                                               "q_conv_kw", "q_net_kw"))
            spark, inj, vt, p_oil = (o[c[kk]] for kk in ("spark_adv_deg", "inj_timing_deg", "valve_timing_deg",
                                                                  "oil_press_kpa"))
            bat_short = o[c["bat_short"]] > 0.5
            t_max = o[c["t_max_nm"]]
            t_ind = t_e + lossv
        else:
            t_ind = t_e + loss
            t_max = em._wot(s_e)
            # --- engine mean-value model
            mv = mvm_mod.mvm_step(mvm, p_int_prev_kpa=st.intake_press_kpa, speed_rpm=s_e, torque_nm=t_ind,
                                  max_torque_nm=t_max, fuel_q_gps=fuel_q, eng_on=eng_on,
                                  coolant_temp_c=st.coolant_temp_c, ambient_temp_c=st.ambient_temp_c,
                                  intake_temp_c=t_int, dt_s=dt)
            fuel_d = mv["fuel_rate_d_gps"]
            fuel_a = 0.5 * (fuel_d + fuel_q)
            fuel = fuel_a
            if eff is not None:
                fuel = np.where(eng_on, np.maximum(fuel_a + eff["fuel_rate_gps"], 0.0), 0.0)
            # --- battery (Eq. 21)
            u_oc = bat._ocv(st.soc_frac)
            r_int = np.where(p_bat >= 0, bat._rd(st.soc_frac), bat._rc(st.soc_frac))
            disc = u_oc * u_oc - 4.0 * r_int * p_bat * 1000.0
            bat_short = disc < 0
            cur = (u_oc - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * r_int)
            u_term = u_oc - cur * r_int
            soc = st.soc_frac - cur * dt / (3600.0 * bat.capacity_ah)
            # --- thermal (Eq. 10) and oil
            hf = 0.0 if heat_fuel_gps is None else np.where(eng_on, self._arr(heat_fuel_gps, "heat_fuel_gps"), 0.0)
            waste = np.maximum((fuel + hf) * mvm.lhv_kj_per_g - p_e, 0.0)
            tc, ta = st.coolant_temp_c, st.ambient_temp_c
            q_exh = th.exhaust_heat_frac * waste
            q_rad = th_mod.radiator_heat_kw(th, tc, ta)
            q_cab = th_mod.cabin_heat_kw(th, tc, ta)
            q_conv = th.convection_ua_kw_per_k * (tc - ta)
            q_eff = 0.0 if eff is None else eff["coolant_heat_kw"]
            q_net = waste - (q_exh + q_rad + q_cab + q_conv) + q_eff
            tc_new = tc + dt * q_net / self._cap
            to = st.oil_temp_c
            to_new = to + dt * ((th.oil_coolant_ua_kw_per_k * (tc - to) + th.oil_friction_heat_frac * waste
                                 - th.oil_ambient_ua_kw_per_k * (to - ta)) / th.oil_heat_capacity_kj_per_k)
            t_exh_tgt = th_mod.exhaust_temp_target_c(th, p_e, em.max_power_kw, eng_on, ta)
            t_exh = t_exh_tgt + (st.exhaust_temp_c - t_exh_tgt) * np.exp(
                -dt / np.where(eng_on, th.exhaust_temp_tau_s, th.exhaust_cooldown_tau_s))
            # --- ECU schedules
            ecu = veh.ecu
            load = np.minimum(t_ind / np.maximum(t_max, 1.0), 1.0)
            krpm = s_e / 1000.0
            spark = np.where(eng_on, ecu.spark_adv_base_deg + ecu.spark_adv_part_load_deg * (1.0 - load)
                             - np.where(tc < 40.0, ecu.spark_cold_retard_deg, 0.0), 0.0)
            inj = np.where(eng_on, ecu.inj_timing_base_deg + ecu.inj_timing_per_krpm_deg * krpm, 0.0)
            vt = np.where(eng_on, ecu.valve_timing_max_deg * 4.0 * load * (1.0 - load), 0.0)
            p_oil = np.where(eng_on, (ecu.oil_press_idle_kpa + ecu.oil_press_per_krpm_kpa * krpm)
                             * (1.0 - 0.003 * np.clip(to - 40.0, -60.0, 80.0)), 0.0)
            egr_t = np.where(eng_on, th_mod.egr_temp_c(th, t_exh, tc), ta)
        # --- limits and bookkeeping
        soc_bad = (soc < bat.soc_min_frac) | (soc > bat.soc_max_frac)
        violation = (flags["engine"] | flags["mg1"] | flags["mg2"] | flags["battery"] | soc_bad | bat_short
                     | (eng_on & (t_ind > t_max + 1e-6)))
        mode_changed = changed
        # the state owns its arrays: a caller changing an output in place cannot change the plant
        new = PlantState(time_s=st.time_s + dt, soc_frac=soc.copy(), coolant_temp_c=tc_new.copy(),
                         oil_temp_c=to_new.copy(), ambient_temp_c=ta, exhaust_temp_c=t_exh.copy(),
                         intake_press_kpa=mv["intake_press_kpa"].copy(), eng_on=eng_on.copy(), mode=mode.copy(),
                         t_since_engine_start_s=t_start.copy(), t_since_engine_stop_s=t_stop.copy(),
                         t_since_mode_change_s=t_mode.copy(), n_engine_starts=st.n_engine_starts + started,
                         n_mode_changes=st.n_mode_changes + mode_changed, fuel_used_g=st.fuel_used_g + fuel * dt,
                         distance_m=st.distance_m + v * dt, bat_current_a=cur.copy())
        self._state = new
        out = {
            "time_s": st.time_s.copy(), "veh_speed_mps": v, "accel_mps2": a, "ambient_temp_c": ta.copy(),
            "eng_speed_rpm": s_e, "eng_torque_cmd_nm": t_e, "eng_torque_nm": t_e, "throttle_deg": mv["throttle_deg"],
            "spark_adv_deg": spark, "inj_timing_deg": inj, "egr_valve_frac": mv["egr_valve_frac"],
            "valve_timing_deg": vt, "lambda_ratio": mv["lambda_ratio"], "intake_press_kpa": mv["intake_press_kpa"],
            "exhaust_press_kpa": mv["exhaust_press_kpa"], "intake_temp_c": t_int, "exhaust_temp_c": t_exh,
            "egr_temp_c": egr_t,
            "throttle_air_gps": mv["throttle_air_gps"], "egr_flow_gps": mv["egr_flow_gps"],
            "cyl_air_gps": mv["cyl_air_gps"], "vol_eff_frac": mv["vol_eff_frac"], "coolant_temp_c": tc_new,
            "oil_temp_c": to_new, "oil_press_kpa": p_oil, "fuel_rate_gps": fuel,
            "gen_speed_rpm": op["gen_speed_rpm"], "gen_torque_nm": op["gen_torque_nm"],
            "mot_speed_rpm": op["mot_speed_rpm"], "mot_torque_nm": op["mot_torque_nm"],
            "bat_voltage_v": u_term, "bat_current_a": cur, "soc_frac": soc,
            "clutch_s1": S1[mode].astype(float), "clutch_s2": S2[mode].astype(float),
            # model-internal extras
            "fuel_rate_q_gps": fuel_q, "fuel_rate_d_gps": fuel_d, "fuel_rate_a_gps": fuel_a,
            "eng_power_kw": p_e, "mot_power_kw": op["mot_power_kw"], "gen_power_kw": op["gen_power_kw"],
            "bat_power_kw": p_bat, "p_bat_req_kw": p_req, "demand_power_kw": force * v / 1000.0,
            "unmet_power_kw": op["unmet_power_kw"], "brake_power_kw": op["brake_power_kw"], "mode": mode,
            "eng_on": eng_on, "limit_violation": violation, "mode_req_denied": denied,
            "limit_engine": flags["engine"], "limit_mg1": flags["mg1"],
            "limit_mg2": flags["mg2"], "limit_battery": flags["battery"] | bat_short,
            "limit_soc": soc_bad, "eng_torque_loss_nm": np.broadcast_to(np.asarray(loss, float), (B,)),
            "lambda_cmd": mv["lambda_cmd"], "boost_press_kpa": mv["boost_press_kpa"],
            "q_exh_kw": q_exh, "q_rad_kw": q_rad, "q_cab_kw": q_cab, "q_conv_kw": q_conv, "q_net_kw": q_net,
            "t_since_engine_start_s": t_start, "t_since_engine_stop_s": t_stop, "t_since_mode_change_s": t_mode,
        }
        if self.batch is None:  # plain Python scalars (float; int for mode; bool for flags)
            fk = [kk for kk in out if kk not in _NON_FLOAT]
            res = dict(zip(fk, np.concatenate([np.ravel(out[kk]) for kk in fk]).astype(float).tolist()))
            res["mode"] = int(mode[0])
            for kk in _NON_FLOAT[1:]:
                res[kk] = bool(np.ravel(out[kk])[0])
            return {kk: res[kk] for kk in out}
        return out


_KERNEL_COLS = ("eng_speed_rpm", "eng_torque_nm", "eng_power_kw", "gen_speed_rpm", "gen_torque_nm", "gen_power_kw",
                "mot_speed_rpm", "mot_torque_nm", "mot_power_kw", "p_bat_kw", "unmet_power_kw", "brake_power_kw",
                "fuel_rate_gps")
_NON_FLOAT = ("mode", "eng_on", "limit_violation", "mode_req_denied", "limit_engine", "limit_mg1", "limit_mg2",
              "limit_battery", "limit_soc")
