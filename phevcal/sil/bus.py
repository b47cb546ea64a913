"""CAN buses for the SIL bench: a loopback socket plug-in for python-can, and ``open_bus``.

``SocketBus`` is a small python-can interface (``can.BusABC``) that carries classic CAN frames
between two processes on *this* machine over a Unix-domain stream socket or a TCP socket bound
to 127.0.0.1. It never uses multicast and refuses any non-loopback address. One side is the
``server`` (binds, accepts one peer), the other the ``client``. Importing this module registers
it with python-can as interface ``phevcal_socket``, so ``can.Bus(interface="phevcal_socket",
channel="unix:/tmp/x.sock", role="server")`` works too.

Wire format, one record per frame (24 bytes, little endian):
``<d`` timestamp, ``<I`` arbitration id, ``<B`` flags (bit0 extended, bit1 remote, bit2 error),
``<B`` dlc, 2 pad bytes, 8 data bytes.

Bus specifications accepted by ``open_bus`` (and ``phevcal sil --bus``):
``unix`` / ``unix:PATH``      Unix-domain socket (default; a temporary path when none is given)
``tcp`` / ``tcp:127.0.0.1:PORT``  loopback TCP (PORT 0 or none: the OS picks one)
``virtual[:CHANNEL]``         python-can's in-process virtual bus (plant and controller threads)
``socketcan:IFACE``           a SocketCAN interface (hardware, or vcan) -- passthrough
"""

from __future__ import annotations

import os
import select
import socket
import struct
import tempfile
import time
from pathlib import Path

import can

from phevcal.errors import PhevcalError

_REC = struct.Struct("<dIBB2x8s")
LOOPBACK_HOSTS = {"127.0.0.1", "localhost"}


def _parse(channel: str):
    """('unix', path) or ('tcp', ('127.0.0.1', port))."""
    kind, _, rest = str(channel).partition(":")
    if kind == "unix":
        if not rest:
            raise PhevcalError("unix channel needs a path", channel=channel, fix="use unix:/tmp/name.sock")
        return "unix", rest
    if kind == "tcp":
        host, _, port = rest.rpartition(":") if rest else ("127.0.0.1", "", "0")
        host = host or "127.0.0.1"
        if host not in LOOPBACK_HOSTS:
            raise PhevcalError(f"address '{host}' is not loopback; the SIL socket bus stays on this machine",
                               channel=channel, fix="use tcp:127.0.0.1:PORT (or a unix: socket)")
        try:
            p = int(port or 0)
        except ValueError:
            raise PhevcalError(f"bad TCP port '{port}'", channel=channel, fix="use tcp:127.0.0.1:PORT") from None
        return "tcp", ("127.0.0.1", p)
    raise PhevcalError(f"unknown socket channel '{channel}'", channel=channel,
                       fix="use unix:PATH or tcp:127.0.0.1:PORT")


