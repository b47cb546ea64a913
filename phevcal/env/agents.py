"""TD3 agents for RL-ECMS and conventional RL (stable-baselines3), with the paper's Table 3 settings.

Table 3 -> SB3 TD3 arguments: gamma 0.995, buffer_size 1e6, batch_size 256, learning_rate 1e-4
(actor and critic), tau 0.005 (soft update), policy_delay 4, target_noise_clip 0.5, actor and
critic hidden layers 200-150-100-50. Exploration: Gaussian action noise of std
``action_noise_frac`` x the action range (the paper gives an "exploration ratio 0.001" without
saying what it scales; we state ours: 0.1 of the range). Target policy noise 0.2 x range/2 (SB3's
default in its normalised action space). Updates: ``train_freq`` decisions, ``gradient_steps`` updates.
``n_steps`` > 1: n-step TD targets (SB3's ``NStepReplayBuffer``; not in Table 3, whose TD3 is one-step,
which stays the default): a short budget of a few thousand updates with Polyak 0.005 gives the
critic only ~(updates x 0.005) Bellman backups, too few to carry the delayed SOC penalty of Eq. (25)
back over gamma's horizon (phevcal/control/README.md, "Why n-step").

Training state survives interruption: every ``checkpoint_every`` episodes the model, the filled
part of the replay buffer, the learning curve and the RNG-relevant counters go to ``work_dir``;
``train(...)`` with the same ``work_dir`` and config resumes from there.
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from phevcal.atomic import write_text_atomic
from phevcal.errors import PhevcalError
from phevcal.hashing import sha256_json

STRATEGIES = ("rl-ecms", "rl")
NET_ARCH = [200, 150, 100, 50]


ALGOS = ("td3", "ddpg", "dqn", "ppo")


@dataclass
class TrainConfig:
    strategy: str = "rl-ecms"
    algo: str = "td3"          # td3 (the paper's) | ddpg | dqn (discretised action) | ppo -- Fig. 16
    dqn_bins: int = 61         # dqn: the action range in this many equally spaced values (lambda step 0.025)
    cycle: str = "nedc"
    episodes: int = 500
    tau: float = 3.0
    seed: int = 0
    decision_s: float = 1.0
    dt_s: float = 1.0
    soc_target_frac: float = 0.34
    soc0_spread_frac: float = 0.0
    gamma: float = 0.995
    buffer_size: int = 1_000_000
    batch_size: int = 256
    learning_rate: float = 1e-4
    polyak_tau: float = 0.005
    policy_delay: int = 4
    target_noise_clip: float = 0.5
    target_policy_noise: float = 0.2
    action_noise_frac: float = 0.1
    train_freq: int = 1
    n_steps: int = 1           # n-step TD targets (SB3 NStepReplayBuffer); 1 = one-step TD3
    gradient_steps: int = 1
    learning_starts_episodes: float = 1.0   # per env: SB3's uniform-random warm-up (one lockstep round when batched)
    checkpoint_every: int = 10
    select_best: bool = True   # keep the best checkpointed policy (see val_cycles for the criterion)
    # model choice on validation cycles (neither the training nor the test cycle): at every checkpoint the
    # deterministic policy drives each of them from the target SOC; the kept policy is the charge-sustaining
    # one (|SOC_end - target| <= cs_tol_frac on every validation cycle) with the least SOC-corrected fuel
    # (J1711, phevcal.evaluate.metrics) over their total distance. Empty: best deterministic return on the
    # training cycle.
    val_cycles: list = field(default_factory=list)
    cs_tol_frac: float = 0.02
    keep_checkpoints: bool = False   # keep every evaluated policy in the artifact (checkpoints/after-<ep>.zip)
    reward_scale: float = 10.0
    n_envs: int = 1          # >1: B episodes in lockstep on one batched plant (phevcal.env.batched)
    net_arch: list = field(default_factory=lambda: list(NET_ARCH))

    def key(self) -> str:
        return sha256_json(asdict(self))[:16]


def action_bins(low: float, high: float, n: int) -> np.ndarray:
    """DQN's discretised action: ``n`` equally spaced values over [low, high]."""
    return np.linspace(float(low), float(high), int(n))


