"""The strategy comparison (Table 5), the reward sweep (Table 4) and the disturbance test (Table 6).

Every strategy drives the same cycle on the same plant (``PlantHandle.make``) from the same start
(initial SOC, coolant and ambient temperature) and is scored by ``metrics.score_trace``.

* ``dp``: DP on the plant's quasi-static representation (SOC the only state, coolant warm,
  final SOC >= target), replayed in closed loop on the plant.
* ``ecms``: constant lambda; by default the *offline-optimal constant lambda* of this cycle (the
  charge-sustaining one, found on the quasi-static model with the cycle known: a batched sweep of
  lambda over [0.3, 3] and linear interpolation of the final SOC to the target).
* ``a-ecms``: PI lambda, (lambda0, Kp, Ki) tuned on the training cycle (aecms.tune) unless given.
* ``rb``: the OEM rule-based strategy (phevcal.control.rule_based).
* ``rl-ecms`` / ``rl``: trained agents (one record per seed), deterministic policy.
"""

from __future__ import annotations

import numpy as np

from phevcal.control import _vehicle as V
from phevcal.control.aecms import AECMSController, tune
from phevcal.control.ecms import battery_power_grid_kw
from phevcal.control.strategies import DPController, ECMSController, RuleBasedAdapter
from phevcal.errors import PhevcalError
from phevcal.evaluate import metrics as M
from phevcal.evaluate.rollout import cycle_steps, default_demand_fn, rollout

STRATEGIES = ("dp", "rl-ecms", "rl", "a-ecms", "rb", "ecms")
DETERMINISTIC = ("dp", "a-ecms", "rb", "ecms")


def parse_strategies(text: str) -> list[str]:
    out = [s.strip().lower() for s in text.split(",") if s.strip()]
    bad = [s for s in out if s not in STRATEGIES]
    if bad or not out:
        raise PhevcalError(f"unknown strategy {bad or text!r}", channel="--strategies",
                           fix=f"use a comma-separated subset of {','.join(STRATEGIES)}")
    return out


def simulate_ecms_batch(ctrl, speed, accel, soc0_frac, batch, dt_s=1.0):
    """Run a vectorised ECMS-type controller on the quasi-static model: (fuel_g (B,), soc_end (B,))."""
    soc = np.full(batch, float(soc0_frac))
    fuel = np.zeros(batch)
    ctrl.reset()
    for k in range(speed.size):
        obs = {"t_index": k, "veh_speed_mps": np.full(batch, speed[k]), "accel_mps2": np.full(batch, accel[k]),
               "soc_frac": soc}
        ctrl.act(obs)
        fuel += ctrl.last["fuel_rate_gps"] * dt_s
        soc = soc + ctrl.last["soc_dot_per_s"] * dt_s
    return fuel, soc


def optimal_constant_lambda(veh, speed, accel, *, soc0_frac, soc_target_frac, dt_s=1.0, candidates=None,
                            lambdas=None, grid=None, refine_rounds=2, refine_points=12, cycle_candidates=None):
    """Offline-optimal constant lambda: the smallest lambda whose quasi-static run ends at or above the
    target SOC (the final SOC grows with lambda). A batched sweep, then ``refine_rounds`` batched sweeps
    of ``refine_points`` inside the bracket."""
    lams = np.linspace(0.3, 3.0, 28) if lambdas is None else np.asarray(lambdas, float)
    sweep = []

    def run(ls):
        ctrl = ECMSController(veh, ls, dt_s=dt_s, candidates=candidates, p_bat_grid_kw=grid,
                              cycle_candidates=cycle_candidates)
        f, s = simulate_ecms_batch(ctrl, speed, accel, soc0_frac, ls.size, dt_s)
        sweep.extend(_sweep(ls, f, s))
        return f, s

    fuel, soc_end = run(lams)
    above = soc_end >= soc_target_frac
    if not above.any() or above[0]:
        lam = float(lams[-1] if not above.any() else lams[0])
        return {"lambda": lam, "in_range": bool(0.5 <= lam <= 2.0), "bracketed": False,
                "final_soc_frac": float(soc_end[-1] if not above.any() else soc_end[0]), "sweep": sweep}
    j = int(np.argmax(above))
    lo, hi, s_hi = lams[j - 1], lams[j], soc_end[j]
    for _ in range(refine_rounds):
        ls = np.linspace(lo, hi, refine_points + 2)[1:-1]
        _, s = run(ls)
        ab = s >= soc_target_frac
        if ab.any():
            i = int(np.argmax(ab))
            hi, s_hi = ls[i], s[i]
            lo = ls[i - 1] if i > 0 else lo
        else:
            lo = ls[-1]
    return {"lambda": float(hi), "in_range": bool(0.5 <= hi <= 2.0), "bracketed": True,
            "final_soc_frac": float(s_hi), "bracket": [float(lo), float(hi)], "sweep": sweep}


