"""MAVLink to and from the flight controller: the navigator's estimate out, height and attitude in.

A companion computer (e.g. a Raspberry Pi on the flight controller's TELEM port) runs the
navigator; this module speaks MAVLink 2 to the autopilot (ArduPilot or PX4) with pymavlink's
generated message classes (dialect ``ardupilotmega``, a superset of ``common``).

- ``MavlinkLink(url)``: one connection, its heartbeat and its background thread.
- ``MavlinkOutput(url_or_link)``: ``send_frame(result, attitude=None)`` per navigation result.
- ``MavlinkInput(url_or_link)``: ``height_at(t)``, ``attitude_at(t)`` from what the autopilot sends.
- ``frd_from_camera(pose, ...)``: the one frame conversion (camera axes to the autopilot's FRD).
- ``bench_send(n)``: the per-frame cost of ``send_frame`` to a local pymavlink receiver.

Decisions
---------
Connection strings (``parse_url``), as pymavlink and MAVProxy spell them:

- ``udpout:HOST:PORT`` -- send to HOST:PORT (a router such as mavlink-router or MAVProxy, SITL,
  a ground station); replies from that peer are read on the same socket.
- ``udpin:HOST:PORT`` -- listen on HOST:PORT (port 0: any free port, ``link.local_port`` says
  which); messages go to every peer heard from (none until a peer has sent something: what is
  sent before is counted as lost).
- ``tcp:HOST:PORT`` -- a TCP client (SITL's ``tcp:127.0.0.1:5760``).
- a serial device with its baud rate: ``/dev/ttyAMA0:921600`` or ``/dev/ttyUSB0,57600`` (either
  separator; ``serial:`` may stand before the path; without a rate 57600, ArduPilot's default
  for its TELEM ports). A path that does not start with ``/`` is not taken for a device.

A URL is validated before anything else happens (``UsageError``, one sentence: the CLI exits
2): malformed, a host that does not resolve, an address that cannot be bound or routed, a TCP
peer that refuses or does not answer within ``connect_timeout``, a serial device that does not
exist or cannot be opened. A UDP peer that is not listening yet is not an error at the start
(a router may start later): it is a dropped link (below).

Transports are this module's own thin sockets / pyserial ports around pymavlink's encoder and
parser, not ``mavutil.mavlink_connection``: pymavlink's UDP output swallows every send error
(an unconnected socket never hears ICMP "port unreachable"), and its TCP reconnect blocks the
caller in ``sleep`` loops and prints to stdout, neither of which a per-frame loop can live with.
``udpout`` uses a *connected* UDP socket, so a peer that went away shows as ECONNREFUSED.

One background thread per link (daemon, named ``sparsenav-mavlink``) does everything that is
not per frame: it reads and parses what arrives (for ``MavlinkInput``), sends HEARTBEAT every
``heartbeat_period`` (1 s) independently of the frame rate -- it goes on when the camera stalls,
so the autopilot never marks the companion lost because of the video -- and re-opens a dropped
link. Sending is thread-safe (one lock around the encoder and the transport); a send never
blocks: TCP and serial writes are non-blocking into a bounded pending buffer (64 KiB) that the
thread flushes.

HEARTBEAT: ``MAV_TYPE_ONBOARD_CONTROLLER``, ``MAV_AUTOPILOT_INVALID``, ``MAV_STATE_ACTIVE``,
from system ``source_system`` (default 1: a companion uses its autopilot's system id) and
component ``source_component`` (default 197, ``MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY``).
TIMESYNC requests (``tc1 = 0``; PX4 sends them to learn a companion's clock) are answered with
``time.monotonic_ns()``, the clock of live frames' times (below).

A link that drops mid-run (UDP peer gone: ECONNREFUSED; TCP reset or closed; serial unplugged:
an OS error) does not stop the run. The first drop is said once, as a ``RuntimeWarning``; later
drops and every recovery go to the ``sparsenav.mavlink`` logger (INFO) and the counts. The
thread re-opens the link after 0.5 s, then 1, 2, 4 s and every 5 s; a UDP link counts as back
when a probe HEARTBEAT is not refused within 0.2 s. Messages that could not be sent (link down,
a send error, a full pending buffer, no UDP peer yet) are counted in ``link.n_lost``;
``link.stats()`` gives every count (for ``run.json``).

Output (``MavlinkOutput``), per navigation result (``FrameResult`` or anything with ``frame``,
``t``, ``motion`` (dx, dz, yaw), ``pose`` (4x4 camera-to-world), ``turn``, ``ready``):

- Frames. The navigator's world is the first camera frame (x right, y down, z forward); the
  autopilot's local frame for external navigation is FRD/NED-like (x forward, y right, z down)
  with an arbitrary heading (``MAV_FRAME_LOCAL_FRD``: x = the first frame's forward direction;
  ArduPilot and PX4 rotate it onto north themselves). ``frd_from_camera`` converts exactly, once,
  with ``geometry.CAMERA_FROM_FRD`` (camera looking along body x): position
  ``p = C^T t``, attitude ``R = C^T R_cam C`` (body-to-local), from which roll, pitch, yaw.
- Roll and pitch. The planar navigator measures heading only: its roll and pitch are 0. When
  the caller passes the autopilot's attitude at the frame (``attitude=(roll, pitch, yaw)``, e.g.
  ``MavlinkInput.attitude_at``), its roll and pitch are sent with the navigator's yaw; else 0.
  Neither autopilot fuses roll/pitch from vision (ArduPilot's EKF3 and PX4's EKF2 take position,
  velocity and yaw), so a 0 there misleads nothing, but it is what the attitude fields say.
- Which messages: ``message="vision"`` (default): VISION_POSITION_ESTIMATE and
  VISION_SPEED_ESTIMATE; ``message="odometry"``: ODOMETRY (``frame_id = MAV_FRAME_LOCAL_FRD``,
  ``child_frame_id = MAV_FRAME_BODY_FRD`` -- the only pair ArduPilot accepts, and PX4's frame for
  vision -- quaternion w, x, y, z, body-frame velocity, ``estimator_type = MAV_ESTIMATOR_TYPE_VIO``,
  which PX4 routes to ``vehicle_visual_odometry`` like ``_VISION``). Names are case-insensitive;
  the full message names are accepted too; anything else is a ``UsageError``.
- Warm-up. Frames with ``ready = false`` move by the model's warm-up motion (its mean training
  motion), not by a measurement: no estimate is sent for them (heartbeats go on), so an EKF never
  fuses an invented velocity, also after a mid-flight reset. ``send_warmup=True`` sends their
  VISION_POSITION_ESTIMATE too (never a velocity). The position sent is ``result.pose`` as the
  navigator integrated it (the same numbers as its JSON lines).
- Velocity = the frame's translation ``(dx, 0, dz)`` rotated into the world by the previous pose
  (``R_prev = R_i Ry(yaw)^T``) over the interval to the previous result's time; in the local FRD
  frame for VISION_SPEED_ESTIMATE (ArduPilot reads it as NED), in body FRD for ODOMETRY. No
  velocity without a previous result or with a non-positive interval: ODOMETRY is then not sent.
- Time: ``usec = round(t * 1e6)`` of the result's ``t`` (override with ``send_frame(..., t=...)``).
  For live sources ``t`` is ``time.monotonic()`` at reception (``sparsenav.data.video``), on Linux
  the time since boot that MAVLink's ``usec`` asks for; ArduPilot and PX4 both correct the
  offset and jitter of an unsynchronised companion clock themselves (the link answers an autopilot's
  TIMESYNC requests, below, but does not use them to shift the stamps).
  NAMED_VALUE_INT's ``time_boot_ms`` is the same time in ms (mod 2^32).
- Covariance (VISION_POSITION_ESTIMATE's 21 floats, ODOMETRY's pose and velocity triangles):
  diagonal; x, y, z share ``sigma_p = pos_std + drift * path`` (``path``: metres travelled since
  the last reset: odometry error grows with the distance), roll, pitch, yaw share ``att_std``;
  velocities ``vel_std``. Defaults 0.1 m, 2 % of the path, 0.05 rad, 0.3 m/s. z is the
  navigator's (constant) height, but it gets no huge variance: ArduPilot folds x, y and z into one
  ``sqrt(var_x + var_y + var_z)``, so a large z variance would make it ignore x and y too; take the
  height from the barometer or a rangefinder (``EK3_SRC1_POSZ``, ``EKF2_HGT_REF``) instead.
  VISION_SPEED_ESTIMATE's 3x3 is ``vel_std^2`` on the diagonal. ODOMETRY's roll and pitch rates
  are unknown: NaN, with NaN variances; the yaw rate is ``yaw / dt``.
- ``reset_counter`` (uint8, wraps): raised by ``reset()`` (call it with ``Navigator.reset()``) and
  by itself when a result starts a new run (its motion is NaN -- a navigator's first frame -- or
  its time goes back) after results were sent; once per reset.
- The turn command: NAMED_VALUE_INT ``name = "turn"``, ``value`` = the class index
  (0 forward, 1 left45, 2 left90, 3 right45, 4 right90), per ready frame.

Input (``MavlinkInput``), read by the link thread from the same link or another URL:

- Height. ``height="rangefinder"``: DISTANCE_SENSOR from a downward rangefinder
  (``orientation = MAV_SENSOR_ROTATION_PITCH_270``; any ``id`` unless ``rangefinder_id`` is
  given), ``current_distance`` cm -> m; readings outside the message's own
  ``[min_distance, max_distance]`` (or the caller's ``min_m``/``max_m``) or with
  ``signal_quality = 1`` (invalid) are ignored and counted (``n_out_of_range``); the slant range is
  tilt-compensated (``d cos(roll) cos(pitch)``) with the attitude at the reading's time when
  there is one. ``height="home"``: GLOBAL_POSITION_INT.relative_alt (mm -> m), the autopilot's
  altitude above home: above the ground only over flat terrain at the take-off's level.
  ``height="auto"`` (default): the rangefinder where it has a fresh reading, else home.
  ALTITUDE is not read: ArduPilot does not send it, and its ``altitude_terrain`` needs a terrain
  database. ``height_at`` says which source it used.
- Attitude: ATTITUDE (roll, pitch, yaw in rad, body FRD to NED).
- Clock: every value is stamped with ``time.monotonic()`` when the link thread parsed it (the
  companion's receive clock; the messages' ``time_boot_ms`` is the autopilot's clock, unsynchronised
  without TIMESYNC). Query with a frame's time on the same clock: live sources stamp frames with
  ``time.monotonic()`` at reception; for file sources pass the time the frame was received.
  The transport's delay (about 1 ms per message at 921600 baud) is not corrected.
- Matching: linear interpolation between the two readings around ``t`` when both are within
  ``max_age`` (default 0.5 s) of it (angles unwrapped), else the nearest reading within ``max_age``,
  else None (stale, or nothing yet). ``history_s`` (10 s) of readings is kept.
- Streams: when the first HEARTBEAT of an autopilot arrives (and again when it comes back after
  5 s of silence, e.g. a reboot), ``MAV_CMD_SET_MESSAGE_INTERVAL`` asks it for ATTITUDE,
  GLOBAL_POSITION_INT and DISTANCE_SENSOR at ``request_hz`` (20 Hz; None: ask nothing and rely on
  ``SRn_*`` / ``MAV_n_*`` stream settings).
- Messages from our own system and component (an echo through a router) are ignored.

Cost: encoding and sending the per-frame messages is pure Python (pymavlink) plus one
``send`` per message, about 0.05 ms a frame on the development VM (``bench_send``).
"""

