"""CLI: phevcal train-agent -- train RL-ECMS or conventional-RL TD3 agents on a plant."""

from __future__ import annotations

import shutil
import sys

import numpy as np
import typer

from phevcal.cli.common import JSON_OPT, emit, handle_errors, log
from phevcal.errors import PhevcalError


def parse_taus(text: str) -> list[float]:
    """'3.0' -> [3.0]; '1.5:4.5:0.5' -> [1.5, 2.0, ..., 4.5]; '1,2,3' -> [1, 2, 3]."""
    from phevcal.env.envs import TAU_RANGE
    try:
        if ":" in text:
            a, b, s = (float(x) for x in text.split(":"))
            if s <= 0 or b < a:
                raise ValueError
            vals = list(np.round(np.arange(a, b + s / 2, s), 10))
        else:
            vals = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise PhevcalError(f"'{text}' is not a tau, a list or START:STOP:STEP", channel="--tau",
                           fix="e.g. --tau 3.0 or --tau 1.5:4.5:0.5") from None
    bad = [v for v in vals if not TAU_RANGE[0] <= v <= TAU_RANGE[1]]
    if bad or not vals:
        raise PhevcalError(f"tau {bad or text} outside {list(TAU_RANGE)}", channel="--tau",
                           fix=f"give tau within {list(TAU_RANGE)}, e.g. 3.0")
    return [float(v) for v in vals]


def parse_seeds(seed: int, seeds: str | None) -> list[int]:
    if not seeds:
        return [seed]
    try:
        return [int(x) for x in seeds.split(",") if x.strip()]
    except ValueError:
        raise PhevcalError(f"'{seeds}' is not a comma-separated list of integers", channel="--seeds",
                           fix="e.g. --seeds 0,1,2") from None