def _sweep(l, f, s):
    return [{"lambda": float(a), "fuel_g": float(b), "final_soc_frac": float(c)} for a, b, c in zip(l, f, s)]


def scoring_for(veh, soc_ref_frac) -> M.Scoring:
    return M.Scoring(capacity_ah=V.capacity_ah(veh), nominal_voltage_v=V.nominal_voltage_v(veh),
                     eta_ref=V.eta_ref(veh), soc_ref_frac=soc_ref_frac)


def tune_aecms(handle, cycle_name, *, soc0_frac, soc_target_frac, dt_s=1.0, n_lam0=7, kp_values=None, ki_values=None):
    from phevcal.cycles import load_cycle
    cyc = load_cycle(cycle_name)
    v, a = cycle_steps(cyc, dt_s)
    sc = scoring_for(handle.veh, soc_target_frac)

    cc = handle.cycle_candidates(v, a, soc_nominal_frac=soc_target_frac, dt_s=dt_s)

    def sim(ctrl, soc0):
        return simulate_ecms_batch(ctrl, v, a, soc0, ctrl.pi.lam0.size if ctrl.pi.lam0.size > 1 else 1, dt_s)

    def score(fuel_g, soc_end):
        return np.array([M.soc_corrected_fuel_g(f, s, soc_target_frac, capacity_ah=sc.capacity_ah,
                                                nominal_voltage_v=sc.nominal_voltage_v, eta_ref=sc.eta_ref)
                         for f, s in zip(fuel_g, soc_end)])
    res = tune(handle.veh, v, a, soc0_frac=soc0_frac, soc_ref_frac=soc_target_frac, dt_s=dt_s, n_lam0=n_lam0,
               kp_values=kp_values, ki_values=ki_values, simulate=sim, score=score, cycle_candidates=cc)
    res["cycle"] = cyc.name
    return res


def _record(strategy, cycle, seed, trace, *, dt_s, distance_km, sc, extra=None):
    r = {"strategy": strategy, "cycle": cycle, "seed": seed}
    r.update(M.score_trace(trace, dt_s=dt_s, distance_km=distance_km, sc=sc))
    soc = np.asarray(trace["soc_frac"], float)
    hit = np.flatnonzero(soc <= sc.soc_ref_frac + 0.005)
    if hit.size and soc[0] > sc.soc_ref_frac + 0.005:
        r["_cd_index"] = int(hit[0])
    if extra:
        r.update(extra)
    return r


def _trace_from_env(env):
    """The per-plant-step trace an environment recorded, with the same keys as ``rollout``'s, plus
    what the agent commanded at each step (``lambda`` for RL-ECMS, ``p_eng_req_kw`` for conventional RL)."""
    from phevcal.evaluate.rollout import TRACE_KEYS
    out = {}
    for k in TRACE_KEYS + ("lambda", "p_eng_req_kw"):
        if not any(k in o for o in env.trace):
            continue
        vals = [o.get(k) for o in env.trace]
        out[k] = np.asarray([np.nan if x is None else float(np.asarray(x, float).reshape(-1)[0]) for x in vals])
    return out


# The per-step trajectories evaluate returns (Fig. 18, Fig. 20): channel -> values, one per plant step.
TRAJECTORY_CHANNELS = ("veh_speed_mps", "soc_frac", "coolant_temp_c", "fuel_rate_gps", "lambda", "eng_power_kw",
                       "mot_power_kw", "gen_power_kw", "bat_power_kw", "eng_speed_rpm", "eng_torque_nm", "mode",
                       "eng_on", "p_eng_req_kw")
# strategies whose decision is an equivalence factor: only these carry ``lambda``
LAMBDA_STRATEGIES = ("ecms", "a-ecms", "rl-ecms")