from __future__ import annotations

import bisect
import contextlib
import errno
import logging
import math
import os
import re
import select
import socket
import threading
import time
import warnings
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from sparsenav.errors import UsageError
from sparsenav.geometry import CAMERA_FROM_FRD

__all__ = [
    "LinkSpec", "parse_url", "parse_message", "MavlinkLink", "MavlinkOutput", "MavlinkInput",
    "FrdState", "frd_from_camera", "bench_send", "MESSAGES", "HEIGHT_SOURCES",
    "DEFAULT_SYSTEM", "DEFAULT_COMPONENT", "TURN_NAME",
]

log = logging.getLogger("sparsenav.mavlink")

DEFAULT_SYSTEM = 1
#: MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY
DEFAULT_COMPONENT = 197
DEFAULT_BAUD = 57600
#: ``message=`` choices (and their MAVLink names)
MESSAGES = {"vision": ("VISION_POSITION_ESTIMATE", "VISION_SPEED_ESTIMATE"), "odometry": ("ODOMETRY",)}
HEIGHT_SOURCES = ("auto", "rangefinder", "home")
TURN_NAME = "turn"
_PENDING_MAX = 64 * 1024
_BACKOFF = (0.5, 1.0, 2.0, 4.0, 5.0)
_PROBE_S = 0.2
_URL_FORMS = "udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT or a serial device with its baud rate (/dev/ttyAMA0:921600)"


