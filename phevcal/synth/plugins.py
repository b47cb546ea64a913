"""Loading undeclared-effect plug-ins: ``--effect package.module:callable`` (or ``file.py:callable``).

An *effect* is a callable ``effect(s: dict) -> dict`` called once per plant step with the true
vehicle's state and signals (keys of docs/CONTRACTS.md "effects": ``time_s, dt_s,
veh_speed_mps, accel_mps2, eng_speed_rpm, eng_torque_nm, eng_power_kw, eng_on, coolant_temp_c,
oil_temp_c, ambient_temp_c, intake_temp_c, soc_frac, bat_current_a, bat_power_kw,
fuel_rate_gps`` (before effects), ``t_since_engine_start_s, t_since_engine_stop_s,
t_since_mode_change_s, mode``); it returns any of ``fuel_rate_gps`` (g/s, added while the engine
runs), ``coolant_heat_kw`` (kW into the coolant), ``elec_load_kw`` (kW drawn from the battery),
``eng_torque_loss_nm`` (N·m of extra friction). Missing keys mean 0. An effect with state is a
class instance; its optional ``reset()`` is called before every drive.

What a spec may name:

* an effect itself: a callable taking one positional argument (the state dict);
* a *factory*: a class, or a callable whose parameters are all keyword/optional; it is called
  with the ``key=value`` arguments given for it (``--effect-arg``) and must return an effect.

A bare name (no ``:``) is looked up among installed entry points of the group
``phevcal.effects`` (``[project.entry-points."phevcal.effects"] name = "pkg.mod:callable"``).

Values of ``key=value`` arguments are read as JSON when they parse (numbers, booleans, lists),
else as strings.

The loader itself lives in :mod:`phevcal.physics.effects` (one implementation for the plant and the
dyno; synth is downstream of physics); this module re-exports it under its historical names.
"""

from __future__ import annotations

from phevcal.physics.effects import (  # noqa: F401
    EFFECT_KEYS,
    ENTRY_POINT_GROUP,
    NamedEffect,
    _entry_points,
    _import_target,
    _is_factory,
    load_effect,
    load_effects,
    parse_effect_args,
)