def _clean(x):
    x = float(x)
    return round(x, 6) if np.isfinite(x) else None


def trajectory(rec: dict, trace: dict, speed_mps, dt_s: float) -> dict:
    """One run's trajectory: {strategy, seed, cycle, ..., dt_s, n_steps, channels: {name: [per step]}}.

    ``time_s`` is each plant step's start (k * dt_s), ``veh_speed_mps`` the step's speed (the cycle's
    trapezoidal mean); every other channel is the plant output of that step (SOC and coolant at its
    end). ``lambda`` is kept only for the strategies that have an equivalence factor (ECMS, A-ECMS,
    RL-ECMS); a channel the plant does not report is left out, never filled in.
    """
    n = int(np.asarray(speed_mps).size)
    ch: dict = {"time_s": [round(k * dt_s, 6) for k in range(n)],
                "veh_speed_mps": [_clean(x) for x in np.asarray(speed_mps, float)]}
    for key in TRAJECTORY_CHANNELS:
        if key == "veh_speed_mps" or key not in trace:
            continue
        if key == "lambda" and rec["strategy"] not in LAMBDA_STRATEGIES:
            continue
        arr = np.asarray(trace[key], dtype=float)
        arr = arr.reshape(arr.shape[0], -1)[:, 0] if arr.ndim > 1 else arr.reshape(-1)
        if arr.size != n or not np.isfinite(arr).any():
            continue
        ch[key] = [_clean(x) for x in arr]
    meta = {k: rec.get(k) for k in ("strategy", "cycle", "seed", "tau", "agent", "disturbance_pct")}
    return {**meta, "dt_s": dt_s, "n_steps": n, "channels": ch}


def run_agent(policy, handle, speed, accel, demand, *, soc0_frac, soc_target_frac, coolant0_c, ambient_c, dt_s,
              disturbance_pct=0.0, noise_seed=0, on_step=None):
    """Drive the cycle with a trained agent (deterministic); ``on_step(steps_done, n_steps)`` after each decision."""
    from phevcal.env.envs import ConventionalRLEnv, ObservationNoise, RLECMSEnv
    cfg = policy.manifest["config"]
    cls = RLECMSEnv if policy.manifest["strategy"] == "rl-ecms" else ConventionalRLEnv
    env = cls(handle.make(dt_s), handle.veh, speed, accel, demand_kw=demand, soc_target_frac=soc_target_frac,
              tau=cfg["tau"], decision_s=cfg["decision_s"], candidates=handle.candidates, record=True,
              reward_scale=cfg.get("reward_scale", 10.0),
              soc_dot=handle.soc_dot, power_feasible=handle.power_feasible,
              coolant0_c=coolant0_c, ambient_c=ambient_c)
    if policy.manifest["observation_dim"] != env.observation_space.shape[0]:
        raise PhevcalError("agent's observation size differs from this environment's", channel="observation",
                           fix="retrain the agent with this version of phevcal")
    wrapped = ObservationNoise(env, disturbance_pct, seed=noise_seed) if disturbance_pct > 0 else env
    obs, _ = wrapped.reset(options={"soc0_frac": soc0_frac})
    acts = []
    while True:
        a = policy(obs)
        acts.append(float(np.asarray(a).reshape(-1)[0]))
        obs, _, term, trunc, _ = wrapped.step(a)
        if on_step is not None:
            on_step(env.k, env.n)
        if term or trunc:
            break
    tr = _trace_from_env(env)
    tr["action"] = np.asarray(acts)
    return tr