def _discrete_env(env, n):
    """Scalar env with a Discrete(n) action (index into action_bins) for DQN."""
    import gymnasium as gym
    from gymnasium import spaces
    bins = action_bins(env.action_space.low[0], env.action_space.high[0], n)

    class _Disc(gym.ActionWrapper):
        def __init__(self, e):
            super().__init__(e)
            self.action_space = spaces.Discrete(int(n))

        def action(self, act):
            return np.array([bins[int(np.asarray(act).reshape(-1)[0])]], np.float32)
    return _Disc(env)


def _discrete_vec_env(venv, n):
    from gymnasium import spaces
    from stable_baselines3.common.vec_env import VecEnvWrapper
    bins = action_bins(venv.action_space.low[0], venv.action_space.high[0], n)

    class _DiscVec(VecEnvWrapper):
        def __init__(self, v):
            super().__init__(v, action_space=spaces.Discrete(int(n)))

        def step_async(self, actions):
            self.venv.step_async(bins[np.asarray(actions, int).reshape(-1)].reshape(-1, 1))

        def step_wait(self):
            return self.venv.step_wait()

        def reset(self):
            return self.venv.reset()
    return _DiscVec(venv)


def make_env(strategy, plant_handle, cycle_name, *, tau, decision_s=1.0, dt_s=1.0, soc_target_frac=0.34,
             soc0_spread_frac=0.0, reward_scale=10.0, algo="td3", dqn_bins=61):
    from phevcal.cycles import load_cycle
    from phevcal.env.envs import ConventionalRLEnv, RLECMSEnv
    from phevcal.evaluate.rollout import cycle_steps
    if strategy not in STRATEGIES:
        raise PhevcalError(f"unknown RL strategy '{strategy}'", channel="--strategy", fix=f"use one of {STRATEGIES}")
    cyc = load_cycle(cycle_name)
    v, a = cycle_steps(cyc, dt_s)
    plant = plant_handle.make(dt_s)
    cls = RLECMSEnv if strategy == "rl-ecms" else ConventionalRLEnv
    kw = dict(soc_target_frac=soc_target_frac, tau=tau, decision_s=decision_s, soc0_spread_frac=soc0_spread_frac,
              reward_scale=reward_scale,
              candidates=plant_handle.candidates, soc_dot=plant_handle.soc_dot,
              power_feasible=plant_handle.power_feasible)
    if plant_handle.demand_fn is not None:
        kw["demand_kw"] = plant_handle.demand_fn(v, a)
    env = cls(plant, plant_handle.veh, v, a, **kw)
    return _discrete_env(env, dqn_bins) if algo == "dqn" else env


def make_vec_env(cfg, plant_handle):
    from phevcal.cycles import load_cycle
    from phevcal.env.batched import BatchedPlantVecEnv
    from phevcal.evaluate.rollout import cycle_steps
    v, a = cycle_steps(load_cycle(cfg.cycle), cfg.dt_s)
    kw = {}
    if plant_handle.demand_fn is not None:
        kw["demand_kw"] = plant_handle.demand_fn(v, a)
    venv = BatchedPlantVecEnv(cfg.strategy, plant_handle.make(cfg.dt_s, batch=cfg.n_envs), plant_handle.veh, v, a,
                              n_envs=cfg.n_envs, soc_target_frac=cfg.soc_target_frac, tau=cfg.tau,
                              decision_s=cfg.decision_s, soc0_spread_frac=cfg.soc0_spread_frac,
                              reward_scale=cfg.reward_scale, candidates=plant_handle.candidates, soc_dot=plant_handle.soc_dot,
                              power_feasible=plant_handle.power_feasible, seed=cfg.seed, **kw)
    return _discrete_vec_env(venv, cfg.dqn_bins) if cfg.algo == "dqn" else venv


def algo_class(algo: str):
    import stable_baselines3 as sb3
    if algo not in ALGOS:
        raise PhevcalError(f"unknown RL algorithm '{algo}'", channel="--algo", fix=f"use one of {list(ALGOS)}")
    return {"td3": sb3.TD3, "ddpg": sb3.DDPG, "dqn": sb3.DQN, "ppo": sb3.PPO}[algo]


