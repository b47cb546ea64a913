"""The canonical channel table of a dataset (see docs/CHANNELS.md).

Each channel: name, unit (a canonical unit known to ``phevcal.units``), physical range used by
validation, and meaning. Only ``time_s`` and ``veh_speed_mps`` are needed by every stage; each
stage states the others it needs in ``REQUIRED_FOR``.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Channel:
    name: str
    unit: str
    lo: float
    hi: float
    meaning: str
    symbol: str = ""


CHANNELS: dict[str, Channel] = {c.name: c for c in [
    Channel("time_s", "s", 0.0, 1e6, "time since the start of the test, strictly increasing", "t"),
    Channel("veh_speed_mps", "m/s", -1.0, 80.0, "vehicle (roller) speed", "v"),
    Channel("ambient_temp_c", "degC", -40.0, 60.0, "test-cell air temperature", "T_0"),
    Channel("eng_speed_rpm", "rpm", -50.0, 9000.0, "engine speed", "ω_ICE"),
    Channel("eng_torque_cmd_nm", "Nm", -100.0, 500.0, "engine torque command", "T_ICE^cmd"),
    Channel("eng_torque_nm", "Nm", -100.0, 500.0, "engine brake torque (ECU estimate)", "T_ICE"),
    Channel("throttle_deg", "deg", -5.0, 95.0, "throttle position", "θ"),
    Channel("spark_adv_deg", "deg", -30.0, 70.0, "spark advance", "SA"),
    Channel("inj_timing_deg", "deg", -720.0, 720.0, "fuel injection timing", "C_f"),
    Channel("egr_valve_frac", "frac", -0.01, 1.01, "EGR valve opening", "EGR_vp"),
    Channel("valve_timing_deg", "deg", -90.0, 90.0, "cam phasing", "VT"),
    Channel("lambda_ratio", "-", 0.0, 10.0, "air-fuel equivalence ratio", "λ"),
    Channel("intake_press_kpa", "kPa", 0.0, 400.0, "intake manifold pressure", "p_int"),
    Channel("exhaust_press_kpa", "kPa", 0.0, 600.0, "exhaust manifold pressure", "p_exh"),
    Channel("intake_temp_c", "degC", -40.0, 150.0, "intake manifold temperature", "T_int"),
    Channel("exhaust_temp_c", "degC", -40.0, 1100.0, "exhaust temperature", "T_exh"),
    Channel("egr_temp_c", "degC", -40.0, 900.0, "EGR gas temperature", "T_EGR"),
    Channel("throttle_air_gps", "g/s", -1.0, 400.0, "air mass flow through the throttle", "ṁ_at"),
    Channel("egr_flow_gps", "g/s", -1.0, 200.0, "EGR mass flow", "ṁ_EGR"),
    Channel("cyl_air_gps", "g/s", -1.0, 500.0, "cylinder air charge flow", "ṁ_ac"),
    Channel("vol_eff_frac", "-", 0.0, 1.5, "volumetric efficiency", "η_vol"),
    Channel("coolant_temp_c", "degC", -40.0, 130.0, "engine coolant temperature", "T_ICE^c"),
    Channel("oil_temp_c", "degC", -40.0, 160.0, "oil temperature", "T_oil"),
    Channel("oil_press_kpa", "kPa", 0.0, 1000.0, "oil pressure", "p_oil"),
    Channel("fuel_rate_gps", "g/s", -0.5, 30.0, "measured fuel mass flow", "ṁ_fuel^r"),
    Channel("gen_speed_rpm", "rpm", -12000.0, 12000.0, "generator (MG1, P1) speed", "ω_gen"),
    Channel("gen_torque_nm", "Nm", -400.0, 400.0, "generator torque", "T_gen"),
    Channel("mot_speed_rpm", "rpm", -12000.0, 12000.0, "drive motor (MG2, P3) speed", "ω_mot"),
    Channel("mot_torque_nm", "Nm", -500.0, 500.0, "drive motor torque", "T_mot"),
    Channel("bat_voltage_v", "V", 0.0, 1000.0, "battery terminal voltage", "U"),
    Channel("bat_current_a", "A", -1000.0, 1000.0, "battery current, positive when discharging", "I"),
    Channel("soc_frac", "frac", -0.01, 1.01, "battery state of charge", "SOC"),
    Channel("clutch_s1", "0/1", -0.01, 1.01, "shifting drum S1 state", "S_1"),
    Channel("clutch_s2", "0/1", -0.01, 1.01, "shifting drum S2 state", "S_2"),
]}

# Channels every stage needs.
REQUIRED_ALWAYS = ("time_s", "veh_speed_mps")

# Channels each stage needs beyond REQUIRED_ALWAYS (stages may refine this list).
REQUIRED_FOR: dict[str, tuple[str, ...]] = {
    "ingest": (),
    "calibrate": ("fuel_rate_gps", "eng_speed_rpm", "eng_torque_nm", "coolant_temp_c"),
    "select-features": ("fuel_rate_gps", "coolant_temp_c", "eng_speed_rpm", "eng_torque_nm"),
    "fit-residual": ("fuel_rate_gps", "coolant_temp_c", "eng_speed_rpm", "eng_torque_nm"),
    "diagnose": ("fuel_rate_gps",),
    "train-agent": (),
    "evaluate": (),
}
