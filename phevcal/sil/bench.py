"""The plant process of the SIL bench: steps the plant, talks to the controller only over CAN.

``run_sil(cfg)`` starts the controller as a separate process (``python -m
phevcal.sil.controller``; or a thread for ``--bus virtual``), waits for its "ready" heartbeat,
then for every plant step k: sends the vehicle state (DBC frames), waits for ``EMS_Cmd(echo k)``
until the deadline, resolves the command into the plant input and steps the plant.

* lock-step (default): the deadline is ``timeout_s`` after the state was sent; the run goes as fast
  as the two processes can exchange frames.
* real time (``realtime=True``): step k owns the wall-clock slot [T0 + k P, T0 + (k+1) P) with
  P = dt / speedup; the command must arrive before the slot ends, else the step is a *deadline
  miss*. The plant then sleeps to the end of the slot.

Faults: a step without a valid command (missed, dropped, delayed past the deadline, bad checksum)
is driven by the fallback strategy (the rule-based controller, kept warm by calling it on every
step with the plant's exact state) and logged. When the controller process has died, or
``max_consecutive_misses`` steps in a row had no command, the controller is declared lost: the
fallback drives the rest of the run without waiting, and the run still ends with a report.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import can
import numpy as np

from phevcal.errors import PhevcalError
from phevcal.sil.dbc import Codec, Command, load_dbc
from phevcal.sil.strategies import RuleBasedStrategy, make_strategy, plant_vehicle

SRC_CONTROLLER, SRC_FALLBACK = 0, 1


@dataclass
class SilConfig:
    plant: str = "physics"
    strategy: str = "rule-based"
    cycle: str = "wltc"
    bus: str = "unix"
    realtime: bool = False
    speedup: float = 10.0
    dbc: str | None = None
    timeout_s: float = 2.0  # lock-step deadline
    max_consecutive_misses: int = 10
    startup_timeout_s: float = 60.0
    max_steps: int | None = None
    drop_frac: float = 0.0
    delay_frac: float = 0.0
    delay_s: float = 0.0
    seed: int = 0
    kill_at_step: int | None = None


def load_trace(cycle: str, dt_s: float, max_steps=None):
    """The per-step trace with phevcal evaluate's convention (phevcal.evaluate.rollout.cycle_steps):
    step k runs from sample k to k+1 at speed (v_k + v_k+1)/2 and acceleration (v_k+1 - v_k)/dt.
    Returns (cycle, t_s, speed_mps, accel_mps2, remaining_m) with remaining_m[k] the distance still to go."""
    from phevcal.cycles import load_cycle
    from phevcal.evaluate.rollout import cycle_steps

    cyc = load_cycle(cycle)
    v, a = cycle_steps(cyc, dt_s)
    if max_steps is not None:
        if max_steps < 1:
            raise PhevcalError(f"--max-steps must be >= 1, got {max_steps}", channel="--max-steps", fix="e.g. 100")
        v, a = v[:max_steps], a[:max_steps]
    if v.size < 1:
        raise PhevcalError("the cycle has fewer than two samples", channel="--cycle", fix="use a longer cycle")
    t = np.arange(v.size) * dt_s
    rem = np.cumsum((v * dt_s)[::-1])[::-1]
    return cyc, t, v, a, rem


def preview_windows(v: np.ndarray, n: int, w: int) -> np.ndarray:
    """(T, n): window j at step k = mean of v[k + j w : k + (j+1) w] (zero past the route end)."""
    if n <= 0:
        return np.zeros((v.size, 0))
    vpad = np.concatenate([v, np.zeros(n * w)])
    cs = np.concatenate([[0.0], np.cumsum(vpad)])
    idx = np.arange(v.size)
    return np.stack([(cs[idx + (j + 1) * w] - cs[idx + j * w]) / w for j in range(n)], axis=1)


# --------------------------------------------------------------------------- transports


class BusTransport:
    """Exchange over a python-can bus with the controller in another process (or thread)."""

    def __init__(self, bus, codec: Codec, proc=None, thread=None, stop=None, log=None):
        self.bus, self.codec, self.proc, self.thread, self.stop = bus, codec, proc, thread, stop
        self.log = log or (lambda m: None)
        self._cmd_id = codec.db.get_message_by_name("EMS_Cmd").frame_id
        self._status_id = codec.db.get_message_by_name("EMS_Status").frame_id
        self.late_frames = 0
        self.bad_frames = 0
        self.compute_times_s: list[float] = []
        self.closed = False

    def alive(self) -> bool:
        if self.closed:
            return False
        if self.proc is not None:
            return self.proc.poll() is None
        if self.thread is not None:
            return self.thread.is_alive()
        return True

    def wait_ready(self, timeout_s: float) -> None:
        t_end = time.monotonic() + timeout_s
        if hasattr(self.bus, "accept"):
            while True:
                try:
                    self.bus.accept(min(1.0, max(0.01, t_end - time.monotonic())))
                    break
                except PhevcalError:
                    if not self.alive() or time.monotonic() > t_end:
                        raise PhevcalError("the controller process did not connect", channel="--strategy",
                                           fix="see the controller log in the run directory") from None
        while time.monotonic() < t_end:
            try:
                f = self.bus.recv(0.2)
            except can.CanOperationError:
                break
            if f is not None and f.arbitration_id == self._status_id:
                _, v = self.codec.decode(f)
                return int(v["PreviewReqLen"]), float(v["PreviewReqDt"])
            if not self.alive():
                break
        raise PhevcalError("the controller did not report ready", channel="--strategy",
                           fix="see the controller log in the run directory (strategy failed to load?)")

    def exchange(self, step, frames, deadline):
        """Send the state frames of ``step``; return (Command | None, t_sent, t_received)."""
        try:
            t_sent = time.perf_counter()
            for f in frames:
                self.bus.send(f)
        except can.CanOperationError:
            self.closed = True
            return None, time.perf_counter(), None
        want = step % 65536
        while True:
            left = deadline - time.perf_counter()
            if left <= 0:
                return None, t_sent, None
            try:
                f = self.bus.recv(left)
            except can.CanOperationError:
                self.closed = True
                return None, t_sent, None
            if f is None:
                return None, t_sent, None
            if f.arbitration_id == self._status_id:
                _, v = self.codec.decode(f)
                self.compute_times_s.append(float(v["ComputeTime"]))
                continue
            if f.arbitration_id != self._cmd_id:
                continue
            cmd = self.codec.decode_command(f)
            if cmd is None:
                self.bad_frames += 1
                continue
            if cmd.step != want:
                self.late_frames += 1
                continue
            return cmd, t_sent, time.perf_counter()

    def close(self):
        self.closed = True
        if self.stop is not None:
            self.stop.set()
        try:
            self.bus.shutdown()
        except Exception:
            pass
        if self.proc is not None:
            # over a socket bus the controller ends when the plant closes it; on a shared bus
            # (socketcan) it cannot see that, so it is asked to stop (SIGTERM), then killed
            for stop in (None, self.proc.terminate, self.proc.kill):
                if stop is not None:
                    stop()
                try:
                    self.proc.wait(2.0)
                    break
                except subprocess.TimeoutExpired:
                    continue
        if self.thread is not None:
            self.thread.join(5.0)


class InProcessTransport:
    """The controller's strategy called directly, with the DBC's quantisation but no bus."""

    def __init__(self, strategy, codec: Codec):
        self.strategy, self.codec = strategy, codec
        self.preview = getattr(strategy, "preview", (0, 1.0))
        self._asm = None
        self.late_frames = self.bad_frames = 0
        self.compute_times_s: list[float] = []

    def alive(self):
        return True

    def exchange(self, step, frames, deadline):
        from phevcal.sil.dbc import StateAssembler

        asm = StateAssembler(self.codec)
        obs = None
        for f in frames:
            obs = asm.feed(f) or obs
        t = time.perf_counter()
        kind, value, mode = self.strategy.command(obs)
        cmd = self.codec.quantise_command(Command(kind, value, mode, step=step % 65536))
        if cmd is None:
            raise PhevcalError("the command does not survive DBC encoding", channel="EMS_Cmd")
        return cmd, t, time.perf_counter()

    def close(self):
        pass


# --------------------------------------------------------------------------- the loop


def run_loop(plant, t, v, a, rem, transport, codec: Codec, *, preview=(0, 1.0), realtime=False, speedup=10.0,
             timeout_s=2.0, max_consecutive_misses=10, kill=None, log=None) -> dict:
    """Step the plant over a trace; every command comes through ``transport``. Returns the record."""
    log = log or (lambda m: None)
    n = v.size
    period = plant.dt_s / speedup if realtime else None
    fallback = RuleBasedStrategy(plant.veh).reset()
    n_prev, dt_prev = int(preview[0]), float(preview[1])
    w = max(1, int(round(dt_prev / plant.dt_s)))
    vfx = preview_windows(v, n_prev, w)
    demand = plant.demand_kw(v, a)
    plant.prepare(v, a)
    plant.warm_up(v, a)  # JIT-compiled kernels compile now, not in the first real-time slot
    plant.reset()
    soc, coolant = plant.soc0, plant.coolant0
    prev = {"eng_power_kw": 0.0, "eng_on": False, "mode": 0}
    rec = {k: np.zeros(n) for k in ("soc_frac", "fuel_rate_gps", "eng_power_kw", "bat_power_kw",
                                    "coolant_temp_c", "cmd_value", "p_bat_req_kw", "latency_s")}
    rec["mode"] = np.zeros(n, dtype=int)
    rec["eng_on"] = np.zeros(n, dtype=bool)
    rec["source"] = np.zeros(n, dtype=int)
    rec["latency_s"][:] = np.nan
    faults: list[dict] = []
    misses = consecutive = overruns = 0
    lost_at = None
    t0 = time.perf_counter()
    for k in range(n):
        slot_start = t0 + k * period if realtime else time.perf_counter()
        if realtime and time.perf_counter() > slot_start + 0.5 * period:
            # the plant itself fell behind its schedule (not the controller's fault): count it and
            # let the schedule slip, so the controller still gets its full deadline for this step
            overruns += 1
            t0 = time.perf_counter() - k * period
            slot_start = t0 + k * period
        state = {"speed_mps": v[k], "accel_mps2": a[k], "demand_power_kw": demand[k],
                 "eng_power_kw": prev["eng_power_kw"], "soc_frac": soc, "coolant_temp_c": coolant,
                 "remaining_distance_m": rem[k], "eng_on": prev["eng_on"], "mode": prev["mode"]}
        fb = fallback.command(state)  # kept warm on the exact state
        if kill is not None:
            kill(k)
        cmd = None
        if lost_at is None:
            frames = codec.encode_state(k, t[k], state, vfx[k], dt_prev)
            deadline = (slot_start + period) if realtime else time.perf_counter() + timeout_s
            cmd, t_sent, t_recv = transport.exchange(k, frames, deadline)
            if cmd is not None:
                rec["latency_s"][k] = t_recv - t_sent
                consecutive = 0
            else:
                misses += 1
                consecutive += 1
                dead = not transport.alive()
                faults.append({"step": k, "time_s": float(t[k]),
                               "kind": "controller_lost" if dead else "deadline_miss",
                               "detail": "controller gone (bus closed or process exited)" if dead
                               else "no valid EMS_Cmd before the deadline"})
                if dead or consecutive >= max_consecutive_misses:
                    lost_at = k
                    why = "process ended" if dead else f"{consecutive} steps in a row without a command"
                    log(f"sil: controller lost at step {k} ({why}); the fallback rule-based strategy drives the rest")
                    if not dead:
                        faults.append({"step": k, "time_s": float(t[k]), "kind": "controller_lost", "detail": why})
        if cmd is not None:
            kind, value, mode = cmd.kind, cmd.value, cmd.mode_req
        else:
            kind, value, mode = fb
            rec["source"][k] = SRC_FALLBACK
        p_bat, mode_req = plant.resolve(k, kind, value, mode, soc)
        out = plant.step(v[k], a[k], p_bat, mode_req)
        soc = float(out["soc_frac"])
        coolant = float(out.get("coolant_temp_c", coolant))
        prev = {"eng_power_kw": float(out.get("eng_power_kw", 0.0)), "eng_on": bool(out.get("eng_on", False)),
                "mode": int(out.get("mode", 0))}
        rec["soc_frac"][k] = soc
        rec["fuel_rate_gps"][k] = float(out["fuel_rate_gps"])
        rec["eng_power_kw"][k] = prev["eng_power_kw"]
        rec["eng_on"][k] = prev["eng_on"]
        rec["bat_power_kw"][k] = float(out.get("bat_power_kw", np.nan))
        rec["coolant_temp_c"][k] = coolant
        rec["mode"][k] = prev["mode"]
        rec["cmd_value"][k] = value
        rec["p_bat_req_kw"][k] = p_bat
        if realtime:
            rest = slot_start + period - time.perf_counter()
            if rest > 0:
                time.sleep(rest)
    wall = time.perf_counter() - t0
    return {"rec": rec, "faults": faults, "misses": misses, "lost_at_step": lost_at, "plant_overruns": overruns,
            "wall_s": wall, "fallback_steps": int(rec["source"].sum())}


# --------------------------------------------------------------------------- the bench


def _start_controller(cfg: SilConfig, bus, codec, log_path: Path, log):
    if cfg.bus.startswith("virtual"):
        from phevcal.sil.bus import FaultyBus, open_bus
        from phevcal.sil.controller import serve

        cbus = open_bus(cfg.bus, "client")
        if cfg.drop_frac or cfg.delay_frac:
            cbus = FaultyBus(cbus, cfg.drop_frac, cfg.delay_frac, cfg.delay_s, seed=cfg.seed,
                             only_ids={codec.db.get_message_by_name("EMS_Cmd").frame_id})
        strategy = make_strategy(cfg.strategy, plant_vehicle(cfg.plant), cfg.plant).reset()
        stop = threading.Event()
        th = threading.Thread(target=lambda: (serve(cbus, codec, strategy, stop=stop), cbus.shutdown()),
                              daemon=True, name="sil-controller")
        th.start()
        return None, th, stop
    args = [sys.executable, "-m", "phevcal.sil.controller", "--channel", bus.channel if hasattr(bus, "accept")
            else cfg.bus, "--strategy", cfg.strategy, "--plant", cfg.plant, "--seed", str(cfg.seed),
            "--drop-frac", str(cfg.drop_frac), "--delay-frac", str(cfg.delay_frac), "--delay-s", str(cfg.delay_s)]
    if cfg.dbc:
        args += ["--dbc", str(cfg.dbc)]
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    fh = open(log_path, "w")
    proc = subprocess.Popen(args, stdout=fh, stderr=subprocess.STDOUT, env=env)
    fh.close()
    return proc, None, None


def optimal_lambda_spec(plant, v, a, log) -> str:
    """``ecms:optimal`` -> ``ecms:<lambda*>``: phevcal evaluate's offline-optimal constant lambda for this
    route (computed on the plant side, handed to the controller as its calibration, like a parameter
    set downloaded to a rapid-prototyping unit before the run)."""
    from phevcal.evaluate.compare import optimal_constant_lambda
    from phevcal.sil.strategies import SOC_TARGET_FRAC

    cc = plant.prepare(v, a)
    oc = optimal_constant_lambda(plant.veh, v, a, soc0_frac=plant.soc0, soc_target_frac=SOC_TARGET_FRAC,
                                 dt_s=plant.dt_s, candidates=plant.candidates, grid=cc.grid, cycle_candidates=cc)
    log(f"sil: ecms:optimal -> lambda = {oc['lambda']:.6f} (offline-optimal constant for this route)")
    return f"ecms:{oc['lambda']!r}"


def run_sil(cfg: SilConfig, log=None, workdir=None) -> dict:
    """Run the bench; returns the result (schema in docs/CONTRACTS.md, without writing it)."""
    from phevcal.sil.bus import open_bus
    from phevcal.sil.plants import make_plant

    log = log or (lambda m: None)
    if cfg.realtime and not cfg.speedup > 0:
        raise PhevcalError(f"--speedup must be > 0, got {cfg.speedup}", channel="--speedup", fix="e.g. --speedup 10")
    db = load_dbc(cfg.dbc)
    codec = Codec(db)
    plant = make_plant(cfg.plant)
    cyc, t, v, a, dist = load_trace(cfg.cycle, plant.dt_s, cfg.max_steps)
    if cfg.strategy == "ecms:optimal":
        cfg.strategy = optimal_lambda_spec(plant, v, a, log)
    make_strategy(cfg.strategy, plant.veh, cfg.plant)  # fail here, clearly, before any process starts
    workdir = Path(workdir or tempfile.mkdtemp(prefix="phevcal-sil-run-"))
    log_path = workdir / "controller.log"
    bus = open_bus(cfg.bus, "server")
    proc = th = stop = tr = None
    killed = {}
    try:
        proc, th, stop = _start_controller(cfg, bus, codec, log_path, log)
        tr = BusTransport(bus, codec, proc=proc, thread=th, stop=stop, log=log)
        preview = tr.wait_ready(cfg.startup_timeout_s)

        def kill(k):
            if cfg.kill_at_step is not None and k == cfg.kill_at_step and proc is not None and not killed:
                log(f"sil: fault injection: killing the controller process (pid {proc.pid}) at step {k}")
                proc.kill()
                proc.wait(5.0)
                killed["step"] = k

        log(f"sil: {cfg.strategy} on {plant.name}, cycle {cyc.name} ({v.size} steps), bus {bus.channel_info}, "
            f"{'real time x%g' % cfg.speedup if cfg.realtime else 'lock-step'}")
        run = run_loop(plant, t, v, a, dist, tr, codec, preview=preview, realtime=cfg.realtime, speedup=cfg.speedup,
                       timeout_s=cfg.timeout_s, max_consecutive_misses=cfg.max_consecutive_misses, kill=kill, log=log)
        run["preview"] = {"windows": preview[0], "window_s": preview[1]}
    finally:
        if tr is not None:
            tr.close()
        else:
            bus.shutdown()
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait(5.0)
    run.update(late_frames=tr.late_frames, bad_frames=tr.bad_frames, compute_times_s=tr.compute_times_s,
               killed_at_step=killed.get("step"), controller_exit=None if proc is None else proc.returncode,
               saturated=dict(codec.saturated))
    return {"cfg": asdict(cfg), "plant": plant, "cycle": cyc, "t": t, "v": v, "a": a, "dist": dist,
            "run": run, "channel": bus.channel_info, "dbc_path": str(cfg.dbc or "") or None,
            "controller_log": log_path}
