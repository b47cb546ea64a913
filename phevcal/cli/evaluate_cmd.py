"""CLI: phevcal evaluate -- compare energy-management strategies on a cycle (Tables 4, 5, 6)."""

from __future__ import annotations

import sys

import typer

from phevcal.cli.common import JSON_OPT, emit, handle_errors, log
from phevcal.errors import PhevcalError


def _floats(text: str | None, what: str) -> list[float]:
    if not text:
        return []
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise PhevcalError(f"'{text}' is not a comma-separated list of numbers", channel=what,
                           fix=f"e.g. {what} 5,10,15,20") from None


def _find_agents(strategy: str, handle) -> list:
    """Latest version of every agent trained on this plant for this strategy."""
    import json

    from phevcal import refs
    root = refs.kind_root("agents")
    out = []
    if not root.is_dir():
        return out
    for d in sorted(p for p in root.iterdir() if p.is_dir()):
        vs = refs.versions("agents", d.name)
        if not vs:
            continue
        p = d / f"v{vs[-1]}"
        try:
            man = json.loads((p / "manifest.json").read_text())
        except (OSError, ValueError):
            continue
        if man.get("strategy") == strategy and man.get("plant", {}).get("sha256") == handle.sha256:
            out.append(p)
    return out


@handle_errors
def command(
    plant: str = typer.Option("physics", "--plant", help="Plant: 'physics' (nominal physics plant), 'quasi-static', "
                                                         "or a plant artifact NAME[@vN] / path."),
    cycle: str = typer.Option("wltc", "--cycle", help="Cycle name or CSV path (time_s,speed_mps)."),
    strategies: str = typer.Option("dp,a-ecms,rb,ecms", "--strategies",
                                   help="Comma list of dp, rl-ecms, rl, a-ecms, rb, ecms."),
    agent: list[str] = typer.Option(None, "--agent", help="Agent NAME[@vN] or path (repeatable); default: every "
                                                         "agent trained on this plant for rl-ecms / rl."),
    soc0: float = typer.Option(0.34, "--soc0", help="Initial SOC (fraction)."),
    soc_target: float = typer.Option(0.34, "--soc-target", help="Target / reference SOC for the correction."),
    cold: bool = typer.Option(False, "--cold", help="Cold start: coolant starts at the ambient temperature."),
    coolant0_c: float = typer.Option(90.0, "--coolant0-c", help="Initial coolant temperature (warm: 90)."),
    ambient_c: float = typer.Option(25.0, "--ambient-c", help="Ambient temperature (degC)."),
    disturbance: str = typer.Option(None, "--disturbance", help="State-noise levels in %, e.g. 5,10,15,20 (Table 6)."),
    noise_seed: int = typer.Option(0, "--noise-seed", help="Seed of the disturbance noise."),
    lam: float = typer.Option(None, "--lambda", help="Constant lambda for 'ecms' (default: offline-optimal)."),
    aecms: str = typer.Option(None, "--aecms", help="lambda0,Kp,Ki for A-ECMS (default: tuned on --train-cycle)."),
    train_cycle: str = typer.Option("nedc", "--train-cycle", help="Cycle A-ECMS is tuned on."),
    dp_soc_step: float = typer.Option(0.001, "--dp-soc-step", help="DP SOC grid step (fraction)."),
    dp_start_cost: str = typer.Option(None, "--dp-start-cost-g", help="DP with an engine on/off state: grams of fuel "
                                                                       "charged per engine start, or 'auto' (the "
                                                                       "vehicle's start energy at eta_ref). Default: "
                                                                       "SOC-only DP, no start cost."),
    traces: bool = typer.Option(False, "--traces", help="Include every run's per-step trajectories (time, speed, "
                                "SOC, coolant, fuel rate, lambda where defined, component powers, engine speed "
                                "and torque) in the --json output as 'trajectories'; left out by default."),
    as_json: bool = JSON_OPT,
):
    """Compare energy-management strategies on a cycle (final SOC, fuel, SOC-corrected fuel, starts, ...)."""
    from phevcal.env.agents import load_agent
    from phevcal.evaluate.compare import evaluate, parse_strategies
    from phevcal.evaluate.plants import load_plant
    from phevcal import refs

    strats = parse_strategies(strategies)
    dists = _floats(disturbance, "--disturbance")
    if any(not 0 <= d <= 100 for d in dists):
        raise PhevcalError(f"disturbance levels {dists} must be within 0-100 %", channel="--disturbance",
                           fix="e.g. --disturbance 5,10,15,20")
    if dists:
        plain = [s_ for s_ in strats if s_ not in ("rl-ecms", "rl")]
        if plain and len(plain) == len(strats):
            raise PhevcalError(f"--disturbance is noise on the RL agents' state inputs (Table 6); none of "
                               f"{plain} has one", channel="--disturbance",
                               fix="add rl-ecms and/or rl to --strategies, or drop --disturbance")
        if plain:
            log(f"note: --disturbance applies to rl-ecms / rl only; {', '.join(plain)} run undisturbed")
    aecms_params = None
    if aecms:
        vals = _floats(aecms, "--aecms")
        if len(vals) != 3:
            raise PhevcalError("--aecms takes three numbers lambda0,Kp,Ki", channel="--aecms", fix="e.g. 1.1,5,0.1")
        aecms_params = dict(zip(("lam0", "kp", "ki"), vals))
    start_g = None
    if dp_start_cost is not None and dp_start_cost.strip().lower() != "none":
        if dp_start_cost.strip().lower() == "auto":
            start_g = "auto"
        else:
            try:
                start_g = float(dp_start_cost)
            except ValueError:
                raise PhevcalError(f"'{dp_start_cost}' is not a number of grams or 'auto'", channel="--dp-start-cost-g",
                                   fix="e.g. --dp-start-cost-g auto or --dp-start-cost-g 0.5") from None
            if start_g < 0:
                raise PhevcalError(f"start cost {start_g} g is negative", channel="--dp-start-cost-g",
                                   fix="give grams >= 0, or 'auto'")
    handle = load_plant(plant)
    agents: dict = {}
    for s in ("rl-ecms", "rl"):
        if s not in strats:
            continue
        paths = [refs.resolve("agents", a) for a in (agent or [])] or _find_agents(s, handle)
        pols = []
        for p in paths:
            pol = load_agent(p, handle)         # refuses an agent trained on another plant
            if pol.manifest["strategy"] == s:
                pol.manifest["ref"] = str(p)
                pols.append(pol)
        agents[s] = pols
    if cold:
        coolant0_c = ambient_c
    with _progress_bar() as bar:
        res = evaluate(handle, cycle, strats, soc0_frac=soc0, soc_target_frac=soc_target, coolant0_c=coolant0_c,
                       ambient_c=ambient_c, agents=agents, disturbances=dists, lam_ecms=lam,
                       aecms_params=aecms_params, train_cycle=train_cycle, dp_soc_step_frac=dp_soc_step,
                       noise_seed=noise_seed, log=log, dp_start_cost_g=start_g, progress=bar)
    _track(res, sys.argv)
    if not traces:
        res.pop("trajectories", None)

    def human(r):
        typer.echo(f"plant {r['meta']['plant']['ref']}  cycle {r['meta']['cycle']} "
                   f"({r['meta']['distance_km']:.2f} km)  SOC0 {r['meta']['soc0_frac']:.3f}")
        typer.echo(f"{'strategy':9s} {'seed':>4s} {'dist%':>5s} {'SOC_end':>7s} {'fuel_L':>7s} {'L/100km':>8s} "
                   f"{'corr':>6s} {'starts':>6s} {'save%':>6s} {'kWh/100':>7s} {'unmet':>5s} {'viol':>4s}")
        for x in r["results"]:
            sv = x.get("fuel_savings_pct")
            typer.echo(f"{x['strategy']:9s} {str(x['seed']) if x['seed'] is not None else '-':>4s} "
                       f"{x.get('disturbance_pct') or 0:5.0f} {x['final_soc_frac']:7.4f} {x['fuel_l']:7.3f} "
                       f"{x['fuel_l_per_100km']:8.3f} {x['corrected_fuel_l_per_100km']:6.3f} {x['engine_starts']:6d} "
                       f"{'-' if sv is None else f'{sv:.2f}':>6s} {x['electric_energy_kwh_per_100km']:7.2f} "
                       f"{x['unmet_demand_steps']:5d} {x['limit_violation_steps']:4d}")

    emit(res, as_json, human)


