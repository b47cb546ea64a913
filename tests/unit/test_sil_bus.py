"""The loopback socket CAN interface: two processes, loopback only, clear errors."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import can
import pytest

from phevcal.errors import PhevcalError
from phevcal.sil.bus import FaultyBus, SocketBus, open_bus

ECHO = textwrap.dedent("""
    import sys, can
    from phevcal.sil.bus import open_bus
    b = open_bus(sys.argv[1], "client")
    for _ in range(int(sys.argv[2])):
        m = b.recv(5.0)
        b.send(can.Message(arbitration_id=m.arbitration_id + 1, data=bytes(reversed(m.data)),
                           is_extended_id=m.is_extended_id))
    b.shutdown()
""")


@pytest.mark.parametrize("spec", ["unix", "tcp"])
def test_two_processes_exchange_frames(spec):
    srv = open_bus(spec, "server")
    try:
        n = 20
        peer = subprocess.Popen([sys.executable, "-c", ECHO, srv.channel, str(n)])
        srv.accept(20.0)
        for i in range(n):
            data = bytes((i + j) % 256 for j in range(8))
            ext = i % 2 == 1
            srv.send(can.Message(arbitration_id=0x100 + i, data=data, is_extended_id=ext))
            r = srv.recv(5.0)
            assert r.arbitration_id == 0x101 + i and bytes(r.data) == data[::-1] and r.is_extended_id == ext
        assert peer.wait(10) == 0
    finally:
        srv.shutdown()


def test_peer_gone_is_an_error_not_a_hang():
    srv = open_bus("unix", "server")
    try:
        peer = subprocess.Popen([sys.executable, "-c", ECHO, srv.channel, "0"])
        srv.accept(20.0)
        peer.wait(10)
        with pytest.raises(can.CanOperationError, match="peer closed"):
            srv.recv(5.0)
    finally:
        srv.shutdown()


def test_registered_with_python_can():
    b = can.Bus(interface="phevcal_socket", channel="tcp:127.0.0.1:0", role="server")
    try:
        assert isinstance(b, SocketBus) and b.channel.startswith("tcp:127.0.0.1:")
        assert not b.channel.endswith(":0")  # the OS picked a port
    finally:
        b.shutdown()


@pytest.mark.parametrize("spec,match", [
    ("tcp:10.1.2.3:5000", "not loopback"),
    ("tcp:0.0.0.0:5000", "not loopback"),
    ("udp_multicast:239.0.0.1", "not allowed"),
    ("socketcan:phevcalnope0", "cannot open CAN channel 'phevcalnope0'"),
    ("bogus", "unknown bus"),
])
def test_bad_channels_fail_clearly(spec, match):
    with pytest.raises(PhevcalError, match=match):
        open_bus(spec, "server")


def test_client_without_server_fails_clearly(tmp_path):
    with pytest.raises(PhevcalError, match="cannot connect"):
        open_bus(f"unix:{tmp_path / 'none.sock'}", "client", connect_timeout_s=0.2)


def test_virtual_bus_in_one_process():
    a, b = open_bus("virtual:t1", "server"), open_bus("virtual:t1", "client")
    try:
        a.send(can.Message(arbitration_id=5, data=b"\x01\x02", is_extended_id=False))
        r = b.recv(1.0)
        assert r.arbitration_id == 5 and bytes(r.data) == b"\x01\x02"
    finally:
        a.shutdown()
        b.shutdown()


def test_faulty_bus_drops_the_stated_fraction_reproducibly():
    def run(seed):
        a, b = open_bus("virtual:t2", "server"), open_bus("virtual:t2", "client")
        fb = FaultyBus(a, drop_frac=0.2, seed=seed)
        for i in range(500):
            fb.send(can.Message(arbitration_id=1, data=bytes([i % 256]), is_extended_id=False))
        got = []
        while (m := b.recv(0.05)) is not None:
            got.append(m.data[0])
        a.shutdown()
        b.shutdown()
        return fb.n_dropped, got

    n1, got1 = run(3)
    n2, got2 = run(3)
    assert n1 == n2 and got1 == got2 and len(got1) == 500 - n1
    assert 60 < n1 < 140  # 20 % of 500 = 100, binomial sd ~9
