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
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from phevcal.atomic import write_text_atomic
from phevcal.errors import PhevcalError
from phevcal.hashing import sha256_json

STRATEGIES = ("rl-ecms", "rl")
NET_ARCH = [200, 150, 100, 50]


@dataclass
class TrainConfig:
    strategy: str = "rl-ecms"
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
    select_best: bool = True   # keep the policy with the best deterministic return on the training cycle
    reward_scale: float = 10.0
    n_envs: int = 1          # >1: B episodes in lockstep on one batched plant (phevcal.env.batched)
    net_arch: list = field(default_factory=lambda: list(NET_ARCH))

    def key(self) -> str:
        return sha256_json(asdict(self))[:16]


def make_env(strategy, plant_handle, cycle_name, *, tau, decision_s=1.0, dt_s=1.0, soc_target_frac=0.34,
             soc0_spread_frac=0.0, reward_scale=10.0):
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
    return cls(plant, plant_handle.veh, v, a, **kw)


def make_vec_env(cfg, plant_handle):
    from phevcal.cycles import load_cycle
    from phevcal.env.batched import BatchedPlantVecEnv
    from phevcal.evaluate.rollout import cycle_steps
    v, a = cycle_steps(load_cycle(cfg.cycle), cfg.dt_s)
    kw = {}
    if plant_handle.demand_fn is not None:
        kw["demand_kw"] = plant_handle.demand_fn(v, a)
    return BatchedPlantVecEnv(cfg.strategy, plant_handle.make(cfg.dt_s, batch=cfg.n_envs), plant_handle.veh, v, a,
                              n_envs=cfg.n_envs, soc_target_frac=cfg.soc_target_frac, tau=cfg.tau,
                              decision_s=cfg.decision_s, soc0_spread_frac=cfg.soc0_spread_frac,
                              reward_scale=cfg.reward_scale, candidates=plant_handle.candidates, soc_dot=plant_handle.soc_dot,
                              power_feasible=plant_handle.power_feasible, seed=cfg.seed, **kw)


def _td3(env, cfg: TrainConfig):
    import torch
    from stable_baselines3 import TD3
    from stable_baselines3.common.noise import NormalActionNoise
    torch.set_num_threads(1)
    span = float(env.action_space.high[0] - env.action_space.low[0])
    # SB3 works in the normalised action space [-1, 1]: a std of frac*span in env units is 2*frac there.
    noise = NormalActionNoise(np.zeros(1), np.full(1, cfg.action_noise_frac * 2.0))
    if cfg.n_envs > 1:
        from stable_baselines3.common.noise import VectorizedActionNoise
        noise = VectorizedActionNoise(noise, cfg.n_envs)
    steps_per_ep = int(np.ceil(env.n / env.hold))
    nstep = {}
    if cfg.n_steps > 1:   # explicit, so that a resumed model (TD3.load) rebuilds the same buffer without warnings
        from stable_baselines3.common.buffers import NStepReplayBuffer
        nstep = {"replay_buffer_class": NStepReplayBuffer,
                 "replay_buffer_kwargs": {"n_steps": int(cfg.n_steps), "gamma": cfg.gamma}}
    return TD3("MlpPolicy", env, **nstep, learning_rate=cfg.learning_rate, buffer_size=cfg.buffer_size,
               learning_starts=int(cfg.learning_starts_episodes * steps_per_ep * max(1, cfg.n_envs)),
               batch_size=cfg.batch_size,
               tau=cfg.polyak_tau, gamma=cfg.gamma, train_freq=cfg.train_freq, gradient_steps=cfg.gradient_steps,
               action_noise=noise, policy_delay=cfg.policy_delay, target_policy_noise=cfg.target_policy_noise,
               target_noise_clip=cfg.target_noise_clip, seed=cfg.seed, device="cpu",
               policy_kwargs={"net_arch": {"pi": list(cfg.net_arch), "qf": list(cfg.net_arch)}}, verbose=0)


def _save_buffer(model, path: Path):
    rb = model.replay_buffer
    n = rb.buffer_size if rb.full else rb.pos
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, observations=rb.observations[:n], next_observations=rb.next_observations[:n],
             actions=rb.actions[:n], rewards=rb.rewards[:n], dones=rb.dones[:n], timeouts=rb.timeouts[:n],
             pos=rb.pos, full=rb.full)
    tmp.replace(path)


def _load_buffer(model, path: Path):
    d = np.load(path)
    rb = model.replay_buffer
    n = d["observations"].shape[0]
    for k in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts"):
        getattr(rb, k)[:n] = d[k]
    rb.pos = int(d["pos"])
    rb.full = bool(d["full"])