class _progress_bar:
    """A progress bar on stderr: which run (strategy, seed, disturbance) is doing what, steps of the cycle."""

    def __enter__(self):
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
        self.prog = Progress(TextColumn("[bold]evaluate[/] {task.description}"), BarColumn(), MofNCompleteColumn(),
                             TextColumn("steps"), TimeElapsedColumn(), console=Console(file=sys.stderr))
        self.prog.__enter__()
        self.task = self.prog.add_task("", total=1)
        self.what = None
        return self

    def __call__(self, what, done, total):
        if what != self.what:
            self.what = what
            self.prog.update(self.task, description=what, completed=done, total=total)
        elif done % 20 == 0 or done == total:
            self.prog.update(self.task, completed=done)

    def __exit__(self, *exc):
        return self.prog.__exit__(*exc)


def _track(res, argv):
    """Record the run and its metrics in the tracking store (best effort: never loses the results)."""
    try:
        from phevcal.tracking import Store
    except ImportError:  # pragma: no cover
        return
    st = Store()
    with st.run("evaluate", params=res["meta"], argv=argv) as rid:
        st.add_lineage(rid, artifact_sha256=res["meta"]["plant"]["sha256"], kind="plant")
        for i, r in enumerate(res["results"]):
            tag = f"{r['strategy']}" + (f".seed{r['seed']}" if r["seed"] is not None else "") + \
                (f".dist{r['disturbance_pct']:g}" if r.get("disturbance_pct") else "")
            st.log_metrics(rid, {f"{tag}.{k}": r[k] for k in ("final_soc_frac", "fuel_l", "fuel_l_per_100km",
                                                               "corrected_fuel_l_per_100km", "engine_starts")})
    st.close()
