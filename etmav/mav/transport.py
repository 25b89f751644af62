"""Byte transports under a MAVLink link: a UDP socket (one datagram per read, the kernel's arrival
stamp with it) or a serial port (a byte stream). Non-blocking; no clock is read here.

Arrival stamps: on Linux a UDP socket asks the kernel to stamp every datagram on arrival
(``SO_TIMESTAMPNS``, from ``recvmsg``'s ancillary data, CLOCK_REALTIME), so that a caller can count
the time a datagram waited in the socket's queue. Elsewhere :attr:`UdpTransport.rx_stamp_s` stays
None and callers fall back to a clock read just before the read.
"""

from __future__ import annotations

import os
import socket
import struct
import sys
from typing import Any

from etmav.core.errors import ConfigError, ProtocolError
from etmav.mav.url import Endpoint

MAX_DATAGRAM = 65535
#: Linux's SO_TIMESTAMPNS (= SCM_TIMESTAMPNS; Python's socket module does not name it); a
#: struct timespec of two native longs follows in the control message.
SO_TIMESTAMPNS = 35
_TIMESPEC = struct.Struct("@ll")
_ANCBUF = socket.CMSG_SPACE(_TIMESPEC.size) if hasattr(socket, "CMSG_SPACE") else 0
SERIAL_READ_BYTES = 4096


class UdpTransport:
    """``udpin``: bound to HOST:PORT, sending to ``peer`` once it is set (by the link, from a
    valid frame of its autopilot); ``udpout``: sending to HOST:PORT from an ephemeral port.

    The bind does not set SO_REUSEADDR: a port another process holds is an error at start, not
    a silent theft of its traffic.
    """

    datagrams = True

    def __init__(self, ep: Endpoint) -> None:
        self.endpoint = ep
        self.peer: tuple[str, int] | None = None
        #: sender of the newest datagram
        self.last_sender: tuple[str, int] | None = None
        #: kernel arrival time (s since the epoch) of the newest datagram, None if unknown
        self.rx_stamp_s: float | None = None
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if ep.kind == "udpin":
                sock.bind((ep.host, ep.port))
            else:
                self.peer = (socket.gethostbyname(ep.host), ep.port)
        except OSError as exc:
            sock.close()
            what = "bind" if ep.kind == "udpin" else "resolve"
            raise ProtocolError(
                f"cannot {what} {ep.host}:{ep.port}: {exc.strerror or exc}"
                + (" (is another etmav or MAVLink client on that port?)" if what == "bind" else "")
            ) from exc
        sock.setblocking(False)
        self.sock = sock
        self.kernel_stamps = False
        if sys.platform.startswith("linux") and _ANCBUF:
            try:
                sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
                self.kernel_stamps = True
            except OSError:
                self.kernel_stamps = False

    def fileno(self) -> int:
        return self.sock.fileno()

    @property
    def local_port(self) -> int:
        return int(self.sock.getsockname()[1])

    def read(self) -> bytes | None:
        """One datagram, None when nothing is waiting."""
        self.rx_stamp_s = None
        try:
            if self.kernel_stamps:
                data, anc, _flags, addr = self.sock.recvmsg(MAX_DATAGRAM, _ANCBUF)
                for level, kind, cdata in anc:
                    if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                        sec, nsec = _TIMESPEC.unpack_from(cdata)
                        self.rx_stamp_s = sec + nsec * 1e-9
            else:
                data, addr = self.sock.recvfrom(MAX_DATAGRAM)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError:  # ICMP port unreachable on Linux surfaces here
            return None
        self.last_sender = (addr[0], addr[1])
        return bytes(data)

    def write(self, frame: bytes) -> bool:
        """Send one datagram to the peer; False when there is none yet or the send failed."""
        return self.peer is not None and self.write_to(frame, self.peer)

    def write_to(self, frame: bytes, address: tuple[str, int]) -> bool:
        """Send one datagram to ``address`` (a server's answer to one of its clients)."""
        try:
            self.sock.sendto(frame, address)
        except OSError:
            return False
        return True

    def close(self) -> None:
        self.sock.close()


class SerialTransport:
    """A serial port through pyserial (the ``serial`` extra): a byte stream, no arrival stamps."""

    datagrams = False
    rx_stamp_s: float | None = None
    kernel_stamps = False
    last_sender: tuple[str, int] | None = None

    def __init__(self, ep: Endpoint) -> None:
        self.endpoint = ep
        if ep.device.startswith("/") and not os.path.exists(ep.device):
            raise ProtocolError(
                f"serial device {ep.device} is missing (not plugged in? see ls /dev/tty*)"
            )
        try:
            import serial  # optional: only serial links need pyserial
        except ImportError as exc:
            raise ConfigError(
                "--connect", f"serial links need pyserial: pip install 'etmav[serial]' ({exc})"
            ) from exc
        try:
            self.port: Any = serial.Serial(ep.device, ep.baud, timeout=0, write_timeout=0)
        except (OSError, ValueError) as exc:
            raise ProtocolError(f"cannot open {ep.device}: {exc}") from exc
        self.peer = (ep.device, ep.baud)

    def fileno(self) -> int:
        return int(self.port.fileno())

    def read(self) -> bytes | None:
        data = self.port.read(SERIAL_READ_BYTES)
        return bytes(data) if data else None

    def write(self, frame: bytes) -> bool:
        try:
            self.port.write(frame)
        except (OSError, ValueError):
            return False
        return True

    def close(self) -> None:
        self.port.close()


Transport = UdpTransport | SerialTransport


def open_transport(ep: Endpoint) -> Transport:
    return SerialTransport(ep) if ep.kind == "serial" else UdpTransport(ep)