def evaluate(handle, cycle_name, strategies, *, soc0_frac=0.34, soc_target_frac=0.34, coolant0_c=90.0,
             ambient_c=25.0, dt_s=1.0, agents=None, disturbances=(), lam_ecms=None, aecms_params=None,
             train_cycle="nedc", dp_soc_step_frac=0.001, dp_controls=161, dp_soc_band_frac=None, noise_seed=0,
             log=None, dp_start_cost_g=None, progress=None):
    """Run every strategy; return {"results": [...], "summary": [...], "meta": {...}, "trajectories": [...]}.

    ``trajectories`` holds one entry per result record, in the same order (see ``trajectory``): the
    per-step traces the scores were computed from (the charge-sustaining reference runs of a
    charge-depleting start are not included).

    ``progress(what, steps_done, n_steps)`` is called as each run drives the cycle (``what`` names the
    run, e.g. ``"[3/7] rl-ecms seed 0"``, and what it is doing) -- the CLI draws it as a progress bar."""
    from phevcal.cycles import load_cycle
    log = log or (lambda m: None)
    veh = handle.veh
    lo, hi = V.soc_limits(veh)
    for name, val in (("initial SOC", soc0_frac), ("target SOC", soc_target_frac)):
        if not lo <= val <= hi:
            raise PhevcalError(f"{name} {val} outside the battery's SOC window [{lo}, {hi}]", channel="--soc0",
                               fix=f"give a fraction within [{lo}, {hi}]")
    cyc = load_cycle(cycle_name)
    v, a = cycle_steps(cyc, dt_s)
    demand = (handle.demand_fn or default_demand_fn(veh))(v, a)
    dist_km = float(np.sum(v) * dt_s / 1000.0)
    sc = scoring_for(veh, soc_target_frac)
    grid = battery_power_grid_kw(veh)
    cc = handle.cycle_candidates(v, a, p_bat_grid_kw=grid, soc_nominal_frac=soc0_frac, dt_s=dt_s)
    meta = {"plant": handle.identity(), "cycle": cyc.name, "distance_km": dist_km, "dt_s": dt_s,
            "soc0_frac": soc0_frac, "soc_target_frac": soc_target_frac, "coolant0_c": coolant0_c,
            "ambient_c": ambient_c, "eta_ref": sc.eta_ref,
            "soc_correction": "fuel_corr_g = fuel_g + (soc_ref - soc_end) * Q_Ah * U_nom_V * 3600 / (eta_ref * LHV_Jpg)"}
    results = []
    trajs: list[dict] = []

    def add(rec, trace):
        results.append(rec)
        trajs.append(trajectory(rec, trace, v, dt_s))
        return rec

    n_runs = sum(len((agents or {}).get(s) or []) * (1 + len(disturbances)) if s in ("rl-ecms", "rl") else 1
                 for s in strategies)
    n_steps = int(v.size)

    def tell(what):
        if progress is not None:
            progress(f"[{min(len(results) + 1, n_runs)}/{n_runs}] {what}", 0, n_steps)

    def stepper(what):
        """on_step for run_agent: (steps done, n) -> progress."""
        if progress is None:
            return None
        label = f"[{min(len(results) + 1, n_runs)}/{n_runs}] {what}"
        return lambda done, n: progress(label, int(done), n_steps)

    def plant_run(ctrl, what):
        cb = stepper(f"{what}: driving {cyc.name}")
        return rollout(handle.make(dt_s), ctrl, v, a, soc0_frac=soc0_frac, coolant0_c=coolant0_c,
                       ambient_c=ambient_c, demand_kw=demand,
                       on_step=None if cb is None else (lambda k, obs, out: cb(k + 1, n_steps)))

    for strat in strategies:
        if strat == "dp":
            from phevcal.control import dp
            log(f"dp: solving on {cyc.name} (SOC step {dp_soc_step_frac}, {dp_controls} controls)")
            tell("dp: solving the dynamic programme")
            bounds = None
            if dp_soc_band_frac is not None:   # DP's SOC grid limited to a band around the start/target SOC
                bounds = (max(lo, min(soc0_frac, soc_target_frac) - dp_soc_band_frac),
                          min(hi, max(soc0_frac, soc_target_frac) + dp_soc_band_frac))
            start_g = dp.start_cost_g(veh) if dp_start_cost_g == "auto" else dp_start_cost_g
            sol = dp.solve(veh, v, a, dt_s=dt_s, soc0_frac=soc0_frac, soc_target_frac=soc_target_frac,
                           soc_bounds=bounds,
                           soc_step_frac=dp_soc_step_frac, n_controls=dp_controls, candidates=handle.candidates,
                           soc_dot=handle.soc_dot, start_cost_g=start_g)
            tr = plant_run(DPController(sol), "dp")
            add(_record("dp", cyc.name, None, tr, dt_s=dt_s, distance_km=dist_km, sc=sc,
                        extra={"dp_quasi_static_fuel_g": sol.fuel_from(soc0_frac), "dp_kernel_wall_s": sol.wall_s,
                               "dp_start_cost_g": start_g}),
                tr)
        elif strat == "ecms":
            if lam_ecms is None:
                tell("ecms: offline-optimal constant λ")
                oc = optimal_constant_lambda(veh, v, a, soc0_frac=soc0_frac, soc_target_frac=soc_target_frac,
                                             dt_s=dt_s, candidates=handle.candidates, grid=grid,
                                             cycle_candidates=cc)
                lam, extra = oc["lambda"], {"lambda": oc["lambda"], "lambda_source": "offline-optimal constant",
                                            "lambda_in_range": oc["in_range"]}
            else:
                lam, extra = float(lam_ecms), {"lambda": float(lam_ecms), "lambda_source": "given"}
            log(f"ecms: lambda = {lam:.3f}")
            tr = plant_run(ECMSController(veh, lam, dt_s=dt_s, candidates=handle.candidates, p_bat_grid_kw=grid,
                                          cycle_candidates=cc), "ecms")
            add(_record("ecms", cyc.name, None, tr, dt_s=dt_s, distance_km=dist_km, sc=sc, extra=extra), tr)
        elif strat == "a-ecms":
            if aecms_params is None:
                log(f"a-ecms: tuning (lambda0, Kp, Ki) on {train_cycle}")
                tell(f"a-ecms: tuning (λ0, Kp, Ki) on {train_cycle}")
                tp = tune_aecms(handle, train_cycle, soc0_frac=soc_target_frac, soc_target_frac=soc_target_frac,
                                dt_s=dt_s)
                params = {k: tp[k] for k in ("lam0", "kp", "ki")}
                src = f"tuned on {tp['cycle']} ({tp['n_configs']} configs, {tp['n_admissible']} admissible)"
            else:
                params, src = dict(aecms_params), "given"
            ctrl = AECMSController(veh, params["lam0"], params["kp"], params["ki"], soc_ref_frac=soc_target_frac,
                                   dt_s=dt_s, candidates=handle.candidates, p_bat_grid_kw=grid, cycle_candidates=cc)
            tr = plant_run(ctrl, "a-ecms")
            add(_record("a-ecms", cyc.name, None, tr, dt_s=dt_s, distance_km=dist_km, sc=sc,
                        extra={"aecms": params, "aecms_source": src}), tr)
        elif strat == "rb":
            tr = plant_run(RuleBasedAdapter(veh, dt_s=dt_s, soc_target_frac=soc_target_frac), "rb")
            add(_record("rb", cyc.name, None, tr, dt_s=dt_s, distance_km=dist_km, sc=sc), tr)
        else:  # rl-ecms / rl
            pols = (agents or {}).get(strat) or []
            if not pols:
                raise PhevcalError(f"no trained '{strat}' agent for plant '{handle.ref}'", channel="--strategies",
                                   fix=f"train one: phevcal train-agent --plant {handle.ref} --strategy {strat}, "
                                       "or pass --agent NAME")
            for pol in pols:
                seed = pol.manifest["config"]["seed"]
                kw = dict(soc0_frac=soc0_frac, soc_target_frac=soc_target_frac, coolant0_c=coolant0_c,
                          ambient_c=ambient_c, dt_s=dt_s)
                log(f"{strat}: agent seed {seed}")
                tr0 = run_agent(pol, handle, v, a, demand, on_step=stepper(f"{strat} seed {seed}: driving {cyc.name}"),
                                **kw)
                base = _record(strat, cyc.name, seed, tr0, dt_s=dt_s, distance_km=dist_km, sc=sc,
                               extra={"agent": pol.manifest.get("ref"), "tau": pol.manifest["config"]["tau"]})
                add(base, tr0)
                for pct in disturbances:
                    trd = run_agent(pol, handle, v, a, demand, disturbance_pct=float(pct), noise_seed=noise_seed,
                                    on_step=stepper(f"{strat} seed {seed}, {float(pct):g} % state noise"), **kw)
                    rec = _record(strat, cyc.name, seed, trd, dt_s=dt_s, distance_km=dist_km, sc=sc,
                                  extra={"agent": pol.manifest.get("ref"), "tau": pol.manifest["config"]["tau"],
                                         "disturbance_pct": float(pct), "noise_seed": noise_seed})
                    rec["ice_power_fluctuation_pct"] = M.ice_power_fluctuation_pct(trd["eng_power_kw"],
                                                                                   tr0["eng_power_kw"])
                    rec["fuel_change_pct"] = 100.0 * (rec["fuel_l"] - base["fuel_l"]) / base["fuel_l"] \
                        if base["fuel_l"] > 0 else None
                    add(rec, trd)
    if soc0_frac > soc_target_frac + 0.005:
        # charge-depleting start: SAE J2841-style utility-factor weighting with a charge-sustaining run of
        # the same strategy from the target SOC (fuel corrected to the target) -- see _uf_weight
        log("charge-depleting start: charge-sustaining runs from the target SOC for the UF-weighted figure")
        cs = evaluate(handle, cycle_name, strategies, soc0_frac=soc_target_frac, soc_target_frac=soc_target_frac,
                      coolant0_c=coolant0_c, ambient_c=ambient_c, dt_s=dt_s, agents=agents, lam_ecms=lam_ecms,
                      aecms_params=aecms_params, train_cycle=train_cycle, dp_soc_step_frac=dp_soc_step_frac,
                      dp_controls=dp_controls, dp_soc_band_frac=dp_soc_band_frac, log=log,
                      dp_start_cost_g=dp_start_cost_g)
        cum_km = np.cumsum(v) * dt_s / 1000.0
        for r in results:
            if "_cd_index" in r:
                r["_cd_distance_km"] = float(cum_km[min(r["_cd_index"], cum_km.size - 1)])
        _uf_weight(results, cs["results"], dist_km, soc_target_frac)
        meta["uf_weighting"] = ("UF = SAE J2841 fleet UF at the charge-depleting distance (distance driven until SOC "
                                "first reaches target + 0.5 %, else the whole cycle); uf_weighted_l_per_100km = "
                                "UF * fuel_l_per_100km(CD run, uncorrected) + (1 - UF) * corrected_fuel_l_per_100km("
                                "CS run from the target SOC)")
    for r in results:
        r.pop("_cd_distance_km", None)
        r.pop("_cd_index", None)
    M.savings_vs(results, "rb")
    _ratio_to_dp(results)
    return {"results": results, "summary": summarise(results), "meta": meta, "trajectories": trajs}