def _dialect() -> Any:
    from pymavlink.dialects.v20 import ardupilotmega

    return ardupilotmega


# --- connection strings ------------------------------------------------------------------------------
@dataclass(frozen=True)
class LinkSpec:
    """A parsed connection string: ``kind`` is udpout | udpin | tcp | serial."""

    url: str
    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0


_NET = re.compile(r"^(udpout|udpin|tcp):(.+):(\d+)$")
_SERIAL = re.compile(r"^(?:serial:)?(/[^:,]+)(?:[:,](\d+))?$")


def parse_url(url: str) -> LinkSpec:
    """Parse and check the form of a connection string (module docstring); ``UsageError`` if malformed."""
    text = str(url).strip()
    m = _NET.match(text)
    if m:
        kind, host, port = m.group(1), m.group(2).strip("[]"), int(m.group(3))
        low = 0 if kind == "udpin" else 1
        if not host or not (low <= port <= 65535):
            raise UsageError(f"MAVLink URL {url!r} has no host or a port outside {low}-65535.")
        return LinkSpec(url=text, kind=kind, host=host, port=port)
    m = _SERIAL.match(text)
    if m:
        baud = int(m.group(2)) if m.group(2) else DEFAULT_BAUD
        if baud <= 0:
            raise UsageError(f"MAVLink URL {url!r} has a baud rate of 0.")
        return LinkSpec(url=text, kind="serial", device=m.group(1), baud=baud)
    raise UsageError(f"MAVLink URL {url!r} is not one of {_URL_FORMS}.")


def parse_message(message: str) -> str:
    """``"vision"`` or ``"odometry"`` from a name (also the MAVLink names); ``UsageError`` otherwise."""
    key = str(message).strip().lower()
    for name, mav_names in MESSAGES.items():
        if key == name or key.upper() in mav_names:
            return name
    raise UsageError(f"Unknown MAVLink message {message!r}: use vision (VISION_POSITION_ESTIMATE and "
                     "VISION_SPEED_ESTIMATE) or odometry (ODOMETRY).")


# --- transports --------------------------------------------------------------------------------------
class _Transport:
    """Bytes to and from one peer; ``write``/``read`` raise OSError when the link is gone."""

    probe = False  # UDP: the link counts as back only after a probe heartbeat is not refused

    def fileno(self) -> int:
        raise NotImplementedError

    def write(self, data: bytes) -> bool:
        """Send ``data``; False when it could not be sent (no peer, full buffer) without a drop."""
        raise NotImplementedError

    def flush(self) -> None:
        pass

    def read(self) -> bytes:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError


def _resolve(spec: LinkSpec) -> tuple[str, int]:
    try:
        infos = socket.getaddrinfo(spec.host, spec.port, socket.AF_INET, socket.SOCK_DGRAM)
    except socket.gaierror:
        raise UsageError(f"MAVLink URL {spec.url!r}: host {spec.host!r} cannot be resolved.") from None
    return infos[0][4][0], spec.port


def _oserror_text(e: OSError) -> str:
    if isinstance(e, socket.timeout):
        return "no answer"
    if e.errno is not None:
        return os.strerror(e.errno).lower()
    return str(e) or type(e).__name__


class _UdpOut(_Transport):
    probe = True

    def __init__(self, spec: LinkSpec) -> None:
        self.addr = _resolve(spec)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.connect(self.addr)  # connected: ICMP "port unreachable" comes back as ECONNREFUSED
        except OSError:
            self.sock.close()
            raise
        self.sock.setblocking(False)

    def fileno(self) -> int:
        return self.sock.fileno()

    def write(self, data: bytes) -> bool:
        try:
            self.sock.send(data)
        except BlockingIOError:
            return False
        return True

    def read(self) -> bytes:
        try:
            return self.sock.recv(65535)
        except BlockingIOError:
            return b""

    def close(self) -> None:
        self.sock.close()


class _UdpIn(_Transport):
    def __init__(self, spec: LinkSpec) -> None:
        addr = _resolve(spec)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.sock.bind(addr)
        except OSError:
            self.sock.close()
            raise
        self.sock.setblocking(False)
        self.peers: dict[tuple[str, int], float] = {}

    def fileno(self) -> int:
        return self.sock.fileno()

    def write(self, data: bytes) -> bool:
        sent = False
        for peer in list(self.peers):
            try:
                self.sock.sendto(data, peer)
                sent = True
            except OSError:  # an unconnected socket hears nothing back; a failing peer is skipped
                pass
        return sent

    def read(self) -> bytes:
        try:
            data, peer = self.sock.recvfrom(65535)
        except (BlockingIOError, ConnectionRefusedError):
            return b""
        self.peers[peer] = time.monotonic()
        return data

    def close(self) -> None:
        self.sock.close()


class _Stream(_Transport):
    """Non-blocking writes into a bounded pending buffer (TCP, serial)."""

    def __init__(self) -> None:
        self.pending = bytearray()

    def _send(self, data: bytes | bytearray) -> int:
        raise NotImplementedError

    def write(self, data: bytes) -> bool:
        if len(self.pending) + len(data) > _PENDING_MAX:
            self.flush()
            if len(self.pending) + len(data) > _PENDING_MAX:
                return False  # the peer does not read: drop this message, keep the stream's framing
        self.pending += data
        self.flush()
        return True

    def flush(self) -> None:
        while self.pending:
            n = self._send(self.pending)
            if n <= 0:
                return
            del self.pending[:n]


class _Tcp(_Stream):
    def __init__(self, spec: LinkSpec, timeout: float) -> None:
        super().__init__()
        addr = _resolve(spec)
        self.sock = socket.create_connection(addr, timeout=timeout)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock.setblocking(False)

    def fileno(self) -> int:
        return self.sock.fileno()

    def _send(self, data: bytes | bytearray) -> int:
        try:
            return self.sock.send(data)
        except BlockingIOError:
            return 0

    def read(self) -> bytes:
        try:
            data = self.sock.recv(65535)
        except BlockingIOError:
            return b""
        if not data:
            raise ConnectionResetError(errno.ECONNRESET, "closed by the peer")
        return data

    def close(self) -> None:
        self.sock.close()


