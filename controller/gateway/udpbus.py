"""A CAN bus that crosses processes on one machine: python-can interface ``udp_loopback``.

Without SocketCAN's vcan (a kernel module this host does not have) two processes cannot share a python-can bus:
the ``virtual`` interface lives in one process. This interface is a broadcast bus over UDP datagrams on
127.0.0.1 only (never another address): every endpoint binds an ephemeral loopback port and registers it as a
file ``<pid>-<port>`` in the channel directory; a send goes to every other registered endpoint. One datagram is
one frame, so frames are never split or merged, and loopback delivery keeps their order.

    bus = can.Bus(interface="udp_loopback", channel="/tmp/fivebar-bus")   # any directory; created if missing

Registered through python-can's ``can.interface`` entry point (pyproject.toml), so ``can.Bus`` and every tool
built on it (``canopen.Network``, ``can.Logger``) take it by name. Endpoints of dead processes (a killed drive
simulator) are dropped from the directory when the next sender rescans it. A receiver that falls far behind
loses frames once its socket buffer is full, as a CAN controller loses them when its FIFO overflows
(``rx_dropped`` is not observable; ``tx_errors`` counts the datagrams the kernel refused).
"""

from __future__ import annotations

import errno
import os
import select
import socket
import struct
import time
from pathlib import Path

import can

_HEAD = struct.Struct("<IBB")  # arbitration id, flags, dlc; then the data bytes
_EXT, _RTR, _ERR, _FD, _BRS, _ESI = 1, 2, 4, 8, 16, 32
HOST = "127.0.0.1"


def encode(msg: can.Message) -> bytes:
    flags = ((_EXT if msg.is_extended_id else 0) | (_RTR if msg.is_remote_frame else 0)
             | (_ERR if msg.is_error_frame else 0) | (_FD if msg.is_fd else 0)
             | (_BRS if msg.bitrate_switch else 0) | (_ESI if msg.error_state_indicator else 0))
    return _HEAD.pack(msg.arbitration_id, flags, msg.dlc) + bytes(msg.data)


def decode(buf: bytes, timestamp: float, channel: str) -> can.Message | None:
    """A frame from a datagram; None for a datagram that is not one (wrong size, bad flags)."""
    if len(buf) < _HEAD.size:
        return None
    aid, flags, dlc = _HEAD.unpack_from(buf)
    data = buf[_HEAD.size:]
    if len(data) > 64 or (not flags & _FD and len(data) > 8) or aid > 0x1FFFFFFF:
        return None
    return can.Message(timestamp=timestamp, arbitration_id=aid, is_extended_id=bool(flags & _EXT),
                       is_remote_frame=bool(flags & _RTR), is_error_frame=bool(flags & _ERR),
                       is_fd=bool(flags & _FD), bitrate_switch=bool(flags & _BRS),
                       error_state_indicator=bool(flags & _ESI), dlc=dlc if flags & _RTR else len(data),
                       data=None if flags & _RTR else data, channel=channel, check=False)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class UdpLoopbackBus(can.BusABC):
    """A broadcast CAN bus between processes of one machine, over UDP on 127.0.0.1."""

    def __init__(self, channel: str | os.PathLike, receive_own_messages: bool = False, **kwargs) -> None:
        self.dir = Path(channel)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind((HOST, 0))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.receive_own = receive_own_messages
        self.entry = self.dir / f"{os.getpid()}-{self.port}"
        self.entry.touch()
        self._peers: list[tuple[str, int]] = []
        self._mtime = -1
        self.tx_errors = 0
        self.channel_info = f"udp_loopback {self.dir} port {self.port}"
        self._channel = str(self.dir)
        super().__init__(channel=str(self.dir), **kwargs)

    def _refresh(self) -> None:
        """Re-read the endpoints when the directory changed (one stat per send otherwise)."""
        try:
            m = os.stat(self.dir).st_mtime_ns
        except FileNotFoundError:
            self._peers = []
            return
        if m == self._mtime:
            return
        self._mtime = m
        peers = []
        for e in os.scandir(self.dir):
            pid, _, port = e.name.partition("-")
            if not (pid.isdigit() and port.isdigit()):
                continue
            if not _alive(int(pid)):
                try:
                    os.unlink(e.path)  # a dead process's endpoint
                except FileNotFoundError:
                    pass
                continue
            if int(port) != self.port or self.receive_own:
                peers.append((HOST, int(port)))
        self._peers = peers

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._refresh()
        buf = encode(msg)
        for peer in self._peers:
            try:
                self.sock.sendto(buf, peer)
            except OSError as exc:
                if exc.errno not in (errno.ECONNREFUSED, errno.ENOBUFS, errno.EAGAIN):
                    raise can.CanOperationError(f"udp_loopback send: {exc}") from exc
                self.tx_errors += 1

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        # select(), not a socket timeout: CPython turns a socket timeout into poll() milliseconds, rounded up,
        # so a 0.3 ms wait would last 1 ms; select takes microseconds
        end = None if timeout is None else time.perf_counter() + timeout
        while True:
            try:
                buf = self.sock.recv(128)
            except BlockingIOError:
                if end is None:
                    select.select([self.sock], [], [])
                    continue
                remaining = end - time.perf_counter()
                if remaining <= 0 or not select.select([self.sock], [], [], remaining)[0]:
                    return None, False
                continue
            msg = decode(buf, time.time(), self._channel)
            if msg is not None:
                return msg, False
            # not a frame: ignore it and wait on (a stray datagram must not look like a timeout)

    def fileno(self) -> int:
        return self.sock.fileno()

    def shutdown(self) -> None:
        super().shutdown()
        try:
            self.entry.unlink()
        except FileNotFoundError:
            pass
        self.sock.close()

    @staticmethod
    def _detect_available_configs() -> list[dict]:
        return []