@handle_errors
def command(
    plant: str = typer.Option("physics", "--plant", help="Plant: 'physics', 'quasi-static', or a plant artifact "
                                                         "NAME (latest version), NAME@vN or path."),
    strategy: str = typer.Option("rl-ecms", "--strategy", help="rl-ecms (action: lambda) or rl (action: engine power)."),
    cycle: str = typer.Option("nedc", "--cycle", help="Training cycle (name or CSV path)."),
    algo: str = typer.Option("td3", "--algo", help="RL algorithm: td3 (the paper's), ddpg, dqn (discretised action) "
                                                   "or ppo -- the Fig. 16 comparison."),
    dqn_bins: int = typer.Option(61, "--dqn-bins", min=2, max=1001, help="dqn: number of discrete action values "
                                                                       "over the action range."),
    episodes: int = typer.Option(500, "--episodes", min=1, help="Training episodes (one cycle each)."),
    tau: str = typer.Option("3.0", "--tau", help="Reward coefficient tau, a list, or START:STOP:STEP (one agent each)."),
    seed: int = typer.Option(0, "--seed", help="Random seed."),
    seeds: str = typer.Option(None, "--seeds", help="Several seeds, e.g. 0,1,2 (one agent each)."),
    decision_s: float = typer.Option(1.0, "--decision-s", help="Agent decision interval (s); the paper's is 1 s."),
    soc_target: float = typer.Option(0.34, "--soc-target", help="Target SOC (fraction)."),
    soc0_spread: float = typer.Option(0.0, "--soc0-spread", help="Initial SOC drawn uniformly within target +- this."),
    gradient_steps: int = typer.Option(1, "--gradient-steps", min=1, help="TD3 updates per train_freq decisions."),
    train_freq: int = typer.Option(1, "--train-freq", min=1, help="Decisions between TD3 update rounds."),
    n_steps: int = typer.Option(1, "--n-steps", min=1, max=500, help="n-step TD targets (1: the paper's one-step TD3; "
                                                                   "20 for short budgets, see control/README.md)."),
    gamma: float = typer.Option(0.995, "--gamma", min=0.5, max=1.0, help="Discount per decision (Table 3: 0.995 per "
                                                                      "1 s decision; 0.995**5 = 0.975 is the same "
                                                                      "horizon at 5 s decisions)."),
    warmup_episodes: float = typer.Option(1.0, "--warmup-episodes", min=0.0, help="Uniform-random warm-up before "
                                                                                "learning, in episodes per env "
                                                                                "(off-policy algorithms)."),
    buffer_size: int = typer.Option(1_000_000, "--buffer-size", min=1000, help="Replay buffer (Table 3: 1e6)."),
    checkpoint_every: int = typer.Option(10, "--checkpoint-every", min=1, help="Episodes between checkpoints."),
    n_envs: int = typer.Option(1, "--n-envs", min=1, help="Episodes run in lockstep on one batched plant (1: the "
                                                          "paper's one-env loop)."),
    val_cycles: str = typer.Option("", "--val-cycles", help="Validation cycles for model choice, e.g. udds,hwfet "
                                                            "(neither training nor test cycle): keep the checkpoint "
                                                            "that sustains charge there with the least corrected fuel. "
                                                            "Empty: best return on the training cycle."),
    cs_tol: float = typer.Option(0.02, "--cs-tol", min=0.0, max=0.5, help="Charge-sustaining tolerance on the "
                                                                          "validation cycles (SOC fraction)."),
    keep_checkpoints: bool = typer.Option(False, "--keep-checkpoints", help="Keep every evaluated policy in the "
                                                                            "agent artifact (checkpoints/)."),
    name: str = typer.Option(None, "--name", help="Agent name (default <strategy>-<cycle>-tau<tau>-s<seed>); '{tau}' and '{seed}' in it are replaced, e.g. sweep-tau{tau}-s{seed}."),
    as_json: bool = JSON_OPT,
):
    """Train an RL-ECMS or conventional RL agent on a plant (TD3 with Table 3 settings; or DDPG, DQN, PPO)."""
    from phevcal import refs
    from phevcal.env.agents import ALGOS, STRATEGIES, TrainConfig, save_agent, train
    from phevcal.evaluate.plants import load_plant

    if strategy not in STRATEGIES:
        raise PhevcalError(f"unknown strategy '{strategy}'", channel="--strategy", fix=f"use one of {list(STRATEGIES)}")
    if algo not in ALGOS:
        raise PhevcalError(f"unknown algorithm '{algo}'", channel="--algo", fix=f"use one of {list(ALGOS)}")
    if not 0.1 <= soc_target <= 0.95:
        raise PhevcalError(f"target SOC {soc_target} outside [0.1, 0.95]", channel="--soc-target",
                           fix="give a fraction, e.g. 0.34")
    if decision_s <= 0:
        raise PhevcalError(f"decision interval {decision_s} must be > 0", channel="--decision-s", fix="e.g. 1.0")
    from phevcal.cycles import load_cycle
    cyc = load_cycle(cycle)               # unknown cycle: clear error before anything is written
    val_list = [c.strip() for c in val_cycles.split(",") if c.strip()]
    for c in val_list:
        if load_cycle(c).name in (cyc.name,):
            raise PhevcalError(f"validation cycle '{c}' is the training cycle", channel="--val-cycles",
                               fix="validate on another cycle, e.g. --val-cycles udds,hwfet")
    taus = parse_taus(tau)
    seed_list = parse_seeds(seed, seeds)
    handle = load_plant(plant)
    trained = []
    for t in taus:
        for s in seed_list:
            cfg = TrainConfig(strategy=strategy, algo=algo, dqn_bins=dqn_bins, cycle=cycle, episodes=episodes, tau=t, seed=s, decision_s=decision_s,
                              soc_target_frac=soc_target, soc0_spread_frac=soc0_spread, gradient_steps=gradient_steps,
                              train_freq=train_freq, n_steps=n_steps, gamma=gamma, learning_starts_episodes=warmup_episodes, buffer_size=buffer_size, checkpoint_every=checkpoint_every,
                              n_envs=n_envs, val_cycles=val_list, cs_tol_frac=cs_tol,
                              keep_checkpoints=keep_checkpoints)
            nm = name or f"{strategy}{'' if algo == 'td3' else '-' + algo}-{cyc.name}-tau{t:g}-s{s}"
            if name and ("{tau}" in name or "{seed}" in name):
                nm = name.replace("{tau}", f"{t:g}").replace("{seed}", str(s))   # a template (pipelines' fan-out)
            elif name and (len(taus) > 1 or len(seed_list) > 1):
                nm = f"{name}-tau{t:g}-s{s}"
            trained.append(_train_one(cfg, handle, nm, refs, train, save_agent))
    result = {"agents": trained, "plant": handle.identity()}

    def human(r):
        for a in r["agents"]:
            last = a["curve"][-1] if a["curve"] else {}
            typer.echo(f"{a['path']}: {a['episodes']} episodes in {a['train_wall_s']:.1f} s, last return "
                       f"{last.get('return', float('nan')):.2f}, fuel {last.get('fuel_l', float('nan')):.3f} L, "
                       f"final SOC {last.get('final_soc_frac', float('nan')):.4f}")

    emit(result, as_json, human)