class _Serial(_Stream):
    def __init__(self, spec: LinkSpec) -> None:
        super().__init__()
        import serial  # pyserial

        self.port = serial.Serial(spec.device, spec.baud, timeout=0, write_timeout=0)

    def fileno(self) -> int:
        return self.port.fileno()

    def _send(self, data: bytes | bytearray) -> int:
        import serial

        try:
            return int(self.port.write(bytes(data)) or 0)
        except serial.SerialTimeoutException:
            return 0
        except serial.SerialException as e:
            raise OSError(errno.EIO, str(e)) from None

    def read(self) -> bytes:
        import serial

        try:
            n = self.port.in_waiting
            return self.port.read(n) if n else b""
        except serial.SerialException as e:
            raise OSError(errno.EIO, str(e)) from None

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.port.close()


def _open_transport(spec: LinkSpec, timeout: float) -> _Transport:
    if spec.kind == "udpout":
        return _UdpOut(spec)
    if spec.kind == "udpin":
        return _UdpIn(spec)
    if spec.kind == "tcp":
        return _Tcp(spec, timeout)
    return _Serial(spec)


def _open_checked(spec: LinkSpec, timeout: float) -> _Transport:
    """Open for the first time: every failure is one ``UsageError`` sentence."""
    if spec.kind == "serial":
        try:
            import serial  # noqa: F401
        except ImportError:  # pragma: no cover - pyserial is a dependency
            raise UsageError("A serial MAVLink link needs pyserial (pip install pyserial).") from None
        if not os.path.exists(spec.device):
            raise UsageError(f"MAVLink serial device {spec.device} does not exist (is the cable plugged in?).")
    try:
        return _open_transport(spec, timeout)
    except UsageError:
        raise
    except ConnectionRefusedError:
        raise UsageError(f"MAVLink peer {spec.url} refused the connection (is anything listening there?).") from None
    except TimeoutError:
        raise UsageError(f"MAVLink peer {spec.url} did not answer within {timeout:g} s.") from None
    except OSError as e:
        what = "serial device" if spec.kind == "serial" else "link"
        hint = " (is the user in the dialout group?)" if getattr(e, "errno", None) == errno.EACCES else ""
        raise UsageError(f"MAVLink {what} {spec.url} cannot be opened: {_oserror_text(e)}{hint}.") from None
    except Exception as e:  # pyserial's SerialException for a device that is not a tty, ...
        raise UsageError(f"MAVLink serial device {spec.url} cannot be opened: {str(e).rstrip('.')}.") from None


# --- the link ----------------------------------------------------------------------------------------
class _Writer:
    """``file`` of the encoder: routes pymavlink's ``send`` to the link."""

    def __init__(self, link: MavlinkLink) -> None:
        self.link = link

    def write(self, buf: bytes) -> None:
        self.link._write(buf)