def train(cfg: TrainConfig, plant_handle, *, work_dir, on_episode=None, max_episodes_this_call=None):
    """Train (or resume) one agent. Returns dict(model, curve, wall_s, env_steps, resumed_from)."""
    from stable_baselines3 import TD3
    from stable_baselines3.common.callbacks import BaseCallback

    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    if cfg.n_envs > 1:
        env = make_vec_env(cfg, plant_handle)
    else:
        env = make_env(cfg.strategy, plant_handle, cfg.cycle, tau=cfg.tau, decision_s=cfg.decision_s, dt_s=cfg.dt_s,
                       soc_target_frac=cfg.soc_target_frac, soc0_spread_frac=cfg.soc0_spread_frac,
                       reward_scale=cfg.reward_scale)
    state_f = work / "state.json"
    curve: list[dict] = []
    resumed_from = 0
    if state_f.exists():
        st = json.loads(state_f.read_text())
        if st.get("config_key") != cfg.key():
            raise PhevcalError("checkpoint directory holds a run with another configuration", file=work,
                               fix="use another --name or remove the checkpoint directory")
        model = TD3.load(work / "model.zip", env=env, device="cpu")
        _load_buffer(model, work / "buffer.npz")
        curve = st["curve"]
        resumed_from = len(curve)
    else:
        model = _td3(env, cfg)
    todo = cfg.episodes - len(curve)
    if max_episodes_this_call is not None:
        todo = min(todo, int(max_episodes_this_call))
    steps_per_ep = int(np.ceil(env.n / env.hold))
    t0 = time.perf_counter()

    evals: list[dict] = json.loads(state_f.read_text()).get("evals", []) if state_f.exists() else []
    eval_env = make_env(cfg.strategy, plant_handle, cfg.cycle, tau=cfg.tau, decision_s=cfg.decision_s, dt_s=cfg.dt_s,
                        soc_target_frac=cfg.soc_target_frac, reward_scale=cfg.reward_scale) \
        if cfg.select_best else None

    def evaluate_policy():
        """Deterministic episode on the training cycle from the target SOC (model selection)."""
        obs, _ = eval_env.reset(options={"soc0_frac": cfg.soc_target_frac})
        while True:
            act, _ = model.predict(obs, deterministic=True)
            obs, _, term, trunc, info = eval_env.step(act)
            if term or trunc:
                break
        rec = {"after_episode": len(curve), "return": float(info["episode_return"]),
               "fuel_l": float(info["episode_fuel_g"]) / 745.0, "final_soc_frac": float(info["final_soc_frac"])}
        best = max((e["return"] for e in evals), default=-np.inf)
        evals.append(rec)
        if rec["return"] > best:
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
                        if eval_env is not None:
                            evaluate_policy()
                        checkpoint()
            return True

    if cfg.n_envs > 1:   # lockstep: whole rounds of n_envs episodes
        todo = int(np.ceil(todo / cfg.n_envs)) * cfg.n_envs
    if todo > 0:
        model.learn(total_timesteps=todo * steps_per_ep, callback=CB(), reset_num_timesteps=resumed_from == 0)
        if eval_env is not None and (not evals or evals[-1]["after_episode"] != len(curve)):
            evaluate_policy()
        checkpoint()
    wall = time.perf_counter() - t0
    selected = None
    final_model = model
    if eval_env is not None and evals and (work / "best.zip").exists():
        i = int(np.argmax([e["return"] for e in evals]))
        selected = evals[i]
        final_model = TD3.load(work / "best.zip", device="cpu")
    return {"model": final_model, "curve": curve, "wall_s": wall, "env_steps": todo * steps_per_ep,
            "resumed_from": resumed_from, "done": len(curve) >= cfg.episodes, "env": env, "evals": evals,
            "selected": selected}


class Policy:
    """A trained agent as a deterministic policy: obs -> action (numpy)."""

    def __init__(self, model, manifest: dict):
        self.model, self.manifest = model, manifest

    def __call__(self, obs):
        a, _ = self.model.predict(obs, deterministic=True)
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
        env = result["env"]
        man = {"kind": "agent", "strategy": cfg.strategy, "config": asdict(cfg), "plant": plant_handle.identity(),
               "observation_dim": int(env.observation_space.shape[0]),
               "action_low": float(env.action_space.low[0]), "action_high": float(env.action_space.high[0]),
               "episodes_trained": len(result["curve"]), "train_wall_s": result["wall_s"],
               "model_sha256": sha256_file(tmp / "model.zip"), "selected": result.get("selected"),
               "selection": "policy with the best deterministic return on the training cycle, evaluated every "
                            "checkpoint" if result.get("selected") else "final policy", **(extra or {})}
        (tmp / "manifest.json").write_text(json.dumps(man, indent=1))
    return man


def load_agent(path, plant_handle=None) -> Policy:
    from stable_baselines3 import TD3
    p = Path(path)
    mf = p / "manifest.json"
    if not mf.exists():
        raise PhevcalError("not an agent artifact (no manifest.json)", file=p, fix="pass an agent NAME, NAME@vN or path")
    man = json.loads(mf.read_text())
    if plant_handle is not None and man["plant"]["sha256"] != plant_handle.sha256:
        raise PhevcalError(f"agent was trained on plant '{man['plant']['ref']}' ({man['plant']['sha256'][:12]}), "
                           f"not on '{plant_handle.ref}' ({plant_handle.sha256[:12]})", file=p, channel="--plant",
                           fix="evaluate on the plant the agent was trained on, or train an agent on this plant")
    return Policy(TD3.load(p / "model.zip", device="cpu"), man)
