"""The controller process of the SIL bench: CAN in, strategy, CAN out. Nothing else is shared.

Run as ``python -m phevcal.sil.controller --channel unix:/tmp/x.sock --strategy ecms:1.2
--plant physics [--dbc FILE] [--drop-frac F --delay-frac F --delay-s S --seed N]``.

Protocol per step k: collect ``PHEV_VehState1/2``, ``PHEV_SpdPreview`` pages, then on
``PHEV_Sync(k)`` compute the strategy's command and send ``EMS_Cmd(echo k)`` and
``EMS_Status``. At start-up, once the strategy is loaded, one ``EMS_Status`` (heartbeat 0) says
"ready". The process ends when the plant closes the bus, or after ``--idle-s`` without a frame.
Exit codes: 0 normal end, 2 bad input (PhevcalError, printed on stderr), 4 idle timeout.
"""

from __future__ import annotations

import argparse
import sys
import time

import can


def serve(bus, codec, strategy, *, idle_s: float = 30.0, log=None, stop=None) -> int:
    """Answer every Sync on ``bus`` until the peer goes away. Returns an exit code."""
    from phevcal.sil.dbc import Command, StateAssembler

    asm = StateAssembler(codec)
    alive = 0
    n_prev, dt_prev = getattr(strategy, "preview", (0, 1.0))
    for f in codec.encode_command(Command(kind=0, value=1.0, step=0, alive=0, preview_len=n_prev,
                                          preview_dt_s=dt_prev))[1:]:
        bus.send(f)  # EMS_Status "ready", with the preview this strategy needs
    last_frame = time.monotonic()
    while stop is None or not stop.is_set():
        try:
            frame = bus.recv(0.2)
        except can.CanOperationError:
            return 0  # the plant closed the bus: end of run
        if frame is None:
            if stop is not None or time.monotonic() - last_frame < idle_s:
                continue
            if log:
                log(f"controller: no frame for {idle_s:.0f} s, exiting")
            return 4
        last_frame = time.monotonic()
        obs = asm.feed(frame)
        if obs is None:
            continue
        t0 = time.perf_counter()
        flags = 0
        try:
            kind, value, mode = strategy.command(obs)
        except Exception as e:  # the policy failed: say so and send no command (plant falls back)
            if log:
                log(f"controller: strategy failed at step {obs['step']}: {e}")
            flags |= 1
            kind, value, mode = None, 0.0, None
        alive += 1
        cmd = Command(kind=kind if kind is not None else 0, value=value, mode_req=mode, step=obs["step"],
                      alive=alive, compute_time_s=time.perf_counter() - t0, fault_flags=flags,
                      preview_len=n_prev, preview_dt_s=dt_prev)
        frames = codec.encode_command(cmd)
        try:
            for f in (frames if kind is not None else frames[1:]):
                bus.send(f)
        except can.CanOperationError:
            return 0
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m phevcal.sil.controller")
    ap.add_argument("--channel", required=True)
    ap.add_argument("--strategy", required=True)
    ap.add_argument("--plant", default="physics")
    ap.add_argument("--dbc", default=None)
    ap.add_argument("--drop-frac", type=float, default=0.0)
    ap.add_argument("--delay-frac", type=float, default=0.0)
    ap.add_argument("--delay-s", type=float, default=0.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--idle-s", type=float, default=30.0)
    a = ap.parse_args(argv)

    from phevcal.errors import PhevcalError
    from phevcal.sil.bus import FaultyBus, open_bus
    from phevcal.sil.dbc import Codec, load_dbc
    from phevcal.sil.strategies import make_strategy, plant_vehicle

    def log(msg):
        sys.stderr.write(msg + "\n")
        sys.stderr.flush()

    try:
        codec = Codec(load_dbc(a.dbc))
        strategy = make_strategy(a.strategy, plant_vehicle(a.plant), a.plant).reset()
        bus = open_bus(a.channel, "client")
    except PhevcalError as e:
        log(f"error: {e}")
        return 2
    if a.drop_frac or a.delay_frac:
        bus = FaultyBus(bus, a.drop_frac, a.delay_frac, a.delay_s, seed=a.seed,
                        only_ids={codec.db.get_message_by_name("EMS_Cmd").frame_id})
    try:
        return serve(bus, codec, strategy, idle_s=a.idle_s, log=log)
    finally:
        bus.shutdown()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