class MavlinkLink:
    """One MAVLink connection with its heartbeat and background thread (module docstring).

    Parameters
    ----------
    url : str
        Connection string (``parse_url``).
    source_system, source_component : int
        Our ids in every message (defaults 1 and 197, MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY).
    heartbeat_period : float or None
        Seconds between HEARTBEATs (None: send none).
    connect_timeout : float
        Seconds a TCP peer has to accept the connection, at the start and on each re-open.

    Raises
    ------
    UsageError
        The URL is malformed or cannot be opened (one sentence).
    """

    def __init__(self, url: str, *, source_system: int = DEFAULT_SYSTEM, source_component: int = DEFAULT_COMPONENT,
                 heartbeat_period: float | None = 1.0, connect_timeout: float = 3.0) -> None:
        self.spec = parse_url(url)
        self.url = self.spec.url
        if not (1 <= int(source_system) <= 255 and 0 <= int(source_component) <= 255):
            raise UsageError(f"MAVLink system id {source_system} / component id {source_component} "
                             "must be 1-255 / 0-255.")
        self.source_system, self.source_component = int(source_system), int(source_component)
        self.heartbeat_period = heartbeat_period
        self.connect_timeout = float(connect_timeout)
        self._transport: _Transport | None = _open_checked(self.spec, self.connect_timeout)
        m = _dialect()
        self.mav = m  # the dialect module: message classes and constants
        self._tx = m.MAVLink(_Writer(self), srcSystem=self.source_system, srcComponent=self.source_component)
        self._tx.robust_parsing = True
        self._rx = m.MAVLink(None, srcSystem=self.source_system, srcComponent=self.source_component)
        self._rx.robust_parsing = True
        self._lock = threading.RLock()
        self._listeners: list[Callable[[Any, float], None]] = []
        self._stop = threading.Event()
        self._up = True
        self._probe_until: float | None = None
        self._down_since: float | None = None
        self._retry_at = 0.0
        self._attempt = 0
        self._warned = False
        self.n_sent = 0
        self.n_lost = 0
        self.n_drops = 0
        self.n_reconnects = 0
        self.n_received = 0
        self.n_heartbeats = 0
        self.last_error: str | None = None
        self._next_heartbeat = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="sparsenav-mavlink", daemon=True)
        self._thread.start()

    # -- public ------------------------------------------------------------------------------------
    @property
    def up(self) -> bool:
        """Whether the link is open (False between a drop and its recovery)."""
        return self._up

    @property
    def local_port(self) -> int | None:
        """The local port of a network link (e.g. the one ``udpin:HOST:0`` was given)."""
        t = self._transport
        sock = getattr(t, "sock", None)
        return None if sock is None else int(sock.getsockname()[1])

    def add_listener(self, callback: Callable[[Any, float], None]) -> None:
        """Call ``callback(msg, t_received)`` (link thread, ``time.monotonic()``) for every message."""
        self._listeners.append(callback)

    def send(self, msg: Any) -> bool:
        """Encode and send one pymavlink message; False (and counted lost) when it could not go out."""
        with self._lock:
            before = self.n_lost
            self._tx.send(msg)
            return self.n_lost == before

    def stats(self) -> dict[str, Any]:
        """The counts, e.g. for ``run.json``."""
        return {"url": self.url, "up": self._up, "sent": self.n_sent, "lost": self.n_lost, "drops": self.n_drops,
                "reconnects": self.n_reconnects, "received": self.n_received, "heartbeats": self.n_heartbeats,
                "last_error": self.last_error}

    def close(self) -> None:
        """Stop the thread and close the transport (idempotent)."""
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        with self._lock:
            if self._transport is not None:
                self._transport.close()
                self._transport = None
            self._up = False

    def __enter__(self) -> MavlinkLink:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # -- sending (under the lock) -------------------------------------------------------------------
    def _write(self, buf: bytes) -> None:
        t = self._transport
        if not self._up or t is None:
            self.n_lost += 1
            return
        try:
            ok = t.write(buf)
        except OSError as e:
            self.n_lost += 1
            self._drop(e)
            return
        if ok:
            self.n_sent += 1
        else:
            self.n_lost += 1

    def _heartbeat(self) -> None:
        m = self.mav
        with self._lock:
            self._tx.heartbeat_send(m.MAV_TYPE_ONBOARD_CONTROLLER, m.MAV_AUTOPILOT_INVALID, 0, 0, m.MAV_STATE_ACTIVE)
            self.n_heartbeats += 1

    # -- link state ---------------------------------------------------------------------------------
    def _drop(self, e: BaseException) -> None:
        """The link went away (under the lock): say so once, close it, schedule a re-open."""
        if self._probe_until is not None:  # a probe was refused: still down, no new drop
            self._probe_until = None
            self._up = False
            self._schedule_retry()
            self._close_transport()
            return
        if not self._up:
            return
        self._up = False
        self.n_drops += 1
        self._down_since = time.monotonic()
        self._attempt = 0
        self.last_error = _oserror_text(e) if isinstance(e, OSError) else str(e)
        text = (f"MAVLink link {self.url} dropped ({self.last_error}); the run goes on without it and "
                "re-opens it in the background.")
        if not self._warned:
            self._warned = True
            warnings.warn(text, RuntimeWarning, stacklevel=2)
        else:
            log.info(text)
        self._close_transport()
        self._schedule_retry()

    def _close_transport(self) -> None:
        if self._transport is not None:
            with contextlib.suppress(OSError):
                self._transport.close()
            self._transport = None

    def _schedule_retry(self) -> None:
        self._retry_at = time.monotonic() + _BACKOFF[min(self._attempt, len(_BACKOFF) - 1)]
        self._attempt += 1

    def _reopen(self) -> None:
        try:
            t = _open_transport(self.spec, self.connect_timeout)
        except Exception as e:  # still gone
            self.last_error = _oserror_text(e) if isinstance(e, OSError) else str(e)
            with self._lock:
                self._schedule_retry()
            return
        with self._lock:
            self._transport = t
            if t.probe:
                self._up = True
                self._probe_until = time.monotonic() + _PROBE_S
                self._next_heartbeat = 0.0  # the probe: a heartbeat now
            else:
                self._recovered()

    def _recovered(self) -> None:
        self._up = True
        self._probe_until = None
        self.n_reconnects += 1
        down = time.monotonic() - (self._down_since or time.monotonic())
        log.info("MAVLink link %s is back after %.1f s (%d messages lost so far).", self.url, down, self.n_lost)

    # -- the thread ---------------------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            now = time.monotonic()
            if self.heartbeat_period is not None and now >= self._next_heartbeat and self._transport is not None:
                self._next_heartbeat = now + float(self.heartbeat_period)
                self._heartbeat()
            if self._transport is None:
                if now >= self._retry_at:
                    self._reopen()
                else:
                    self._stop.wait(min(0.05, self._retry_at - now))
                continue
            if self._probe_until is not None and now >= self._probe_until:
                with self._lock:
                    if self._probe_until is not None and self._transport is not None:
                        self._recovered()
            self._poll(0.05)

    def _poll(self, timeout: float) -> None:
        t = self._transport
        if t is None:
            return
        try:
            ready, _, _ = select.select([t.fileno()], [], [], timeout)
        except (OSError, ValueError):
            ready = []
        data = b""
        with self._lock:
            if self._transport is not t:
                return
            try:
                t.flush()
                if ready:
                    data = t.read()
            except OSError as e:
                self._drop(e)
                return
        if data:
            self._dispatch(data)

    def _dispatch(self, data: bytes) -> None:
        t_rx = time.monotonic()
        try:
            msgs = self._rx.parse_buffer(data) or []
        except Exception:  # a corrupt packet: robust parsing skips it, anything else is dropped
            msgs = []
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                continue
            if msg.get_srcSystem() == self.source_system and msg.get_srcComponent() == self.source_component:
                continue  # our own, echoed by a router
            self.n_received += 1
            if msg.get_type() == "TIMESYNC" and msg.tc1 == 0:  # a request (PX4 sends them): our clock, in ns
                self.send(self.mav.MAVLink_timesync_message(time.monotonic_ns(), msg.ts1))
            for cb in list(self._listeners):
                try:
                    cb(msg, t_rx)
                except Exception:  # a listener's bug must not stop the link
                    log.exception("MAVLink listener failed on %s", msg.get_type())


def _link(url_or_link: str | MavlinkLink, kw: dict[str, Any]) -> tuple[MavlinkLink, bool]:
    if isinstance(url_or_link, MavlinkLink):
        return url_or_link, False
    return MavlinkLink(str(url_or_link), **kw), True


# --- the frame conversion ----------------------------------------------------------------------------
@dataclass
class FrdState:
    """One navigation result in the autopilot's frames (``frd_from_camera``).

    ``position`` (3,) m in the local FRD frame (x forward, y right, z down); ``attitude`` (3,)
    roll, pitch, yaw rad; ``rotation`` (3,3) body FRD -> local FRD; ``quaternion`` (4,) w, x, y, z
    of it; ``velocity`` (3,) m/s in the local frame and ``body_velocity`` (3,) in body FRD, and
    ``yaw_rate`` rad/s (NaN without a motion and a positive interval).
    """

    position: np.ndarray
    attitude: np.ndarray
    rotation: np.ndarray
    quaternion: np.ndarray
    velocity: np.ndarray
    body_velocity: np.ndarray
    yaw_rate: float