def _uf_weight(cd_results, cs_results, dist_km, soc_target_frac):
    cs = {(r["strategy"], r["seed"]): r for r in cs_results if r.get("disturbance_pct") is None}
    for r in cd_results:
        c = cs.get((r["strategy"], r["seed"]))
        if c is None or r.get("disturbance_pct") is not None:
            continue
        d_cd = r.get("_cd_distance_km", dist_km)
        uf = M.utility_factor(d_cd)
        r["cd_distance_km"] = d_cd
        r["utility_factor"] = uf
        r["uf_weighted_l_per_100km"] = uf * r["fuel_l_per_100km"] + (1 - uf) * c["corrected_fuel_l_per_100km"]


def _ratio_to_dp(results):
    dp = {r["cycle"]: r["corrected_fuel_l_per_100km"] for r in results if r["strategy"] == "dp"}
    for r in results:
        d = dp.get(r["cycle"])
        r["ratio_to_dp"] = None if not d else r["corrected_fuel_l_per_100km"] / d


def summarise(results):
    """Mean and spread (sample std, min, max) over seeds per (strategy, cycle, disturbance)."""
    groups: dict = {}
    for r in results:
        groups.setdefault((r["strategy"], r["cycle"], r.get("disturbance_pct")), []).append(r)
    keys = ("final_soc_frac", "fuel_l", "fuel_l_per_100km", "corrected_fuel_l_per_100km", "engine_starts",
            "electric_energy_kwh_per_100km", "fuel_savings_pct", "ice_power_fluctuation_pct", "fuel_change_pct")
    out = []
    for (s, c, d), rs in groups.items():
        rec = {"strategy": s, "cycle": c, "disturbance_pct": d, "n": len(rs),
               "seeds": [r["seed"] for r in rs]}
        for k in keys:
            vals = [r[k] for r in rs if r.get(k) is not None]
            if vals:
                arr = np.asarray(vals, float)
                rec[k] = {"mean": float(arr.mean()), "std": float(arr.std(ddof=1)) if arr.size > 1 else 0.0,
                          "min": float(arr.min()), "max": float(arr.max())}
        out.append(rec)
    return out