def _build(env, cfg: TrainConfig):
    """The SB3 learner. Shared by all algorithms (Table 3): gamma, learning rate, hidden layers 200-150-100-50,
    and for the off-policy ones buffer, batch 256, Polyak 0.005, n-step targets, update ratio, warm-up.
    td3: policy delay 4, target noise clip 0.5, Gaussian exploration std action_noise_frac of the range.
    ddpg: the same without delay / target smoothing / twin critics (SB3 DDPG), same exploration.
    dqn: Discrete(dqn_bins) action, soft target update (Polyak 0.005 every update), epsilon-greedy from 1.0
    to 0.05 over the first half of the training steps after the warm-up.
    ppo: one episode per env per rollout, 10 epochs of minibatches of batch_size, GAE lambda 0.95, clip 0.2."""
    import torch
    torch.set_num_threads(1)
    cls = algo_class(cfg.algo)
    base = env.unwrapped if hasattr(env, "unwrapped") else env
    steps_per_ep = int(np.ceil(base.n / base.hold))
    nenv = max(1, cfg.n_envs)
    common = dict(learning_rate=cfg.learning_rate, gamma=cfg.gamma, seed=cfg.seed, device="cpu", verbose=0)
    if cfg.algo == "ppo":
        return cls("MlpPolicy", env, n_steps=steps_per_ep, batch_size=cfg.batch_size, n_epochs=10, gae_lambda=0.95,
                   clip_range=0.2, policy_kwargs={"net_arch": {"pi": list(cfg.net_arch), "vf": list(cfg.net_arch)}},
                   **common)
    off = dict(buffer_size=cfg.buffer_size, batch_size=cfg.batch_size, tau=cfg.polyak_tau, train_freq=cfg.train_freq,
               gradient_steps=cfg.gradient_steps,
               learning_starts=int(cfg.learning_starts_episodes * steps_per_ep * nenv))
    if cfg.n_steps > 1:   # explicit, so that a resumed model (.load) rebuilds the same buffer without warnings
        from stable_baselines3.common.buffers import NStepReplayBuffer
        off.update(replay_buffer_class=NStepReplayBuffer,
                   replay_buffer_kwargs={"n_steps": int(cfg.n_steps), "gamma": cfg.gamma})
    if cfg.algo == "dqn":
        total = cfg.episodes * steps_per_ep
        warm = off["learning_starts"] / max(total * 1.0, 1.0)
        return cls("MlpPolicy", env, target_update_interval=1, exploration_initial_eps=1.0, exploration_final_eps=0.05,
                   exploration_fraction=min(1.0, warm + 0.5 * (1 - warm)),
                   policy_kwargs={"net_arch": list(cfg.net_arch)}, **off, **common)
    from stable_baselines3.common.noise import NormalActionNoise
    # SB3 works in the normalised action space [-1, 1]: a std of frac*span in env units is 2*frac there.
    noise = NormalActionNoise(np.zeros(1), np.full(1, cfg.action_noise_frac * 2.0))
    if cfg.n_envs > 1:
        from stable_baselines3.common.noise import VectorizedActionNoise
        noise = VectorizedActionNoise(noise, cfg.n_envs)
    pk = {"net_arch": {"pi": list(cfg.net_arch), "qf": list(cfg.net_arch)}}
    if cfg.algo == "ddpg":
        return cls("MlpPolicy", env, action_noise=noise, policy_kwargs=pk, **off, **common)
    return cls("MlpPolicy", env, action_noise=noise, policy_delay=cfg.policy_delay,
               target_policy_noise=cfg.target_policy_noise, target_noise_clip=cfg.target_noise_clip,
               policy_kwargs=pk, **off, **common)


def _save_buffer(model, path: Path):
    rb = getattr(model, "replay_buffer", None)
    if rb is None:      # on-policy (PPO): nothing to keep between rollouts
        return
    n = rb.buffer_size if rb.full else rb.pos
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, observations=rb.observations[:n], next_observations=rb.next_observations[:n],
             actions=rb.actions[:n], rewards=rb.rewards[:n], dones=rb.dones[:n], timeouts=rb.timeouts[:n],
             pos=rb.pos, full=rb.full)
    tmp.replace(path)


