"""A client for one Dobot MG400 over its TCP/IP protocol (V3, 4-axis; REFERENCE §7). numpy and sockets only.

    with MG400("192.168.1.6", limits_mm=((150, 350), (-150, 150), (0, 120))) as arm:
        arm.clear_error(); arm.enable(); arm.speed_factor(10)
        x, y, z, r = arm.get_pose()              # flange pose in the arm's base frame, mm and degrees
        arm.mov_l(x, y, z - 5, r); arm.sync()    # queued linear move, then wait for the queue to empty
        feedback = arm.feedback()                # the latest 8 ms status packet (port 30004)

Ports: 29999 dashboard (settings and queries), 30003 motion (queued moves), 30004 feedback. Commands are
ASCII `Name(a,b,...)`; every reply is `ErrorID,{values},Name(...);`, and a non-zero ErrorID raises
MG400Error. Move targets outside `limits_mm` (x, y, z ranges, in the arm's base frame) raise ValueError
before anything is sent: the controller checks reach, not the table or the other arm.
"""
from __future__ import annotations

import dataclasses
import re
import socket
from typing import Sequence

import numpy as np

DASHBOARD_PORT, MOTION_PORT, FEEDBACK_PORT = 29999, 30003, 30004
FEEDBACK_BYTES = 1440
CHECK_VALUE = 0x0123456789ABCDEF
# The fields used here, by byte offset, little-endian. 48, 432 and 624 are REFERENCE §7's; robot_mode at 24
# is from Dobot's published packet layout, whose test_value sits at the same byte 48.
FEEDBACK_DTYPE = np.dtype({"names": ["robot_mode", "test_value", "q_actual", "tool_vector_actual"],
                           "formats": ["<u8", "<u8", ("<f8", 6), ("<f8", 6)],
                           "offsets": [24, 48, 432, 624], "itemsize": FEEDBACK_BYTES})
_REPLY = re.compile(r"^\s*(-?\d+)\s*,\s*\{([^}]*)\}\s*,\s*(.*?);?\s*$", re.S)


class MG400Error(RuntimeError):
    """The controller answered a command with a non-zero ErrorID, or the link failed."""


@dataclasses.dataclass(frozen=True)
class Reply:
    error_id: int
    values: tuple[float, ...]
    command: str


@dataclasses.dataclass(frozen=True)
class Feedback:
    robot_mode: int
    joints_deg: np.ndarray  # J1..J4 (6 slots on the wire; the MG400 fills 4)
    pose: np.ndarray  # flange x, y, z (mm), r (deg)


def parse_reply(text: str) -> Reply:
    match = _REPLY.match(text)
    if match is None:
        raise MG400Error(f"unexpected reply {text.strip()!r}")
    error_id, values, command = match.groups()
    numbers = tuple(float(v) for v in values.split(",") if v.strip())
    return Reply(int(error_id), numbers, command.strip())


def parse_feedback(packet: bytes) -> Feedback:
    if len(packet) != FEEDBACK_BYTES:
        raise MG400Error(f"feedback packet of {len(packet)} bytes, expected {FEEDBACK_BYTES}")
    record = np.frombuffer(packet, FEEDBACK_DTYPE, count=1)[0]
    if int(record["test_value"]) != CHECK_VALUE:
        raise MG400Error(f"feedback check value {int(record['test_value']):#x} at byte 48, expected {CHECK_VALUE:#x}: "
                         "out of step with the packet stream")
    return Feedback(int(record["robot_mode"]), np.array(record["q_actual"][:4]),
                    np.array(record["tool_vector_actual"][:4]))


def _number(v: float) -> str:
    if not np.isfinite(v):
        raise ValueError(f"not a finite number: {v}")
    return f"{float(v):.3f}"