class SocketBus(can.BusABC):
    """Point-to-point CAN over a local stream socket (python-can interface ``phevcal_socket``)."""

    def __init__(self, channel: str, role: str = "client", connect_timeout_s: float = 10.0,
                 receive_own_messages: bool = False, **kwargs):
        self._kind, self._addr = _parse(channel)
        self.role = role
        self._buf = b""
        self._conn = None
        self._listener = None
        self._closed = False
        if role == "server":
            fam = socket.AF_UNIX if self._kind == "unix" else socket.AF_INET
            ls = socket.socket(fam, socket.SOCK_STREAM)
            try:
                if self._kind == "unix":
                    if os.path.exists(self._addr):
                        raise PhevcalError("socket path exists (another bench running?)", file=self._addr,
                                           fix="remove the stale socket file or choose another path")
                    ls.bind(self._addr)
                else:
                    ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                    ls.bind(self._addr)
                    self._addr = ls.getsockname()
                ls.listen(1)
            except OSError as e:
                ls.close()
                raise PhevcalError(f"cannot open CAN socket channel: {e.strerror or e}", channel=channel,
                                   fix="choose another path/port") from None
            self._listener = ls
        elif role == "client":
            self._connect(connect_timeout_s, channel)
        else:
            raise ValueError(role)
        self.channel_info = self.channel
        super().__init__(channel=self.channel, **kwargs)

    @property
    def channel(self) -> str:
        if self._kind == "unix":
            return f"unix:{self._addr}"
        return f"tcp:{self._addr[0]}:{self._addr[1]}"

    def _connect(self, timeout_s: float, channel):
        fam = socket.AF_UNIX if self._kind == "unix" else socket.AF_INET
        t_end = time.monotonic() + timeout_s
        last = None
        while time.monotonic() < t_end:
            s = socket.socket(fam, socket.SOCK_STREAM)
            try:
                s.connect(self._addr)
                self._setup(s)
                return
            except OSError as e:
                last = e
                s.close()
                time.sleep(0.02)
        raise PhevcalError(f"cannot connect to CAN socket channel: {last}", channel=channel,
                           fix="start the server side first, or check the path/port")

    def _setup(self, s):
        if self._kind == "tcp":
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        s.setblocking(True)
        self._conn = s

    def accept(self, timeout_s: float = 10.0) -> None:
        """Server: wait for the peer to connect."""
        if self._conn is not None:
            return
        r, _, _ = select.select([self._listener], [], [], timeout_s)
        if not r:
            raise PhevcalError(f"no controller connected within {timeout_s:.0f} s", channel=self.channel,
                               fix="check that the controller process started (see its log)")
        conn, _ = self._listener.accept()
        self._setup(conn)

    @property
    def connected(self) -> bool:
        return self._conn is not None and not self._closed

    def send(self, msg: can.Message, timeout=None) -> None:
        if self._conn is None:
            raise can.CanOperationError("socket bus not connected")
        flags = (1 if msg.is_extended_id else 0) | (2 if msg.is_remote_frame else 0) | (4 if msg.is_error_frame else 0)
        data = bytes(msg.data)[:8].ljust(8, b"\0")
        rec = _REC.pack(msg.timestamp or time.time(), msg.arbitration_id, flags, msg.dlc, data)
        try:
            self._conn.sendall(rec)
        except OSError as e:
            raise can.CanOperationError(f"peer gone: {e}") from None

    def _recv_internal(self, timeout):
        if self._conn is None:
            if self._listener is not None:
                self.accept(timeout if timeout is not None else 10.0)
            else:
                raise can.CanOperationError("socket bus not connected")
        t_end = None if timeout is None else time.monotonic() + timeout
        while len(self._buf) < _REC.size:
            left = None if t_end is None else max(0.0, t_end - time.monotonic())
            r, _, _ = select.select([self._conn], [], [], left)
            if not r:
                return None, False
            chunk = self._conn.recv(65536)
            if not chunk:
                raise can.CanOperationError("peer closed the CAN socket")
            self._buf += chunk
        rec, self._buf = self._buf[:_REC.size], self._buf[_REC.size:]
        ts, arb, flags, dlc, data = _REC.unpack(rec)
        msg = can.Message(timestamp=ts, arbitration_id=arb, is_extended_id=bool(flags & 1),
                          is_remote_frame=bool(flags & 2), is_error_frame=bool(flags & 4),
                          dlc=dlc, data=data[:dlc], channel=self.channel)
        return msg, False

    def shutdown(self) -> None:
        if self._closed:
            return
        self._closed = True
        for s in (self._conn, self._listener):
            if s is not None:
                try:
                    s.close()
                except OSError:
                    pass
        if self._kind == "unix" and self.role == "server":
            try:
                os.unlink(self._addr)
                d = Path(self._addr).parent
                if d.name.startswith("phevcal-sil-"):
                    d.rmdir()  # the temporary directory default_unix_path() made
            except OSError:
                pass
        super().shutdown()