def _load_buffer(model, path: Path):
    if getattr(model, "replay_buffer", None) is None or not path.exists():
        return
    d = np.load(path)
    rb = model.replay_buffer
    n = d["observations"].shape[0]
    for k in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts"):
        getattr(rb, k)[:n] = d[k]
    rb.pos = int(d["pos"])
    rb.full = bool(d["full"])


def train(cfg: TrainConfig, plant_handle, *, work_dir, on_episode=None, on_eval=None, max_episodes_this_call=None):
    """Train (or resume) one agent. Returns dict(model, curve, wall_s, env_steps, resumed_from)."""
    from stable_baselines3.common.callbacks import BaseCallback
    if cfg.strategy not in STRATEGIES:
        raise PhevcalError(f"unknown RL strategy '{cfg.strategy}'", channel="--strategy", fix=f"use one of {STRATEGIES}")
    Algo = algo_class(cfg.algo)

    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    if cfg.n_envs > 1:
        env = make_vec_env(cfg, plant_handle)
    else:
        env = make_env(cfg.strategy, plant_handle, cfg.cycle, tau=cfg.tau, decision_s=cfg.decision_s, dt_s=cfg.dt_s,
                       soc_target_frac=cfg.soc_target_frac, soc0_spread_frac=cfg.soc0_spread_frac,
                       reward_scale=cfg.reward_scale, algo=cfg.algo, dqn_bins=cfg.dqn_bins)
    state_f = work / "state.json"
    curve: list[dict] = []
    resumed_from = 0
    if state_f.exists():
        st = json.loads(state_f.read_text())
        if st.get("config_key") != cfg.key():
            raise PhevcalError("checkpoint directory holds a run with another configuration", file=work,
                               fix="use another --name or remove the checkpoint directory")
        model = Algo.load(work / "model.zip", env=env, device="cpu")
        _load_buffer(model, work / "buffer.npz")
        curve = st["curve"]
        resumed_from = len(curve)
    else:
        model = _build(env, cfg)
    todo = cfg.episodes - len(curve)
    if max_episodes_this_call is not None:
        todo = min(todo, int(max_episodes_this_call))
    steps_per_ep = int(np.ceil(env.unwrapped.n / env.unwrapped.hold))
    t0 = time.perf_counter()

    evals: list[dict] = json.loads(state_f.read_text()).get("evals", []) if state_f.exists() else []
    eval_env = make_env(cfg.strategy, plant_handle, cfg.cycle, tau=cfg.tau, decision_s=cfg.decision_s, dt_s=cfg.dt_s,
                        soc_target_frac=cfg.soc_target_frac, reward_scale=cfg.reward_scale, algo=cfg.algo,
                        dqn_bins=cfg.dqn_bins) if cfg.select_best and not cfg.val_cycles else None
    do_eval = bool(cfg.select_best)
    val_envs = [(c, make_env(cfg.strategy, plant_handle, c, tau=cfg.tau, decision_s=cfg.decision_s, dt_s=cfg.dt_s,
                             soc_target_frac=cfg.soc_target_frac, reward_scale=cfg.reward_scale, algo=cfg.algo,
                             dqn_bins=cfg.dqn_bins))
                for c in cfg.val_cycles] if cfg.select_best else []

    def evaluate_policy():
        """Deterministic episodes from the target SOC on the training cycle and the validation cycles."""
        rec = {"after_episode": len(curve)}
        if not val_envs:    # with validation cycles the training-cycle run is skipped (it costs as much as they do)
            info = _deterministic_episode(model, eval_env, cfg.soc_target_frac)
            rec.update({"return": float(info["episode_return"]), "fuel_l": float(info["episode_fuel_g"]) / 745.0,
                        "final_soc_frac": float(info["final_soc_frac"])})
        else:
            rec.update(validation_score([(c, e, _deterministic_episode(model, e, cfg.soc_target_frac))
                                         for c, e in val_envs], plant_handle.veh, cfg))
        best = max((selection_key(e) for e in evals), default=None)
        if cfg.keep_checkpoints:
            model.save(work / f"eval-after-{len(curve)}.zip")
        evals.append(rec)
        if on_eval is not None:
            on_eval(rec)
        if best is None or selection_key(rec) > best:
            model.save(work / "best.tmp.zip")
            (work / "best.tmp.zip").replace(work / "best.zip")
        return rec

    def checkpoint():
        model.save(work / "model.tmp.zip")
        (work / "model.tmp.zip").replace(work / "model.zip")
        _save_buffer(model, work / "buffer.npz")
        write_text_atomic(state_f, json.dumps({"config_key": cfg.key(), "config": asdict(cfg), "curve": curve,
                                               "evals": evals}))

    class CB(BaseCallback):
        def _on_step(self) -> bool:
            for info in self.locals.get("infos", []):
                if "episode_return" in info:
                    rec = {"episode": len(curve) + 1, "return": float(info["episode_return"]),
                           "fuel_l": float(info["episode_fuel_g"]) / 745.0,
                           "final_soc_frac": float(info["final_soc_frac"])}
                    curve.append(rec)
                    if on_episode is not None:
                        on_episode(rec)
                    if cfg.checkpoint_every and len(curve) % cfg.checkpoint_every == 0:
                        if do_eval:
                            evaluate_policy()
                        checkpoint()
            return True

    if cfg.n_envs > 1:   # lockstep: whole rounds of n_envs episodes
        todo = int(np.ceil(todo / cfg.n_envs)) * cfg.n_envs
    if todo > 0:
        model.learn(total_timesteps=todo * steps_per_ep, callback=CB(), reset_num_timesteps=resumed_from == 0)
        if do_eval and (not evals or evals[-1]["after_episode"] != len(curve)):
            evaluate_policy()
        checkpoint()
    wall = time.perf_counter() - t0
    selected = None
    final_model = model
    if do_eval and evals and (work / "best.zip").exists():
        keys = [selection_key(e) for e in evals]
        selected = evals[max(range(len(evals)), key=lambda j: keys[j])]
        final_model = Algo.load(work / "best.zip", device="cpu")
    return {"model": final_model, "curve": curve, "wall_s": wall, "env_steps": todo * steps_per_ep,
            "resumed_from": resumed_from, "done": len(curve) >= cfg.episodes, "env": env, "evals": evals,
            "selected": selected, "checkpoint_files": sorted(str(p) for p in work.glob("eval-after-*.zip"))}


