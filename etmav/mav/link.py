"""A MAVLink link: a transport (UDP or serial) plus pymavlink's MAVLink 2 codec, every frame in and
out copied to a .tlog.

URLs, as pymavlink and PX4's docs write them:

- ``udpin:HOST:PORT``: bind HOST:PORT, answer whoever sent last (PX4 SITL's offboard link is
  ``udpin:127.0.0.1:14540``);
- ``udpout:HOST:PORT`` (or ``udp:``): send to HOST:PORT from an ephemeral port;
- ``serial:/dev/ttyACM0:921600`` or a bare device path ``/dev/ttyUSB0[:BAUD]``: a serial port
  (through pymavlink's serial support, which needs pyserial); a device that does not exist is
  reported as missing.

Any of them may end in ``?sysid=N``: the autopilot's MAVLink system id on that link (e.g.
``udpin:127.0.0.1:14541?sysid=2``, PX4 SITL instance 1), the same as ``etmav fly --system-id``.

Non-blocking: :meth:`Link.wait` selects on the transport with a timeout, :meth:`Link.recv` drains
what is there. The link never reads a clock.

Arrival time stamps: on Linux a UDP link asks the kernel to stamp every datagram on arrival
(``SO_TIMESTAMPNS``, read from ``recvmsg``'s ancillary data, CLOCK_REALTIME); after
:meth:`Link.recv_one` :attr:`Link.rx_stamp_s` holds that stamp (seconds since the epoch), so that
a caller can count the time a datagram waited in the socket's queue. Elsewhere (other systems,
serial links) it is None and callers fall back to a clock read just before the read.
"""

from __future__ import annotations

import dataclasses
import os
import select
import socket
import struct
import sys
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from etmav.core.errors import ConfigError, ProtocolError
from etmav.mav import fast
from etmav.mav.tlog import TlogWriter

#: MAV_COMP_ID_ONBOARD_COMPUTER: the component id MAVLink reserves for a companion computer.
COMPANION_COMPONENT_ID = 191
#: Our default system id: MAVSDK's ground-station id is 245; a companion may share the
#: vehicle's id, but a distinct one keeps the tlog readable.
COMPANION_SYSTEM_ID = 245
_MAX_DATAGRAM = 65535
#: Linux's SO_TIMESTAMPNS (= SCM_TIMESTAMPNS; Python's socket module does not name it); a
#: struct timespec of two native longs follows in the control message.
SO_TIMESTAMPNS = 35
_TIMESPEC = struct.Struct("@ll")
_ANCBUF = socket.CMSG_SPACE(_TIMESPEC.size) if hasattr(socket, "CMSG_SPACE") else 0


@dataclass(frozen=True)
class Endpoint:
    kind: str  # "udpin" | "udpout" | "serial"
    host: str
    port: int
    device: str = ""
    baud: int = 57600
    system_id: int | None = None  # ``?sysid=N``: the autopilot's system id


def parse_url(url: str) -> Endpoint:
    """Split a connection URL; a bad one is a ConfigError naming the rule."""
    url, _, query = url.partition("?")
    sysid: int | None = None
    if query:
        key, _, value = query.partition("=")
        if key not in ("sysid", "system_id"):
            raise ConfigError("--connect", f"the only URL option is ?sysid=N, got ?{query!r}")
        try:
            sysid = int(value)
        except ValueError as exc:
            raise ConfigError("--connect", f"sysid must be an integer, got {value!r}") from exc
        if not 1 <= sysid <= 255:
            raise ConfigError("--connect", f"sysid must be in 1..255, got {sysid}")
    return dataclasses.replace(_parse_url(url), system_id=sysid)


def _parse_url(url: str) -> Endpoint:
    if url.startswith(("/dev/", "serial:")) or url.upper().startswith("COM"):
        rest = url.removeprefix("serial:")
        dev, _, baud = rest.partition(":")
        try:
            return Endpoint("serial", "", 0, device=dev, baud=int(baud) if baud else 57600)
        except ValueError as exc:
            raise ConfigError("--connect", f"serial baud must be an integer, got {baud!r}") from exc
    kind, sep, rest = url.partition(":")
    kind = kind.lower()
    if kind == "udp":
        kind = "udpout"
    rest = rest.lstrip("/")  # also take MAVSDK's udpin://host:port
    host, _, port_s = rest.rpartition(":")
    if not sep or kind not in ("udpin", "udpout") or not host:
        raise ConfigError(
            "--connect",
            f"must be udpin:HOST:PORT, udpout:HOST:PORT or a serial device, got {url!r}",
        )
    try:
        port = int(port_s)
    except ValueError as exc:
        raise ConfigError(
            "--connect", f"port must be an integer, got {port_s!r} in {url!r}"
        ) from exc
    if not 0 <= port < 65536 or (port == 0 and kind == "udpout"):
        raise ConfigError("--connect", f"port must be in 1..65535, got {port}")
    return Endpoint(kind, host, port)


