"""Byte transports under a MAVLink link: a UDP socket (one datagram per read, the kernel's arrival
stamp with it) or a serial port (a byte stream). Non-blocking; no clock is read here.

Arrival stamps: on Linux a UDP socket asks the kernel to stamp every datagram on arrival
(``SO_TIMESTAMPNS``, from ``recvmsg``'s ancillary data, CLOCK_REALTIME), so that a caller can count
the time a datagram waited in the socket's queue. Elsewhere :attr:`UdpTransport.rx_stamp_s` stays
None and callers fall back to a clock read just before the read.
"""

from __future__ import annotations

import contextlib
import os
import socket
import struct
import sys
from typing import Any

from etmav.core.errors import ConfigError, ProtocolError
from etmav.core.ports import bind_error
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
            if ep.kind == "udpin":
                raise ProtocolError(bind_error(ep.host, ep.port, exc)) from exc
            raise ProtocolError(
                f"cannot resolve {ep.host}:{ep.port}: {exc.strerror or exc}"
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
        self.last_sender = addr  # (host, port): AF_INET's address is that tuple
        return data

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
    """A serial port through pyserial (the ``serial`` extra): a byte stream, no arrival stamps.

    Opened exclusively (a second process on the same port is an error at start, as a UDP port
    another process holds is), raw, 8N1, at the endpoint's baud. A port that fails while open (a
    USB adapter pulled out, an autopilot that reboots and re-enumerates its USB port) is closed
    and counted in :attr:`errors`; each later read tries to open it again, and until then
    :meth:`fileno` is a descriptor that is never readable, so that a caller's ``select`` waits
    its time-out instead of spinning on a dead port.
    """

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
        self._serial: Any = serial
        self.errors = 0
        self._idle_r, self._idle_w = os.pipe()  # never written: the dead port's stand-in
        try:
            self.port: Any = self._open()
        except (OSError, ValueError) as exc:
            self._close_idle()
            raise ProtocolError(f"cannot open {ep.device}: {exc}") from exc
        self.peer = (ep.device, ep.baud)

    def _open(self) -> Any:
        ep = self.endpoint
        return self._serial.Serial(ep.device, ep.baud, timeout=0, write_timeout=0, exclusive=True)

    def fileno(self) -> int:
        return self._idle_r if self.port is None else int(self.port.fileno())

    def read(self) -> bytes | None:
        if self.port is None and not self._reopen():
            return None
        try:
            data = self.port.read(SERIAL_READ_BYTES)
        except (OSError, ValueError, TypeError):  # SerialException is an OSError
            self._fail()
            return None
        return bytes(data) if data else None

    def write(self, frame: bytes) -> bool:
        if self.port is None:
            return False
        try:
            self.port.write(frame)
        except (OSError, ValueError, TypeError):
            self._fail()
            return False
        return True

    def _fail(self) -> None:
        self.errors += 1
        with contextlib.suppress(OSError, ValueError, TypeError):
            self.port.close()
        self.port = None

    def _reopen(self) -> bool:
        if not os.path.exists(self.endpoint.device):
            return False
        try:
            self.port = self._open()
        except (OSError, ValueError):
            return False
        return True

    def _close_idle(self) -> None:
        for fd in (self._idle_r, self._idle_w):
            with contextlib.suppress(OSError):
                os.close(fd)

    def close(self) -> None:
        if self.port is not None:
            with contextlib.suppress(OSError, ValueError, TypeError):
                self.port.close()
            self.port = None
        self._close_idle()


Transport = UdpTransport | SerialTransport


def open_transport(ep: Endpoint) -> Transport:
    return SerialTransport(ep) if ep.kind == "serial" else UdpTransport(ep)