def _deterministic_episode(model, env, soc0_frac):
    obs, _ = env.reset(options={"soc0_frac": soc0_frac})
    while True:
        act, _ = model.predict(obs, deterministic=True)
        obs, _, term, trunc, info = env.step(act)
        if term or trunc:
            return info


def validation_score(runs, veh, cfg) -> dict:
    """Score deterministic validation episodes: per cycle fuel, final SOC and SOC-corrected fuel (J1711,
    the evaluation's formula); overall corrected L/100 km over the total distance; charge sustaining
    when every |SOC_end - target| <= cfg.cs_tol_frac."""
    from phevcal.control import _vehicle as V
    from phevcal.evaluate.metrics import soc_corrected_fuel_g
    from phevcal.units import GASOLINE_DENSITY_GPL
    per, corr_g, dist_km = [], 0.0, 0.0
    for name, env, info in runs:
        fuel, soc = float(info["episode_fuel_g"]), float(info["final_soc_frac"])
        cg = soc_corrected_fuel_g(fuel, soc, cfg.soc_target_frac, capacity_ah=V.capacity_ah(veh),
                                  nominal_voltage_v=V.nominal_voltage_v(veh), eta_ref=V.eta_ref(veh))
        km = env.unwrapped.dist_total_m / 1000.0
        per.append({"cycle": name, "fuel_g": fuel, "final_soc_frac": soc, "return": float(info["episode_return"]),
                    "corrected_l_per_100km": cg / GASOLINE_DENSITY_GPL / km * 100.0})
        corr_g += cg
        dist_km += km
    dev = max(abs(p["final_soc_frac"] - cfg.soc_target_frac) for p in per)
    return {"val": per, "val_corrected_l_per_100km": corr_g / GASOLINE_DENSITY_GPL / dist_km * 100.0,
            "val_max_soc_dev_frac": dev, "val_charge_sustaining": bool(dev <= cfg.cs_tol_frac)}