class MG400:
    def __init__(self, host: str = "192.168.1.6", limits_mm: Sequence[Sequence[float]] | None = None,
                 timeout_s: float = 2.0, ports: tuple[int, int, int] = (DASHBOARD_PORT, MOTION_PORT, FEEDBACK_PORT)):
        self.limits_mm = None if limits_mm is None else np.asarray(limits_mm, float).reshape(3, 2)
        self._sockets: list[socket.socket] = []
        try:
            self._dashboard, self._motion, self._feedback = (self._connect(host, p, timeout_s) for p in ports)
        except OSError as e:
            self.close()
            raise MG400Error(f"cannot connect to the MG400 at {host}: {e}") from None
        self._buffers = {s: b"" for s in self._sockets}

    def _connect(self, host, port, timeout_s):
        s = socket.create_connection((host, port), timeout=timeout_s)
        self._sockets.append(s)
        return s

    def close(self):
        for s in self._sockets:
            s.close()
        self._sockets = []

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # --- commands -------------------------------------------------------------------------------
    def _request(self, sock: socket.socket, command: str) -> Reply:
        try:
            sock.sendall(command.encode("ascii"))
            while b";" not in self._buffers[sock]:
                chunk = sock.recv(4096)
                if not chunk:
                    raise MG400Error(f"the MG400 closed the connection after {command}")
                self._buffers[sock] += chunk
        except OSError as e:  # timeouts included
            raise MG400Error(f"{command}: {e}") from None
        text, _, self._buffers[sock] = self._buffers[sock].partition(b";")
        reply = parse_reply(text.decode("ascii", "replace"))
        if reply.error_id != 0:
            raise MG400Error(f"{command} failed: ErrorID {reply.error_id} (GetErrorID() says why)")
        return reply

    def dashboard(self, command: str) -> Reply:
        return self._request(self._dashboard, command)

    def motion(self, command: str) -> Reply:
        return self._request(self._motion, command)

    def enable(self) -> Reply:
        return self.dashboard("EnableRobot()")

    def disable(self) -> Reply:
        return self.dashboard("DisableRobot()")

    def clear_error(self) -> Reply:
        return self.dashboard("ClearError()")

    def speed_factor(self, percent: int) -> Reply:
        if not 1 <= int(percent) <= 100:
            raise ValueError(f"speed factor is a percentage in 1..100, not {percent}")
        return self.dashboard(f"SpeedFactor({int(percent)})")

    def get_pose(self) -> np.ndarray:
        """Flange (x, y, z) in mm and r in degrees, in the arm's base frame."""
        return np.array(self.dashboard("GetPose()").values[:4])

    def get_angle(self) -> np.ndarray:
        """J1..J4 in degrees."""
        return np.array(self.dashboard("GetAngle()").values[:4])

    def check_target(self, x: float, y: float, z: float) -> None:
        if self.limits_mm is None:
            return
        for name, v, (lo, hi) in zip("xyz", (x, y, z), self.limits_mm):
            if not lo <= v <= hi:
                raise ValueError(f"target {name} = {v:.1f} mm is outside the limits [{lo:g}, {hi:g}] mm; not sent")

    def _move(self, name: str, x, y, z, r) -> Reply:
        args = ",".join(_number(v) for v in (x, y, z, r))
        self.check_target(x, y, z)
        return self.motion(f"{name}({args})")

    def mov_l(self, x, y, z, r) -> Reply:
        """Queued straight-line move of the flange to (x, y, z) mm, r degrees."""
        return self._move("MovL", x, y, z, r)

    def servo_p(self, x, y, z, r) -> Reply:
        """Streamed Cartesian set-point (newer firmware): the controller moves there at once, not queued."""
        return self._move("ServoP", x, y, z, r)

    def sync(self) -> Reply:
        """Returns when every queued move has finished."""
        return self.motion("Sync()")

    # --- feedback -------------------------------------------------------------------------------
    def feedback(self) -> Feedback:
        """The newest complete status packet: what the socket holds is read, older packets are dropped, and
        if none is complete this waits for the next (every 8 ms)."""
        sock = self._feedback
        buf = self._buffers[sock]
        try:
            sock.setblocking(False)
            try:
                while True:
                    chunk = sock.recv(1 << 16)
                    if not chunk:
                        raise MG400Error("the MG400 closed the feedback connection")
                    buf += chunk
            except BlockingIOError:
                pass
            finally:
                sock.settimeout(self._dashboard.gettimeout())
            while len(buf) < FEEDBACK_BYTES:
                chunk = sock.recv(FEEDBACK_BYTES - len(buf))
                if not chunk:
                    raise MG400Error("the MG400 closed the feedback connection")
                buf += chunk
        except OSError as e:
            raise MG400Error(f"feedback: {e}") from None
        whole = len(buf) // FEEDBACK_BYTES
        packet = buf[(whole - 1) * FEEDBACK_BYTES:whole * FEEDBACK_BYTES]
        self._buffers[sock] = buf[whole * FEEDBACK_BYTES:]
        return parse_feedback(packet)
