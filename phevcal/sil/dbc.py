"""The CAN interface between the vehicle (plant) and the energy-management controller.

The signal table below is the single source of truth; ``phevcal/sil/phevcal.dbc`` is written
from it with cantools (``write_dbc``) and a test checks that the shipped file matches it.
Every run reads the DBC file (``load_dbc``), never the table directly, so a user may hand in
their own DBC as long as it carries the required signals (``REQUIRED``) with units the plant
understands.

Frames (classic CAN, 8 bytes, 11-bit ids, little-endian / Intel signals):

vehicle -> controller (sender ``PLANT``), once per plant step, in this order:
  ``PHEV_VehState1`` 0x110  speed, acceleration, demand power, engine power
  ``PHEV_VehState2`` 0x111  SOC, coolant temperature, remaining distance, engine on, mode
  ``PHEV_SpdPreview`` 0x112 multiplexed: page p carries preview samples 3p, 3p+1, 3p+2; sample j
                            is the mean route speed over the window [k + j Dt, k + (j+1) Dt) (Dt =
                            PreviewDt; with Dt = the plant step, sample j is the speed of step k+j)
  ``PHEV_Sync``      0x10F  step counter and time; sent last: "the state of step k is complete"
controller -> vehicle (sender ``EMS``), once per step, answering the Sync of step k:
  ``EMS_Cmd``        0x200  multiplexed by CmdType: 0 equivalence factor (ECMS, A-ECMS,
                            RL-ECMS), 1 engine power request (conventional RL), 2 battery power
                            request (rule-based); mode request; echo of step k; alive counter;
                            checksum
  ``EMS_Status``     0x201  heartbeat counter, compute time, controller fault flags, and the preview
                            the controller needs (windows, window length); the first EMS_Status,
                            sent once the strategy is loaded, means "ready"

The quantisation of each signal is its scale (encode rounds to the nearest raw step, so a
decoded value is within scale/2 of the sent one); ``quantisation()`` lists it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from phevcal.errors import PhevcalError

DEFAULT_DBC = Path(__file__).with_name("phevcal.dbc")

# preview: PREVIEW_PAGES pages of 3 samples each -> up to 60 future speed samples
PREVIEW_PAGES = 20
PREVIEW_PER_PAGE = 3
PREVIEW_MAX = PREVIEW_PAGES * PREVIEW_PER_PAGE

MODE_NONE = 7  # ModeReq value meaning "no mode request, the plant chooses"
CMD_EF, CMD_ENG_PWR, CMD_BAT_PWR = 0, 1, 2
CMD_SIGNAL = {CMD_EF: "EquivFactor", CMD_ENG_PWR: "EngPwrReq", CMD_BAT_PWR: "BatPwrReq"}


@dataclass(frozen=True)
class Sig:
    name: str
    start: int
    length: int
    signed: bool
    scale: float
    offset: float
    minimum: float
    maximum: float
    unit: str
    key: str  # the phevcal name of the quantity (unit in the name)
    comment: str
    mux_ids: tuple[int, ...] | None = None  # multiplexed signal: values of the multiplexer
    is_mux: bool = False


@dataclass(frozen=True)
class Msg:
    frame_id: int
    name: str
    sender: str
    receiver: str
    signals: tuple[Sig, ...]
    comment: str
    cycle_time_ms: int = 1000


def _preview_signals() -> tuple[Sig, ...]:
    sigs = [Sig("PreviewPage", 0, 8, False, 1, 0, 0, PREVIEW_PAGES - 1, "", "preview_page",
                "multiplexer: page p carries future speed samples 3p..3p+2", is_mux=True)]
    for p in range(PREVIEW_PAGES):
        for i in range(PREVIEW_PER_PAGE):
            k = p * PREVIEW_PER_PAGE + i
            sigs.append(Sig(f"PrevSpd{k:02d}", 8 + 16 * i, 16, False, 0.001, 0, 0, 65.535, "m/s",
                            f"preview_speed_mps[{k}]",
                            f"preview sample {k}: mean route speed over window {k} of length PreviewDt from now",
                            mux_ids=(p,)))
    return tuple(sigs)


MESSAGES: tuple[Msg, ...] = (
    Msg(0x10F, "PHEV_Sync", "PLANT", "EMS", (
        Sig("Step", 0, 16, False, 1, 0, 0, 65535, "", "step", "plant step counter k (wraps at 65536)"),
        Sig("SimTime", 16, 32, False, 0.001, 0, 0, 4294967.295, "s", "time_s", "simulated time of step k"),
        Sig("PreviewLen", 48, 8, False, 1, 0, 0, PREVIEW_MAX, "", "preview_len",
            "number of valid preview samples sent in PHEV_SpdPreview"),
        Sig("PreviewDt", 56, 8, False, 0.5, 0, 0, 127.5, "s", "preview_dt_s",
            "length of each preview window (sample j = mean route speed over [k + j*Dt, k + (j+1)*Dt))"),
    ), "sent last each step: the vehicle state of step k is complete, answer with EMS_Cmd"),
    Msg(0x110, "PHEV_VehState1", "PLANT", "EMS", (
        Sig("VehSpd", 0, 16, False, 0.001, 0, 0, 65.535, "m/s", "speed_mps", "vehicle speed v"),
        Sig("VehAccel", 16, 16, True, 0.001, 0, -32.768, 32.767, "m/s^2", "accel_mps2",
            "vehicle acceleration over the step"),
        Sig("DemPwr", 32, 16, True, 0.01, 0, -327.68, 327.67, "kW", "demand_power_kw",
            "power demand at the wheels P_dem (+ = traction)"),
        Sig("EngPwr", 48, 16, True, 0.01, 0, -327.68, 327.67, "kW", "eng_power_kw",
            "engine output power P_ICE of the last step"),
    ), "vehicle state 1"),
    Msg(0x111, "PHEV_VehState2", "PLANT", "EMS", (
        Sig("SOC", 0, 16, False, 2e-5, 0, 0, 1.3107, "frac", "soc_frac", "battery state of charge (0..1)"),
        Sig("CoolantTemp", 16, 16, False, 0.01, -50, -50, 605.35, "degC", "coolant_temp_c",
            "engine coolant temperature"),
        Sig("RemDist", 32, 24, False, 0.1, 0, 0, 1677721.5, "m", "remaining_distance_m",
            "distance to the destination d_rem"),
        Sig("EngOn", 56, 1, False, 1, 0, 0, 1, "", "eng_on", "engine running in the last step"),
        Sig("ModeAct", 57, 3, False, 1, 0, 0, 7, "", "mode",
            "mode of the last step: 0 ev, 1 series, 2 parallel, 3 power split"),
    ), "vehicle state 2"),
    Msg(0x112, "PHEV_SpdPreview", "PLANT", "EMS", _preview_signals(),
        "future speed preview V_FX (from digital maps in a vehicle; from the cycle here), multiplexed"),
    Msg(0x200, "EMS_Cmd", "EMS", "PLANT", (
        Sig("CmdType", 0, 2, False, 1, 0, 0, 3, "", "cmd_type",
            "multiplexer: 0 equivalence factor, 1 engine power request, 2 battery power request",
            is_mux=True),
        Sig("EquivFactor", 8, 16, False, 1e-4, 0, 0, 6.5535, "", "equiv_factor",
            "ECMS equivalence factor lambda (RL-ECMS, A-ECMS, ECMS)", mux_ids=(CMD_EF,)),
        Sig("EngPwrReq", 8, 16, True, 0.01, 0, -327.68, 327.67, "kW", "eng_power_req_kw",
            "engine power request (conventional RL)", mux_ids=(CMD_ENG_PWR,)),
        Sig("BatPwrReq", 8, 16, True, 0.01, 0, -327.68, 327.67, "kW", "bat_power_req_kw",
            "battery power request, + = discharge (rule-based)", mux_ids=(CMD_BAT_PWR,)),
        Sig("ModeReq", 24, 3, False, 1, 0, 0, 7, "", "mode_req",
            "mode request 0 ev, 1 series, 2 parallel, 3 power split, 7 none (plant chooses)"),
        Sig("EchoStep", 32, 16, False, 1, 0, 0, 65535, "", "echo_step", "the step k this command answers"),
        Sig("AliveCounter", 48, 4, False, 1, 0, 0, 15, "", "alive_counter", "rolling 0..15, +1 per command"),
        Sig("Checksum", 56, 8, False, 1, 0, 0, 255, "", "checksum",
            "(sum of bytes 0..6) xor 0xFF, mod 256"),
    ), "the energy-management command for step k"),
    Msg(0x201, "EMS_Status", "EMS", "PLANT", (
        Sig("Heartbeat", 0, 8, False, 1, 0, 0, 255, "", "heartbeat", "rolling 0..255, +1 per step"),
        Sig("ComputeTime", 8, 16, False, 10e-6, 0, 0, 0.65535, "s", "compute_time_s",
            "controller compute time for this step (10 us resolution, saturates at 0.655 s)"),
        Sig("FaultFlags", 24, 8, False, 1, 0, 0, 255, "", "fault_flags",
            "bit0 policy error (no command sent for this step)"),
        Sig("PreviewReqLen", 32, 8, False, 1, 0, 0, PREVIEW_MAX, "", "preview_req_len",
            "number of preview windows the controller needs"),
        Sig("PreviewReqDt", 40, 8, False, 0.5, 0, 0, 127.5, "s", "preview_req_dt_s",
            "preview window length the controller needs"),
    ), "controller heartbeat, status and the preview it needs"),
)

# What phevcal needs from a DBC: message -> {signal: unit}. A user DBC may add signals/frames.
REQUIRED: dict[str, dict[str, str]] = {m.name: {s.name: s.unit for s in m.signals} for m in MESSAGES}


def _signal_obj(s: Sig, receiver: str):
    from cantools.database.can import Signal
    from cantools.database.conversion import BaseConversion

    is_int = float(s.scale).is_integer() and float(s.offset).is_integer()
    conv = BaseConversion.factory(scale=int(s.scale) if is_int else s.scale,
                                  offset=int(s.offset) if is_int else s.offset, is_float=False)
    return Signal(name=s.name, start=s.start, length=s.length, byte_order="little_endian",
                  is_signed=s.signed, conversion=conv, minimum=s.minimum, maximum=s.maximum,
                  unit=s.unit or None, comment=s.comment, receivers=[receiver],
                  is_multiplexer=s.is_mux,
                  multiplexer_ids=list(s.mux_ids) if s.mux_ids else None,
                  multiplexer_signal=(_mux_name(s) if s.mux_ids else None))


def _mux_name(s: Sig) -> str:
    return "PreviewPage" if s.name.startswith("PrevSpd") else "CmdType"


def build_database():
    """The cantools Database of the table above."""
    from cantools.database.can import Database, Message, Node

    msgs = []
    for m in MESSAGES:
        msgs.append(Message(frame_id=m.frame_id, name=m.name, length=8,
                            signals=[_signal_obj(s, m.receiver) for s in m.signals],
                            comment=m.comment, senders=[m.sender], cycle_time=m.cycle_time_ms))
    return Database(messages=msgs, nodes=[Node("PLANT", comment="vehicle model (plant process)"),
                                          Node("EMS", comment="energy-management controller")],
                    version="phevcal-1")


def write_dbc(path) -> Path:
    """Write the DBC of the signal table (atomically)."""
    from phevcal.atomic import write_text_atomic

    return write_text_atomic(path, build_database().as_dbc_string())


def load_dbc(path=None):
    """Read a DBC file with cantools and check it carries what phevcal needs.

    Raises PhevcalError naming the file, the missing/ill-fitting signal and the fix.
    """
    import cantools

    path = Path(path) if path is not None else DEFAULT_DBC
    if not path.exists():
        raise PhevcalError("DBC file not found", file=path, fix="pass an existing .dbc file with --dbc")
    try:
        db = cantools.database.load_file(str(path), database_format="dbc", strict=True)
    except Exception as e:  # cantools raises several parse error types
        raise PhevcalError(f"cannot parse DBC: {str(e).splitlines()[0]}", file=path,
                           fix="check the file with 'python -m cantools dump FILE'") from None
    check_database(db, path)
    return db


def check_database(db, path="<dbc>") -> None:
    names = {m.name: m for m in db.messages}
    for mname, sigs in REQUIRED.items():
        if mname not in names:
            raise PhevcalError(f"DBC lacks the required message '{mname}'", file=path, channel=mname,
                               fix=f"add it (see {DEFAULT_DBC.name} shipped with phevcal)")
        msg = names[mname]
        have = {s.name: s for s in msg.signals}
        for sname, unit in sigs.items():
            if sname not in have:
                raise PhevcalError(f"DBC message '{mname}' lacks the required signal '{sname}'",
                                   file=path, channel=sname,
                                   fix=f"add signal {sname} (unit '{unit}') to {mname}, as in {DEFAULT_DBC.name}")
            got = (have[sname].unit or "")
            if got != unit:
                raise PhevcalError(f"signal '{mname}.{sname}' has unit '{got}', the plant needs '{unit}'",
                                   file=path, channel=sname, fix=f"rescale the signal to '{unit}'")


def quantisation(db=None) -> dict[str, float]:
    """phevcal key -> quantisation step (the DBC scale) of the signal carrying it."""
    db = db if db is not None else load_dbc()
    by_name = {s.name: s for m in MESSAGES for s in m.signals}
    out = {}
    for m in db.messages:
        for s in m.signals:
            if s.name in by_name and not s.is_multiplexer:
                key = by_name[s.name].key
                if key.startswith("preview_speed_mps["):
                    key = "preview_speed_mps"
                out[key] = float(s.scale)
    return out


# --------------------------------------------------------------------------- codec


def checksum(data: bytes) -> int:
    return (sum(data[:7]) & 0xFF) ^ 0xFF


@dataclass
class Command:
    """What the controller sends for one step."""

    kind: int  # CMD_EF | CMD_ENG_PWR | CMD_BAT_PWR
    value: float  # lambda (-), engine power (kW) or battery power (kW)
    mode_req: int | None = None
    step: int = 0
    alive: int = 0
    compute_time_s: float = 0.0
    fault_flags: int = 0
    preview_len: int = 0
    preview_dt_s: float = 1.0


@dataclass
class Codec:
    """Encode and decode phevcal quantities with a (checked) cantools database."""

    db: object
    saturated: dict = field(default_factory=dict)

    def __post_init__(self):
        self._m = {m.name: m for m in self.db.messages}
        self._by_id = {m.frame_id: m for m in self.db.messages}

    def _clip(self, mname: str, values: dict) -> dict:
        msg = self._m[mname]
        out = {}
        for k, v in values.items():
            s = msg.get_signal_by_name(k)
            v = float(v)
            lo, hi = s.minimum, s.maximum
            if not np.isfinite(v):
                self.saturated[k] = self.saturated.get(k, 0) + 1
                v = lo if lo is not None else 0.0
            if lo is not None and v < lo:
                self.saturated[k] = self.saturated.get(k, 0) + 1
                v = lo
            if hi is not None and v > hi:
                self.saturated[k] = self.saturated.get(k, 0) + 1
                v = hi
            # round to the raw grid here so that encode never rounds out of range
            raw = round((v - s.offset) / s.scale)
            out[k] = raw * s.scale + s.offset
        return out

    def _frame(self, mname: str, values: dict):
        import can

        msg = self._m[mname]
        data = msg.encode(self._clip(mname, values), scaling=True, strict=False)
        return can.Message(arbitration_id=msg.frame_id, data=data, is_extended_id=False)

    # ---- vehicle -> controller
    def encode_state(self, step: int, time_s: float, state: dict, preview_mps=(), preview_dt_s=1.0) -> list:
        preview = np.asarray(preview_mps, dtype=float)[:PREVIEW_MAX]
        frames = [
            self._frame("PHEV_VehState1", {"VehSpd": state["speed_mps"], "VehAccel": state["accel_mps2"],
                                           "DemPwr": state["demand_power_kw"], "EngPwr": state["eng_power_kw"]}),
            self._frame("PHEV_VehState2", {"SOC": state["soc_frac"], "CoolantTemp": state["coolant_temp_c"],
                                           "RemDist": state["remaining_distance_m"],
                                           "EngOn": 1 if state.get("eng_on") else 0,
                                           "ModeAct": int(state.get("mode", 0)) & 7}),
        ]
        n_pages = int(np.ceil(len(preview) / PREVIEW_PER_PAGE))
        for p in range(n_pages):
            vals = {"PreviewPage": p}
            for i in range(PREVIEW_PER_PAGE):
                k = p * PREVIEW_PER_PAGE + i
                vals[f"PrevSpd{k:02d}"] = preview[k] if k < len(preview) else 0.0
            frames.append(self._frame("PHEV_SpdPreview", vals))
        frames.append(self._frame("PHEV_Sync", {"Step": step % 65536, "SimTime": time_s,
                                                "PreviewLen": len(preview), "PreviewDt": preview_dt_s}))
        return frames

    def decode(self, frame) -> tuple[str, dict] | None:
        msg = self._by_id.get(frame.arbitration_id)
        if msg is None:
            return None
        return msg.name, msg.decode(bytes(frame.data), decode_choices=False, scaling=True)

    # ---- controller -> vehicle
    def encode_command(self, cmd: Command) -> list:
        import can

        vals = {"CmdType": cmd.kind, CMD_SIGNAL[cmd.kind]: cmd.value,
                "ModeReq": MODE_NONE if cmd.mode_req is None else int(cmd.mode_req),
                "EchoStep": cmd.step % 65536, "AliveCounter": cmd.alive % 16, "Checksum": 0}
        vals = self._clip("EMS_Cmd", vals)
        m = self._m["EMS_Cmd"]
        data = bytearray(m.encode(vals, scaling=True, strict=False))
        data[7] = checksum(bytes(data))
        f1 = can.Message(arbitration_id=m.frame_id, data=bytes(data), is_extended_id=False)
        f2 = self._frame("EMS_Status", {"Heartbeat": cmd.alive % 256, "ComputeTime": cmd.compute_time_s,
                                        "FaultFlags": cmd.fault_flags, "PreviewReqLen": cmd.preview_len,
                                        "PreviewReqDt": cmd.preview_dt_s})
        return [f1, f2]

    def decode_command(self, frame) -> Command | None:
        """A Command from an EMS_Cmd frame, or None (wrong frame / bad checksum)."""
        m = self._m["EMS_Cmd"]
        if frame.arbitration_id != m.frame_id:
            return None
        data = bytes(frame.data)
        if len(data) < 8 or data[7] != checksum(data):
            return None
        v = m.decode(data, decode_choices=False, scaling=True)
        kind = int(v["CmdType"])
        if kind not in CMD_SIGNAL:
            return None
        mode = int(v["ModeReq"])
        return Command(kind=kind, value=float(v[CMD_SIGNAL[kind]]),
                       mode_req=None if mode == MODE_NONE else mode,
                       step=int(v["EchoStep"]), alive=int(v["AliveCounter"]))

    def quantise_command(self, cmd: Command) -> Command:
        """The command as the plant will see it after encode/decode (for in-process references)."""
        out = self.decode_command(self.encode_command(cmd)[0])
        out.step, out.alive = cmd.step, cmd.alive
        return out


class StateAssembler:
    """Controller side: collect the frames of one step; ``feed`` returns the observation on Sync."""

    def __init__(self, codec: Codec):
        self.codec = codec
        self._cur: dict = {}
        self._preview: dict[int, float] = {}

    def feed(self, frame) -> dict | None:
        dec = self.codec.decode(frame)
        if dec is None:
            return None
        name, v = dec
        if name == "PHEV_VehState1":
            self._cur.update(speed_mps=v["VehSpd"], accel_mps2=v["VehAccel"],
                             demand_power_kw=v["DemPwr"], eng_power_kw=v["EngPwr"])
        elif name == "PHEV_VehState2":
            self._cur.update(soc_frac=v["SOC"], coolant_temp_c=v["CoolantTemp"],
                             remaining_distance_m=v["RemDist"], eng_on=bool(v["EngOn"]),
                             mode=int(v["ModeAct"]))
        elif name == "PHEV_SpdPreview":
            p = int(v["PreviewPage"])
            for i in range(PREVIEW_PER_PAGE):
                k = p * PREVIEW_PER_PAGE + i
                key = f"PrevSpd{k:02d}"
                if key in v:
                    self._preview[k] = float(v[key])
        elif name == "PHEV_Sync":
            n = int(v["PreviewLen"])
            obs = dict(self._cur)
            obs["step"] = int(v["Step"])
            obs["time_s"] = float(v["SimTime"])
            obs["preview_dt_s"] = float(v["PreviewDt"])
            obs["preview_speed_mps"] = np.array([self._preview.get(k, np.nan) for k in range(n)])
            self._preview = {}
            return obs
        return None


def quantise_state(codec: Codec, step: int, time_s: float, state: dict, preview_mps=(), preview_dt_s=1.0) -> dict:
    """The observation the controller will decode for this state (in-process, no bus)."""
    asm = StateAssembler(codec)
    obs = None
    for f in codec.encode_state(step, time_s, state, preview_mps, preview_dt_s):
        obs = asm.feed(f) or obs
    return obs