def selection_key(rec) -> tuple:
    """Larger is better. With validation: charge-sustaining first, then least corrected fuel; among
    non-sustaining ones the smallest SOC deviation. Without: the training-cycle return."""
    if "val_charge_sustaining" in rec:
        if rec["val_charge_sustaining"]:
            return (1, -rec["val_corrected_l_per_100km"])
        return (0, -rec["val_max_soc_dev_frac"])
    return (0, rec["return"])


class Policy:
    """A trained agent as a deterministic policy: obs -> action (numpy)."""

    def __init__(self, model, manifest: dict):
        self.model, self.manifest = model, manifest
        cfg = manifest.get("config", {})
        self.bins = action_bins(manifest["action_low"], manifest["action_high"], cfg.get("dqn_bins", 61)) \
            if cfg.get("algo", "td3") == "dqn" else None

    def __call__(self, obs):
        a, _ = self.model.predict(obs, deterministic=True)
        if self.bins is not None:     # DQN: index -> action value (the env's continuous action)
            idx = np.asarray(a, int)
            return self.bins[idx].reshape(idx.shape + (1,)).astype(np.float32)
        return a


def save_agent(result, cfg: TrainConfig, plant_handle, target_dir, *, extra=None) -> dict:
    """Write the agent artifact (model.zip, manifest.json, learning_curve.json) atomically."""
    from phevcal.atomic import atomic_dir
    from phevcal.hashing import sha256_file
    target_dir = Path(target_dir)
    with atomic_dir(target_dir) as tmp:
        result["model"].save(tmp / "model.zip")
        (tmp / "learning_curve.json").write_text(json.dumps(result["curve"], indent=1))
        (tmp / "evaluations.json").write_text(json.dumps(result.get("evals", []), indent=1))
        for f in result.get("checkpoint_files", []):
            (tmp / "checkpoints").mkdir(exist_ok=True)
            shutil.copyfile(f, tmp / "checkpoints" / Path(f).name.replace("eval-", ""))
        env = result["env"].unwrapped
        man = {"algo": cfg.algo, "kind": "agent", "strategy": cfg.strategy, "config": asdict(cfg), "plant": plant_handle.identity(),
               "observation_dim": int(env.observation_space.shape[0]),
               "action_low": float(env.action_space.low[0]), "action_high": float(env.action_space.high[0]),
               "episodes_trained": len(result["curve"]), "train_wall_s": result["wall_s"],
               "model_sha256": sha256_file(tmp / "model.zip"), "selected": result.get("selected"),
               "selection": _selection_text(cfg) if result.get("selected") else "final policy", **(extra or {})}
        (tmp / "manifest.json").write_text(json.dumps(man, indent=1))
    return man


def _selection_text(cfg) -> str:
    if cfg.val_cycles:
        return (f"checkpoint (every {cfg.checkpoint_every} episodes) whose deterministic policy sustains charge "
                f"(|SOC_end - target| <= {cfg.cs_tol_frac}) on the validation cycles {','.join(cfg.val_cycles)} "
                "with the least SOC-corrected fuel over them")
    return f"checkpoint (every {cfg.checkpoint_every} episodes) with the best deterministic return on the training cycle"


def load_agent(path, plant_handle=None) -> Policy:
    p = Path(path)
    mf = p / "manifest.json"
    if not mf.exists():
        raise PhevcalError("not an agent artifact (no manifest.json)", file=p, fix="pass an agent NAME, NAME@vN or path")
    man = json.loads(mf.read_text())
    if plant_handle is not None and man["plant"]["sha256"] != plant_handle.sha256:
        raise PhevcalError(f"agent was trained on plant '{man['plant']['ref']}' ({man['plant']['sha256'][:12]}), "
                           f"not on '{plant_handle.ref}' ({plant_handle.sha256[:12]})", file=p, channel="--plant",
                           fix="evaluate on the plant the agent was trained on, or train an agent on this plant")
    algo = man.get("config", {}).get("algo", "td3")
    return Policy(algo_class(algo).load(p / "model.zip", device="cpu"), man)