def _zyx(roll: float, pitch: float, yaw: float) -> tuple[np.ndarray, np.ndarray]:
    """``geometry.euler_zyx`` of one attitude and its quaternion (w, x, y, z), with scalar math
    (numpy's per-call overhead on 3x3 arrays is most of a frame's budget here)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    R = np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                  [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                  [-sp, cp * sr, cp * cr]])
    hr, hp, hy = 0.5 * roll, 0.5 * pitch, 0.5 * yaw
    c1, s1 = math.cos(hr), math.sin(hr)
    c2, s2 = math.cos(hp), math.sin(hp)
    c3, s3 = math.cos(hy), math.sin(hy)
    q = np.array([c1 * c2 * c3 + s1 * s2 * s3, s1 * c2 * c3 - c1 * s2 * s3,
                  c1 * s2 * c3 + s1 * c2 * s3, c1 * c2 * s3 - s1 * s2 * c3])
    return R, (q if q[0] >= 0 else -q)


def frd_from_camera(pose: np.ndarray, motion: np.ndarray | None = None, dt: float | None = None,
                    roll: float = 0.0, pitch: float = 0.0) -> FrdState:
    """Camera-frame navigation (world = first camera frame, x right, y down, z forward) in the
    autopilot's frames: the module's one frame conversion (``geometry.CAMERA_FROM_FRD`` = C).

    Parameters
    ----------
    pose : (4, 4) array
        Camera-to-world pose.
    motion : (3,) array, optional
        (dx, dz, yaw) from the previous pose to this one (``se3_from_planar``).
    dt : float, optional
        Seconds from the previous pose to this one.
    roll, pitch : float
        The autopilot's roll and pitch (rad) at this frame; the navigator's are 0.

    Returns
    -------
    FrdState
        Position ``C^T t``; attitude: the yaw of ``C^T R C`` (the navigator's rotation is about the
        camera's y axis, the local z) with the given roll and pitch, ``R = euler_zyx(roll, pitch,
        yaw)``; velocity ``C^T R_prev (dx, 0, dz) / dt`` with ``R_prev = R_cam Ry(yaw)^T``, and in
        the body frame ``R^T`` of it.
    """
    P = np.asarray(pose, float)
    C = CAMERA_FROM_FRD
    position = C.T @ P[:3, 3]
    Rn = C.T @ P[:3, :3] @ C
    yaw = math.atan2(Rn[1, 0], Rn[0, 0])
    R, q = _zyx(float(roll), float(pitch), yaw)
    velocity = body_velocity = _NAN3
    yaw_rate = float("nan")
    if motion is not None and dt is not None and dt > 0:
        dx, dz, dyaw = (float(v) for v in np.asarray(motion, float).reshape(3))
        if math.isfinite(dx) and math.isfinite(dz) and math.isfinite(dyaw):
            c, s = math.cos(dyaw), math.sin(dyaw)
            step_prev = np.array([c * dx - s * dz, 0.0, s * dx + c * dz])  # Ry(yaw)^T (dx, 0, dz)
            velocity = C.T @ (P[:3, :3] @ step_prev) / dt
            body_velocity = R.T @ velocity
            yaw_rate = dyaw / dt
    return FrdState(position=position, attitude=np.array([float(roll), float(pitch), yaw]), rotation=R,
                    quaternion=q, velocity=velocity, body_velocity=body_velocity, yaw_rate=yaw_rate)


_NAN3 = np.full(3, np.nan)
_NAN3.setflags(write=False)


# --- output ------------------------------------------------------------------------------------------
def _usec(t: float) -> int:
    return max(0, int(round(float(t) * 1e6)))


class MavlinkOutput:
    """Per-frame navigation estimates and the turn command to the autopilot (module docstring).

    Parameters
    ----------
    url_or_link : str or MavlinkLink
        A connection string (a link is opened and owned) or a link to share with ``MavlinkInput``.
    message : str
        ``"vision"`` (VISION_POSITION_ESTIMATE + VISION_SPEED_ESTIMATE) or ``"odometry"`` (ODOMETRY).
    send_warmup : bool
        Also send VISION_POSITION_ESTIMATE for warm-up frames (``ready = false``).
    pos_std, drift, att_std, vel_std : float
        The covariance model: m, fraction of the path, rad, m/s.
    **link_kw
        ``source_system``, ``source_component``, ``heartbeat_period``, ``connect_timeout`` of a new link.
    """

    def __init__(self, url_or_link: str | MavlinkLink, *, message: str = "vision", send_warmup: bool = False,
                 pos_std: float = 0.1, drift: float = 0.02, att_std: float = 0.05, vel_std: float = 0.3,
                 **link_kw: Any) -> None:
        self.message = parse_message(message)  # before the link opens: a bad name changes nothing
        self.link, self._own = _link(url_or_link, link_kw)
        self.mav = self.link.mav
        self.send_warmup = bool(send_warmup)
        self.pos_std, self.drift, self.att_std, self.vel_std = float(pos_std), float(drift), float(att_std), float(vel_std)
        self.reset_counter = 0
        self.n_frames = 0
        self.n_estimates = 0
        self.n_turns = 0
        self._started = False
        self._prev_t: float | None = None
        self._path = 0.0
        self._turn_name = TURN_NAME.encode()

    def reset(self) -> None:
        """A new start of the navigator: the next estimate carries ``reset_counter + 1``."""
        if self._started:
            self.reset_counter = (self.reset_counter + 1) % 256
        self._started = False
        self._prev_t = None
        self._path = 0.0

    def covariance(self) -> list[float]:
        """The 21-float pose covariance (upper triangle, row-major) for the path so far."""
        sp2 = (self.pos_std + self.drift * self._path) ** 2
        sa2 = self.att_std ** 2
        cov = [0.0] * 21
        for i, v in zip((0, 6, 11, 15, 18, 20), (sp2, sp2, sp2, sa2, sa2, sa2)):
            cov[i] = v
        return cov

    def send_frame(self, result: Any, attitude: Iterable[float] | None = None, *, t: float | None = None) -> None:
        """Send the messages of one navigation result (call it for every result, in order).

        Parameters
        ----------
        result : FrameResult
            Or any object with ``t``, ``motion``, ``pose``, ``turn``, ``ready``.
        attitude : (roll, pitch, yaw), optional
            The autopilot's attitude at the frame (rad); roll and pitch are sent with our yaw.
        t : float, optional
            The frame's time in s for the timestamps, instead of ``result.t``.
        """
        t_frame = float(result.t if t is None else t)
        motion = np.asarray(result.motion, float).reshape(3)
        finite = [math.isfinite(v) for v in motion.tolist()]
        if self._started and (not any(finite) or (self._prev_t is not None and t_frame < self._prev_t)):
            self.reset()  # a new run of the navigator
        self._started = True
        self.n_frames += 1
        dt = None if self._prev_t is None else t_frame - self._prev_t
        self._prev_t = t_frame
        if all(finite):
            self._path += math.hypot(motion[0], motion[1])
        ready = bool(result.ready)
        if not ready and not self.send_warmup:
            return
        roll = pitch = 0.0
        if attitude is not None:
            a = [float(v) for v in attitude]
            if len(a) >= 2 and math.isfinite(a[0]) and math.isfinite(a[1]):
                roll, pitch = a[0], a[1]
        s = frd_from_camera(result.pose, motion if ready else None, dt, roll, pitch)
        usec = _usec(t_frame)
        m = self.mav
        cov = self.covariance()
        has_vel = math.isfinite(s.yaw_rate)
        x, y, z = (float(v) for v in s.position)
        sent = False
        if self.message == "vision":
            r, p, yw = (float(v) for v in s.attitude)
            self.link.send(m.MAVLink_vision_position_estimate_message(usec, x, y, z, r, p, yw, cov, self.reset_counter))
            sent = True
            if ready and has_vel:
                vv = self.vel_std ** 2
                vcov = [vv, 0.0, 0.0, 0.0, vv, 0.0, 0.0, 0.0, vv]
                vx, vy, vz = (float(v) for v in s.velocity)
                self.link.send(m.MAVLink_vision_speed_estimate_message(usec, vx, vy, vz, vcov, self.reset_counter))
        elif ready and has_vel:
            vv, nan = self.vel_std ** 2, float("nan")
            vcov = [0.0] * 21
            for i, v in zip((0, 6, 11, 15, 18, 20), (vv, vv, vv, nan, nan, self.att_std ** 2)):
                vcov[i] = v
            bx, by, bz = (float(v) for v in s.body_velocity)
            self.link.send(m.MAVLink_odometry_message(
                usec, m.MAV_FRAME_LOCAL_FRD, m.MAV_FRAME_BODY_FRD, x, y, z, [float(v) for v in s.quaternion],
                bx, by, bz, nan, nan, float(s.yaw_rate), cov, vcov, self.reset_counter, m.MAV_ESTIMATOR_TYPE_VIO, 0))
            sent = True
        self.n_estimates += int(sent)
        if ready and result.turn is not None:
            self.link.send(m.MAVLink_named_value_int_message((usec // 1000) & 0xFFFFFFFF, self._turn_name, int(result.turn)))
            self.n_turns += 1

    def stats(self) -> dict[str, Any]:
        """The link's counts with this output's."""
        d = self.link.stats()
        d.update({"message": self.message, "frames": self.n_frames, "estimates": self.n_estimates,
                  "turns": self.n_turns, "reset_counter": self.reset_counter})
        return d

    def close(self) -> None:
        if self._own:
            self.link.close()

    def __enter__(self) -> MavlinkOutput:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


# --- input -------------------------------------------------------------------------------------------
class _Series:
    """Timestamped readings (receive clock), the last ``history_s`` seconds, thread-safe."""

    def __init__(self, history_s: float, width: int, angles: bool = False) -> None:
        self.history_s = float(history_s)
        self.angles = angles
        self.t: list[float] = []
        self.v: list[tuple[float, ...]] = []
        self.width = width
        self.lock = threading.Lock()

    def add(self, t: float, value: tuple[float, ...]) -> None:
        with self.lock:
            if self.t and t < self.t[-1]:
                t = self.t[-1]
            self.t.append(t)
            self.v.append(value)
            cut = bisect.bisect_left(self.t, t - self.history_s)
            if cut > 64:  # trim in blocks
                del self.t[:cut]
                del self.v[:cut]

    def at(self, t: float, max_age: float) -> tuple[float, ...] | None:
        with self.lock:
            if not self.t:
                return None
            k = bisect.bisect_right(self.t, t)
            before = k - 1 if k > 0 else None
            after = k if k < len(self.t) else None
            tb = None if before is None else self.t[before]
            ta = None if after is None else self.t[after]
            ok_b = tb is not None and t - tb <= max_age
            ok_a = ta is not None and ta - t <= max_age
            if ok_b and ok_a and ta > tb:
                w = (t - tb) / (ta - tb)
                vb, va = self.v[before], self.v[after]
                if self.angles:
                    va = tuple(b + math.remainder(a - b, 2 * math.pi) for a, b in zip(va, vb))
                out = tuple(b + w * (a - b) for a, b in zip(va, vb))
                if self.angles:
                    out = tuple(math.remainder(x, 2 * math.pi) for x in out)
                return out
            if ok_b and (not ok_a or t - tb <= ta - t):
                return self.v[before]
            if ok_a:
                return self.v[after]
            return None

    def __len__(self) -> int:
        return len(self.t)


class MavlinkInput:
    """Height and attitude from the autopilot, matched to frames by time (module docstring).

    Parameters
    ----------
    url_or_link : str or MavlinkLink
        A connection string (a link is opened and owned) or the output's link.
    height : str
        ``"auto"``, ``"rangefinder"`` (DISTANCE_SENSOR) or ``"home"`` (GLOBAL_POSITION_INT.relative_alt).
    max_age : float
        Seconds a reading may be from the queried time (staleness limit).
    rangefinder_id : int, optional
        Only DISTANCE_SENSOR with this ``id``.
    min_m, max_m : float, optional
        Limits of valid ranges besides the message's own ``min_distance``/``max_distance``.
    tilt_compensate : bool
        Rangefinder slant range times ``cos(roll) cos(pitch)`` at the reading's time.
    request_hz : float or None
        Rate asked of the autopilot for ATTITUDE, GLOBAL_POSITION_INT, DISTANCE_SENSOR.
    history_s : float
        Seconds of readings kept.
    **link_kw
        For a new link (``source_system``, ...).
    """

    def __init__(self, url_or_link: str | MavlinkLink, *, height: str = "auto", max_age: float = 0.5,
                 rangefinder_id: int | None = None, min_m: float | None = None, max_m: float | None = None,
                 tilt_compensate: bool = True, request_hz: float | None = 20.0, history_s: float = 10.0,
                 **link_kw: Any) -> None:
        h = str(height).strip().lower()
        if h not in HEIGHT_SOURCES:
            raise UsageError(f"Unknown MAVLink height source {height!r}: use auto, rangefinder (DISTANCE_SENSOR) "
                             "or home (GLOBAL_POSITION_INT.relative_alt).")
        self.height = h
        self.max_age = float(max_age)
        self.rangefinder_id = rangefinder_id
        self.min_m, self.max_m = min_m, max_m
        self.tilt_compensate = bool(tilt_compensate)
        self.request_hz = request_hz
        self._range = _Series(history_s, 1)
        self._home = _Series(history_s, 1)
        self._att = _Series(history_s, 3, angles=True)
        self.n_ranges = 0
        self.n_out_of_range = 0
        self.n_home = 0
        self.n_attitudes = 0
        self.autopilot: tuple[int, int] | None = None
        self._autopilot_seen = -math.inf
        self.link, self._own = _link(url_or_link, link_kw)
        self.link.add_listener(self._on_message)

    # -- the link thread ----------------------------------------------------------------------------
    def _on_message(self, msg: Any, t: float) -> None:
        kind = msg.get_type()
        m = self.link.mav
        if kind == "ATTITUDE":
            self._att.add(t, (float(msg.roll), float(msg.pitch), float(msg.yaw)))
            self.n_attitudes += 1
        elif kind == "DISTANCE_SENSOR":
            if msg.orientation != m.MAV_SENSOR_ROTATION_PITCH_270:
                return
            if self.rangefinder_id is not None and msg.id != self.rangefinder_id:
                return
            cm = int(msg.current_distance)
            lo, hi = int(msg.min_distance), int(msg.max_distance)
            d = cm / 100.0
            bad = (cm < lo or (hi > 0 and cm > hi) or getattr(msg, "signal_quality", 0) == 1
                   or (self.min_m is not None and d < self.min_m) or (self.max_m is not None and d > self.max_m))
            if bad:
                self.n_out_of_range += 1
                return
            if self.tilt_compensate:
                a = self._att.at(t, self.max_age)
                if a is not None:
                    d *= math.cos(a[0]) * math.cos(a[1])
            self._range.add(t, (d,))
            self.n_ranges += 1
        elif kind == "GLOBAL_POSITION_INT":
            self._home.add(t, (msg.relative_alt / 1000.0,))
            self.n_home += 1
        elif kind == "HEARTBEAT":
            if msg.autopilot == m.MAV_AUTOPILOT_INVALID or msg.type in (m.MAV_TYPE_GCS, m.MAV_TYPE_ONBOARD_CONTROLLER):
                return
            ids = (msg.get_srcSystem(), msg.get_srcComponent())
            if self.autopilot is None or (ids == self.autopilot and t - self._autopilot_seen > 5.0):
                self.autopilot = ids  # the first heartbeat, or the autopilot back after 5 s of silence (a reboot)
                self._request_streams()
            if ids == self.autopilot:
                self._autopilot_seen = t

    def _request_streams(self) -> None:
        if not self.request_hz or self.autopilot is None:
            return
        m = self.link.mav
        us = int(round(1e6 / float(self.request_hz)))
        sysid, compid = self.autopilot
        for msg_id in (m.MAVLINK_MSG_ID_ATTITUDE, m.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, m.MAVLINK_MSG_ID_DISTANCE_SENSOR):
            self.link.send(m.MAVLink_command_long_message(sysid, compid, m.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                          float(msg_id), float(us), 0, 0, 0, 0, 0))

    # -- queries ------------------------------------------------------------------------------------
    def height_at(self, t: float) -> tuple[float, str] | None:
        """``(height_m, source)`` at ``t`` (``time.monotonic()`` s) with source ``"rangefinder"`` or
        ``"home"``, or None (nothing within ``max_age``)."""
        if self.height in ("auto", "rangefinder"):
            v = self._range.at(t, self.max_age)
            if v is not None:
                return float(v[0]), "rangefinder"
            if self.height == "rangefinder":
                return None
        v = self._home.at(t, self.max_age)
        return None if v is None else (float(v[0]), "home")

    def attitude_at(self, t: float) -> tuple[float, float, float] | None:
        """``(roll, pitch, yaw)`` rad at ``t`` (``time.monotonic()`` s), or None (stale / none yet)."""
        v = self._att.at(t, self.max_age)
        return None if v is None else (float(v[0]), float(v[1]), float(v[2]))

    def stats(self) -> dict[str, Any]:
        return {"height": self.height, "ranges": self.n_ranges, "out_of_range": self.n_out_of_range,
                "home": self.n_home, "attitudes": self.n_attitudes,
                "autopilot": None if self.autopilot is None else list(self.autopilot)}

    def close(self) -> None:
        if self._own:
            self.link.close()

    def __enter__(self) -> MavlinkInput:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


# --- cost ----------------------------------------------------------------------------------------------
def bench_send(url: str | None = None, n: int = 2000, message: str = "vision", batch: int = 50) -> dict[str, Any]:
    """Time ``send_frame`` (the per-frame messages: the estimate(s) and the turn) on ``n`` frames.

    Without ``url`` a pymavlink receiver (``mavutil``, ``udpin``) listens on a free port of
    127.0.0.1 and the output sends to it (``udpout``); the receiver reads and parses what arrived
    after every ``batch`` frames, outside the timed calls (in the same thread: a receiver thread
    would take the GIL from the sender and be timed with it). The frames are ready results on a
    circle, 10 Hz. The link's heartbeat is off while timing. Returns ms per frame (mean, median,
    p95, max), the frames, the messages sent, lost and (local receiver) received and parsed.
    """
    from sparsenav.geometry import se3_from_planar
    from sparsenav.runtime.stream import FrameResult

    recv = None
    got = 0
    if url is None:
        from pymavlink import mavutil

        recv = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255)
        url = f"udpout:127.0.0.1:{recv.port.getsockname()[1]}"

    def drain() -> int:
        k = 0
        while recv is not None and recv.recv_match(blocking=False) is not None:
            k += 1
        return k

    motion = np.array([0.05, 0.6, 0.01])
    step = se3_from_planar(motion)
    pose = np.eye(4)
    results = []
    for i in range(n):
        pose = pose @ step
        results.append(FrameResult(frame=i, t=0.1 * i, motion=motion if i else np.full(3, np.nan), pose=pose.copy(),
                                   turn=i % 5, memberships=None, latency_ms=0.0, ready=True))
    out = MavlinkOutput(url, message=message, heartbeat_period=None)
    ms = np.empty(n)
    try:
        for i, r in enumerate(results):
            t0 = time.perf_counter()
            out.send_frame(r)
            ms[i] = (time.perf_counter() - t0) * 1000.0
            if (i + 1) % batch == 0:
                got += drain()
        time.sleep(0.05)
        got += drain()
        stats = out.stats()
    finally:
        out.close()
        if recv is not None:
            recv.close()
    timed = ms[1:] if n > 1 else ms  # frame 0 sends no velocity
    return {"url": url, "message": out.message, "frames": int(n), "ms_per_frame": float(timed.mean()),
            "ms_median": float(np.median(timed)), "ms_p95": float(np.percentile(timed, 95)),
            "ms_max": float(timed.max()), "sent": stats["sent"], "lost": stats["lost"],
            "received": None if recv is None else int(got)}