def _register() -> None:
    """Register ``phevcal_socket`` with python-can (also declared as a ``can.interface`` entry point)."""
    import can.interfaces
    import can.util

    if "phevcal_socket" not in can.interfaces.BACKENDS or "phevcal_socket" not in can.util.VALID_INTERFACES:
        can.interfaces.BACKENDS["phevcal_socket"] = ("phevcal.sil.bus", "SocketBus")
        valid = frozenset(can.interfaces.BACKENDS)
        can.interfaces.VALID_INTERFACES = valid
        can.util.VALID_INTERFACES = valid


_register()


def default_unix_path() -> str:
    d = tempfile.mkdtemp(prefix="phevcal-sil-")
    return str(Path(d) / "can.sock")


def open_bus(spec: str, role: str, **kw):
    """Open a bus from a spec (see module doc). Errors are PhevcalError naming the channel."""
    spec = spec or "unix"
    kind, _, rest = spec.partition(":")
    if kind == "unix":
        return SocketBus(f"unix:{rest or default_unix_path()}", role=role, **kw)
    if kind == "tcp":
        return SocketBus(f"tcp:{rest or '127.0.0.1:0'}", role=role, **kw)
    if kind == "virtual":
        return can.Bus(interface="virtual", channel=rest or "phevcal-sil", receive_own_messages=False)
    if kind == "socketcan":
        if not rest:
            raise PhevcalError("socketcan needs an interface name", channel=spec, fix="use socketcan:can0 (or vcan0)")
        try:
            return can.Bus(interface="socketcan", channel=rest)
        except Exception as e:  # OSError, CanInitializationError, ...
            raise PhevcalError(f"cannot open CAN channel '{rest}': {e}", channel=spec,
                               fix=f"check 'ip link show {rest}' (is it up? for a test bus: "
                                   f"ip link add dev {rest} type vcan && ip link set up {rest})") from None
    if kind == "udp_multicast":
        raise PhevcalError("udp_multicast is not allowed: the SIL bench stays on this machine", channel=spec,
                           fix="use unix, tcp:127.0.0.1:PORT, virtual or socketcan:IFACE")
    raise PhevcalError(f"unknown bus '{spec}'", channel=spec,
                       fix="use unix[:PATH], tcp[:127.0.0.1:PORT], virtual[:NAME] or socketcan:IFACE")


class FaultyBus:
    """Wraps a bus on the sending side: drops a fraction of frames and delays another fraction.

    Seeded (``numpy.random.default_rng(seed)``) so a fault run is reproducible. Delayed frames are
    held and sent ``delay_s`` later (checked on every send/recv call), i.e. they arrive late.
    """

    def __init__(self, bus, drop_frac=0.0, delay_frac=0.0, delay_s=0.0, seed=0, only_ids=None):
        import numpy as np

        self.bus = bus
        self.drop_frac, self.delay_frac, self.delay_s = float(drop_frac), float(delay_frac), float(delay_s)
        self.rng = np.random.default_rng(seed)
        self.only_ids = set(only_ids) if only_ids else None
        self._held: list[tuple[float, can.Message]] = []
        self.n_dropped = 0
        self.n_delayed = 0

    def _flush(self):
        now = time.monotonic()
        keep = []
        for t, m in self._held:
            if t <= now:
                self.bus.send(m)
            else:
                keep.append((t, m))
        self._held = keep

    def send(self, msg, timeout=None):
        self._flush()
        if self.only_ids is None or msg.arbitration_id in self.only_ids:
            u = self.rng.random()
            if u < self.drop_frac:
                self.n_dropped += 1
                return
            if u < self.drop_frac + self.delay_frac:
                self.n_delayed += 1
                self._held.append((time.monotonic() + self.delay_s, msg))
                return
        self.bus.send(msg, timeout)

    def recv(self, timeout=None):
        if self._held:
            nxt = min(t for t, _ in self._held) - time.monotonic()
            t = max(0.0, nxt) if timeout is None else max(0.0, min(timeout, nxt))
            m = self.bus.recv(t)
            self._flush()
            return m
        return self.bus.recv(timeout)

    def shutdown(self):
        self.bus.shutdown()
