"""A client for one Dobot MG400 over its TCP/IP protocol (V3, 4-axis; REFERENCE §7). numpy and sockets only.

    with MG400("192.168.1.6", limits_mm=((150, 350), (-150, 150), (0, 120))) as arm:
        arm.clear_error(); arm.enable(); arm.speed_factor(10)
        x, y, z, r = arm.get_pose()              # flange pose in the arm's base frame, mm and degrees
        arm.mov_l(x, y, z - 5, r); arm.sync()    # queued linear move, then wait for the queue to empty
        arm.servo_p(x, y, z - 5.5, r)            # streamed set-point, at most max_step_mm from the last
        feedback = arm.feedback()                # the latest 8 ms status packet (port 30004)

Ports: 29999 dashboard (settings and queries), 30003 motion (queued moves), 30004 feedback. Commands are
ASCII `Name(a,b,...)`; every reply is `ErrorID,{values},Name(...);`, and a non-zero ErrorID raises
MG400Error.

Safety: moves need `limits_mm` (x, y, z ranges in the arm's base frame), and a target outside them raises
ValueError before anything is sent: the controller checks reach, not the table or the other arm. A streamed
`servo_p`, which the arm follows at once, may also lie at most `max_step_mm` / `max_step_deg` from the last
target sent (or, before any, from the arm's pose). A reply that does not come in time, or names another
command, leaves the link out of step: that connection then refuses every command until a new MG400 is made.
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
_CHECK_BYTES, _CHECK_AT = CHECK_VALUE.to_bytes(8, "little"), 48
# The fields used here, by byte offset, little-endian. 48, 432 and 624 are REFERENCE §7's; robot_mode at 24
# is from Dobot's published packet layout, whose test_value sits at the same byte 48.
FEEDBACK_DTYPE = np.dtype({"names": ["robot_mode", "test_value", "q_actual", "tool_vector_actual"],
                           "formats": ["<u8", "<u8", ("<f8", 6), ("<f8", 6)],
                           "offsets": [24, _CHECK_AT, 432, 624], "itemsize": FEEDBACK_BYTES})
# Greedy braces: GetErrorID()'s values are nested lists, `{[[...],[],...]}`.
_REPLY = re.compile(r"^\s*(-?\d+)\s*,\s*\{(.*)\}\s*,\s*(.*?);?\s*$", re.S)
SYNC_TIMEOUT_S = 120.0  # Sync() answers when the queued moves have finished


class MG400Error(RuntimeError):
    """The controller answered a command with a non-zero ErrorID, or the link failed."""


@dataclasses.dataclass(frozen=True)
class Reply:
    error_id: int
    values: str  # the text between the braces, as sent
    command: str

    def numbers(self) -> tuple[float, ...]:
        try:
            return tuple(float(v) for v in self.values.split(",") if v.strip())
        except ValueError:
            raise MG400Error(f"{self.command} replied {{{self.values}}}, not numbers") from None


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
    return Reply(int(error_id), values.strip(), command.strip())


def _name(command: str) -> str:
    return command.split("(")[0].strip().lower()  # the controller takes names in any case


def parse_feedback(packet: bytes) -> Feedback:
    if len(packet) != FEEDBACK_BYTES:
        raise MG400Error(f"feedback packet of {len(packet)} bytes, expected {FEEDBACK_BYTES}")
    record = np.frombuffer(packet, FEEDBACK_DTYPE, count=1)[0]
    if int(record["test_value"]) != CHECK_VALUE:
        raise MG400Error(f"feedback check value {int(record['test_value']):#x} at byte 48, expected {CHECK_VALUE:#x}: "
                         "out of step with the packet stream")
    return Feedback(int(record["robot_mode"]), np.array(record["q_actual"][:4]),
                    np.array(record["tool_vector_actual"][:4]))


def align_feedback(buf: bytes) -> bytes:
    """`buf` from the first packet start that carries the check value (bytes before it dropped)."""
    if len(buf) < _CHECK_AT + 8 or buf[_CHECK_AT:_CHECK_AT + 8] == _CHECK_BYTES:
        return buf
    at = buf.find(_CHECK_BYTES, _CHECK_AT + 1)
    return buf[-(_CHECK_AT + 7):] if at < 0 else buf[at - _CHECK_AT:]  # keep a tail that may hold its start


def _target(x, y, z, r) -> np.ndarray:
    target = np.array([x, y, z, r], float)
    if not np.all(np.isfinite(target)):
        raise ValueError(f"not a finite target: {target}")
    return target


class MG400:
    def __init__(self, host: str = "192.168.1.6", limits_mm: Sequence[Sequence[float]] | None = None,
                 timeout_s: float = 2.0, max_step_mm: float = 5.0, max_step_deg: float = 5.0,
                 ports: tuple[int, int, int] = (DASHBOARD_PORT, MOTION_PORT, FEEDBACK_PORT)):
        self.limits_mm = None if limits_mm is None else np.asarray(limits_mm, float).reshape(3, 2)
        self.timeout_s = float(timeout_s)
        self.max_step_mm, self.max_step_deg = float(max_step_mm), float(max_step_deg)
        self.last_target: np.ndarray | None = None  # the last move's (x, y, z, r)
        self._sockets: list[socket.socket] = []
        self._out_of_step: set[socket.socket] = set()
        try:
            self._dashboard, self._motion, self._feedback = (self._connect(host, p) for p in ports)
        except OSError as e:
            self.close()
            raise MG400Error(f"cannot connect to the MG400 at {host}: {e}") from None
        self._buffers = {s: b"" for s in self._sockets}

    def _connect(self, host, port):
        s = socket.create_connection((host, port), timeout=self.timeout_s)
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
    def _request(self, sock: socket.socket, command: str, timeout_s: float | None = None) -> Reply:
        if sock in self._out_of_step:
            raise MG400Error(f"{command} not sent: an earlier reply went missing on this link; make a new MG400")
        try:
            sock.settimeout(timeout_s or self.timeout_s)
            sock.sendall(command.encode("ascii"))
            while b";" not in self._buffers[sock]:
                chunk = sock.recv(4096)
                if not chunk:
                    raise MG400Error(f"the MG400 closed the connection after {command}")
                self._buffers[sock] += chunk
        except OSError as e:  # timeouts included: a late reply would be taken for the next command's
            self._out_of_step.add(sock)
            raise MG400Error(f"{command}: {e}; this link is now out of step, make a new MG400") from None
        text, _, self._buffers[sock] = self._buffers[sock].partition(b";")
        reply = parse_reply(text.decode("ascii", "replace"))
        if _name(reply.command) != _name(command):
            self._out_of_step.add(sock)
            raise MG400Error(f"the reply to {command} names {reply.command}: this link is out of step")
        if reply.error_id != 0:
            raise MG400Error(f"{command} failed: ErrorID {reply.error_id} (GetErrorID() says why)")
        return reply

    def dashboard(self, command: str, timeout_s: float | None = None) -> Reply:
        return self._request(self._dashboard, command, timeout_s)

    def motion(self, command: str, timeout_s: float | None = None) -> Reply:
        return self._request(self._motion, command, timeout_s)

    def enable(self) -> Reply:
        return self.dashboard("EnableRobot()")

    def disable(self) -> Reply:
        return self.dashboard("DisableRobot()")

    def clear_error(self) -> Reply:
        return self.dashboard("ClearError()")

    def error_ids(self) -> str:
        """The controller's current alarms, as GetErrorID() lists them (nested lists of codes)."""
        return self.dashboard("GetErrorID()").values

    def speed_factor(self, percent: int) -> Reply:
        if not 1 <= int(percent) <= 100:
            raise ValueError(f"speed factor is a percentage in 1..100, not {percent}")
        return self.dashboard(f"SpeedFactor({int(percent)})")

    def get_pose(self) -> np.ndarray:
        """Flange (x, y, z) in mm and r in degrees, in the arm's base frame."""
        return np.array(self.dashboard("GetPose()").numbers()[:4])

    def get_angle(self) -> np.ndarray:
        """J1..J4 in degrees."""
        return np.array(self.dashboard("GetAngle()").numbers()[:4])

    def check_target(self, x: float, y: float, z: float) -> None:
        if self.limits_mm is None:
            raise ValueError("no move without limits_mm: give the box (x, y, z ranges, mm) the flange may enter")
        for name, v, (lo, hi) in zip("xyz", (x, y, z), self.limits_mm):
            if not lo <= v <= hi:
                raise ValueError(f"target {name} = {v:.1f} mm is outside the limits [{lo:g}, {hi:g}] mm; not sent")

    def _move(self, name: str, target: np.ndarray) -> Reply:
        args = ",".join(f"{v:.3f}" for v in target)
        self.check_target(*target[:3])
        reply = self.motion(f"{name}({args})")
        self.last_target = target
        return reply

    def mov_l(self, x, y, z, r) -> Reply:
        """Queued straight-line move of the flange to (x, y, z) mm, r degrees, at the speed factor's pace."""
        return self._move("MovL", _target(x, y, z, r))

    def servo_p(self, x, y, z, r) -> Reply:
        """Streamed Cartesian set-point (newer firmware): the arm goes there at once, not queued."""
        target = _target(x, y, z, r)
        ref = self.last_target if self.last_target is not None else self.get_pose()
        step = float(np.linalg.norm(target[:3] - ref[:3]))
        turn = abs((target[3] - ref[3] + 180.0) % 360.0 - 180.0)
        if step > self.max_step_mm or turn > self.max_step_deg:
            raise ValueError(f"ServoP step of {step:.1f} mm and {turn:.1f}° from the last target exceeds "
                             f"{self.max_step_mm:g} mm / {self.max_step_deg:g}°; use mov_l for large moves")
        return self._move("ServoP", target)

    def sync(self, timeout_s: float = SYNC_TIMEOUT_S) -> Reply:
        """Returns when every queued move has finished."""
        return self.motion("Sync()", timeout_s)

    # --- feedback -------------------------------------------------------------------------------
    def feedback(self) -> Feedback:
        """The newest complete status packet: what the socket holds is read, older packets are dropped, and
        if none is complete this waits for the next (every 8 ms). A stream out of step (bytes lost) is
        realigned on the packets' check value."""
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
                sock.settimeout(self.timeout_s)
            buf = align_feedback(buf)
            while len(buf) < FEEDBACK_BYTES:
                chunk = sock.recv(1 << 16)
                if not chunk:
                    raise MG400Error("the MG400 closed the feedback connection")
                buf = align_feedback(buf + chunk)
        except OSError as e:
            raise MG400Error(f"feedback: {e}") from None
        finally:
            self._buffers[sock] = buf  # a partial packet waits for its rest
        whole = len(buf) // FEEDBACK_BYTES
        newest = buf[(whole - 1) * FEEDBACK_BYTES:whole * FEEDBACK_BYTES]
        if newest[_CHECK_AT:_CHECK_AT + 8] != _CHECK_BYTES:  # out of step after the first: take that one
            newest, whole = buf[:FEEDBACK_BYTES], 1
        self._buffers[sock] = buf[whole * FEEDBACK_BYTES:]
        return parse_feedback(newest)