def _train_one(cfg, handle, name, refs, train, save_agent):
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    work = refs.kind_root("agents") / name / f".work-{cfg.key()}"
    if work.exists():
        log(f"resuming {name} from {work}")
    store, run = _start(cfg, handle, name)
    console = Console(file=sys.stderr)
    try:
        with Progress(TextColumn(f"[bold]{name}"), BarColumn(), MofNCompleteColumn(),
                      TextColumn("{task.fields[info]}"), TimeElapsedColumn(), console=console,
                      transient=False) as prog:
            task = prog.add_task("train", total=cfg.episodes, info="")

            def on_episode(rec):
                prog.update(task, completed=rec["episode"],
                            info=f"return {rec['return']:9.2f}  fuel {rec['fuel_l']:.3f} L  SOC {rec['final_soc_frac']:.3f}")
                if store is not None:
                    store.log_metrics(run, {"return": rec["return"], "fuel_l": rec["fuel_l"],
                                            "final_soc_frac": rec["final_soc_frac"]}, step=rec["episode"])
            def on_eval(rec):
                if store is not None:
                    m = {f"eval_{k}": rec[k] for k in ("return", "fuel_l", "final_soc_frac") if k in rec}
                    for k in ("val_corrected_l_per_100km", "val_max_soc_dev_frac"):
                        if k in rec:
                            m[k] = rec[k]
                    store.log_metrics(run, m, step=rec["after_episode"])
            res = train(cfg, handle, work_dir=work, on_episode=on_episode, on_eval=on_eval)
            prog.update(task, completed=len(res["curve"]))
        target = refs.next_version_dir("agents", name)
        man = save_agent(res, cfg, handle, target, extra={"name": name, "version": target.name})
        shutil.rmtree(work, ignore_errors=True)
    except BaseException as e:
        if store is not None:
            status = "interrupted" if isinstance(e, KeyboardInterrupt) else "failed"
            store.finish_run(run, status, error=f"{type(e).__name__}: {e}"[:2000])
            store.close()
        raise
    if store is not None:
        store.log_artifact(run, "agent", target, man["model_sha256"])
        store.log_metrics(run, {"train_wall_s": res["wall_s"], "episodes": len(res["curve"])})
        store.finish_run(run, "finished")
        store.close()
    return {"name": name, "path": str(target), "episodes": len(res["curve"]), "train_wall_s": res["wall_s"],
            "env_steps": res["env_steps"], "resumed_from_episode": res["resumed_from"], "config": man["config"],
            "curve": res["curve"], "evaluations": res.get("evals", []), "selected": res.get("selected")}


def _start(cfg, handle, name):
    from dataclasses import asdict
    try:
        from phevcal.tracking import Store
    except ImportError:  # pragma: no cover
        return None, None
    st = Store()
    run = st.start_run("train-agent", params={"name": name, **asdict(cfg), "plant": handle.identity()}, argv=sys.argv)
    st.add_lineage(run, artifact_sha256=handle.sha256, path=handle.meta.get("path"), kind="plant")
    return st, run