@dataclass
class LinkCounters:
    packets_in: int = 0
    packets_out: int = 0
    bytes_in: int = 0
    bytes_out: int = 0
    bad_in: int = 0
    skipped_in: int = 0  # well-formed frames of messages nobody reads: logged, not decoded
    dropped_out: int = 0  # nobody to send to yet (udpin before the first packet)


class _Sink:
    """The codec's 'file': frames go out through the link."""

    def __init__(self, link: Link) -> None:
        self._link = link

    def write(self, buf: bytes) -> None:
        self._link._write(buf)


class Link:
    """One MAVLink connection. ``mav`` is the pymavlink codec (``link.mav.heartbeat_encode(...)``)."""

    def __init__(
        self,
        url: str,
        *,
        system_id: int = COMPANION_SYSTEM_ID,
        component_id: int = COMPANION_COMPONENT_ID,
        tlog: TlogWriter | None = None,
        fast_ids: set[int] | frozenset[int] = frozenset(),
        wanted_ids: set[int] | frozenset[int] | None = None,
    ) -> None:
        """``fast_ids``: messages decoded by :mod:`etmav.mav.fast` (the control loop's hot ones);
        ``wanted_ids``: with it, every other message id is logged and counted but not decoded
        (UDP only: a datagram holds whole frames). None: pymavlink decodes everything."""
        self.url = url
        self._fast = fast.decoders(fast_ids)
        self._wanted = None if wanted_ids is None else frozenset(wanted_ids) | frozenset(fast_ids)
        self.endpoint = parse_url(url)
        self.tlog = tlog
        self.counters = LinkCounters()
        self.mav = mavlink.MAVLink(_Sink(self), srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self._sock: socket.socket | None = None
        self._serial: Any = None
        self._peer: tuple[str, int] | None = None
        ep = self.endpoint
        try:
            if ep.kind == "udpin":
                self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self._sock.bind((ep.host, ep.port))
            elif ep.kind == "udpout":
                self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self._peer = (ep.host, ep.port)
            else:
                if ep.device.startswith("/") and not os.path.exists(ep.device):
                    raise ProtocolError(
                        f"serial device {ep.device} is missing (not plugged in? see ls /dev/tty*)"
                    )
                try:
                    import serial  # noqa: F401 - pymavlink's serial support needs pyserial
                except ImportError as exc:
                    raise ConfigError("--connect", f"serial links need pyserial ({exc})") from exc
                from pymavlink import mavutil

                self._serial = mavutil.mavserial(ep.device, baud=ep.baud, autoreconnect=True)
        except OSError as exc:
            raise ProtocolError(f"cannot open {url!r}: {exc.strerror or exc}") from exc
        except ImportError as exc:
            raise ConfigError("--connect", f"serial links need pyserial ({exc})") from exc
        #: kernel arrival time (s since the epoch) of the newest datagram, None if unknown
        self.rx_stamp_s: float | None = None
        self._kernel_stamps = False
        if self._sock is not None:
            self._sock.setblocking(False)
            if sys.platform.startswith("linux") and _ANCBUF:
                try:
                    self._sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
                    self._kernel_stamps = True
                except OSError:
                    self._kernel_stamps = False

    @property
    def kernel_stamps(self) -> bool:
        """Whether :attr:`rx_stamp_s` comes from the kernel (Linux UDP)."""
        return self._kernel_stamps

    # -- transport ------------------------------------------------------------------------------
    def fileno(self) -> int:
        if self._sock is not None:
            return self._sock.fileno()
        return int(self._serial.port.fileno())

    @property
    def local_port(self) -> int:
        assert self._sock is not None
        return int(self._sock.getsockname()[1])

    @property
    def peer(self) -> tuple[str, int] | None:
        return self._peer

    def wait(self, timeout_s: float) -> bool:
        """Block until something can be read or ``timeout_s`` passed. True if readable."""
        r, _, _ = select.select([self], [], [], max(0.0, timeout_s))
        return bool(r)

    def _write(self, buf: bytes) -> None:
        if self._sock is not None:
            if self._peer is None:
                self.counters.dropped_out += 1
                return
            try:
                self._sock.sendto(buf, self._peer)
            except OSError:
                self.counters.dropped_out += 1
                return
        else:
            self._serial.write(buf)
        self.counters.packets_out += 1
        self.counters.bytes_out += len(buf)
        if self.tlog is not None:
            self.tlog.write(buf)

    def send(self, msg: Any) -> None:
        """Encode and send one message (a pymavlink MAVLink_message)."""
        self.mav.send(msg)

    def _read_chunk(self) -> bytes | None:
        """One datagram (or what the serial port has), None when there is nothing to read."""
        if self._sock is not None:
            self.rx_stamp_s = None
            try:
                if self._kernel_stamps:
                    data, anc, _flags, addr = self._sock.recvmsg(_MAX_DATAGRAM, _ANCBUF)
                    for level, kind, cdata in anc:
                        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                            sec, nsec = _TIMESPEC.unpack_from(cdata)
                            self.rx_stamp_s = sec + nsec * 1e-9
                else:
                    data, addr = self._sock.recvfrom(_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return None
            except OSError:  # ICMP port unreachable on Linux surfaces here
                return None
            if self.endpoint.kind == "udpin":
                self._peer = addr
            return data
        data = self._serial.recv(4096)
        return bytes(data) if data else None

    def recv_one(self) -> list[Any] | None:
        """The messages of the next datagram (non-blocking); None when nothing is waiting.

        One datagram at a time, so that a caller can answer the first sample of a burst before
        the rest is even parsed.
        """
        chunk = self._read_chunk()
        if chunk is None:
            return None
        self.counters.bytes_in += len(chunk)
        if self._sock is not None and (self._fast or self._wanted is not None):
            return self._split(chunk)
        return self._slow(chunk)

    def _split(self, chunk: bytes) -> list[Any]:
        """A datagram frame by frame from the headers: hot messages decoded here, unwanted ones
        only logged, the rest (and anything odd) through pymavlink."""
        out: list[Any] = []
        n = len(chunk)
        i = 0
        tlog = self.tlog
        while i < n:
            if chunk[i] != fast.STX_V2 or i + 10 > n:
                out.extend(self._slow(chunk[i:]))
                return out
            plen = chunk[i + 1]
            inc = chunk[i + 2]
            end = i + 12 + plen
            if inc & fast.IFLAG_SIGNED:
                end += fast.SIGNATURE_LEN
            if end > n:  # a datagram holds whole frames: a truncated one is dropped
                self.counters.bad_in += 1
                return out
            msg_id = chunk[i + 7] | chunk[i + 8] << 8 | chunk[i + 9] << 16
            dec = self._fast.get(msg_id)
            frame = chunk[i:end]
            if dec is not None and not inc & fast.IFLAG_SIGNED:
                crc = fast.x25_crc(frame[1 : 10 + plen] + dec.extra_byte)
                if crc != frame[10 + plen] | frame[11 + plen] << 8:
                    self.counters.bad_in += 1
                else:
                    self.counters.packets_in += 1
                    if tlog is not None:
                        tlog.write(frame)
                    out.append(dec.decode(frame[10 : 10 + plen], frame[5], frame[6], msg_id, frame))
            elif self._wanted is not None and msg_id not in self._wanted:
                self.counters.skipped_in += 1
                if tlog is not None:
                    tlog.write(frame)
            else:
                out.extend(self._slow(frame))
            i = end
        return out

    def send_frame(self, frame: bytes) -> None:
        """Send one frame already packed (by :mod:`etmav.mav.fast`)."""
        self._write(frame)

    def _slow(self, chunk: bytes) -> list[Any]:
        msgs = self.mav.parse_buffer(chunk)
        out: list[Any] = []
        for m in msgs or ():
            if m.get_type() == "BAD_DATA":
                self.counters.bad_in += 1
                continue
            self.counters.packets_in += 1
            if self.tlog is not None:
                self.tlog.write(m.get_msgbuf())
            out.append(m)
        return out

    def recv(self) -> list[Any]:
        """Every complete message that has arrived (non-blocking); bad frames are counted."""
        out: list[Any] = []
        while (msgs := self.recv_one()) is not None:
            out.extend(msgs)
        return out

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        if self._serial is not None:
            self._serial.close()
            self._serial = None
        if self.tlog is not None:
            self.tlog.close()
