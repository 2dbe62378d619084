"""The MG400 client against a fake controller on localhost: command strings, replies, errors, feedback packets."""
from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest

from bitouch_mjx.deploy import mg400


def packet(pose=(250.0, -10.5, 40.0, 12.0), joints=(1.0, 20.0, 30.0, -4.0), mode=5, check=mg400.CHECK_VALUE):
    buf = bytearray(mg400.FEEDBACK_BYTES)
    buf[0:2] = mg400.FEEDBACK_BYTES.to_bytes(2, "little")
    buf[24:32] = mode.to_bytes(8, "little")
    buf[48:56] = check.to_bytes(8, "little")
    buf[432:480] = np.array([*joints, 0, 0], "<f8").tobytes()
    buf[624:672] = np.array([*pose, 0, 0], "<f8").tobytes()
    return bytes(buf)


class FakeController:
    """Three listening ports. Dashboard and motion reply `0,{values},Cmd;` (or a set ErrorID); feedback sends
    the queued packets, split at awkward places, as a stream."""

    def __init__(self):
        self.received: list[str] = []
        self.error_for: dict[str, int] = {}
        self.values_for = {"GetPose": "250.0,-10.5,40.0,12.0,0.0,0.0", "GetAngle": "1.0,20.0,30.0,-4.0,0.0,0.0",
                           "GetErrorID": "[[22],[],[],[],[],[]]"}
        self.delay_for: dict[str, float] = {}  # seconds before the reply
        self.echo_for: dict[str, str] = {}  # the command a reply names, where it is not the one sent
        self.feedback_stream = b""
        self.servers = [socket.create_server(("127.0.0.1", 0)) for _ in range(3)]
        self.ports = tuple(s.getsockname()[1] for s in self.servers)
        self.conns: list[socket.socket] = []
        self.feedback_ready = threading.Event()
        for server, handler in zip(self.servers, (self._commands, self._commands, self._feedback)):
            threading.Thread(target=self._until_closed, args=(handler, server), daemon=True).start()

    @staticmethod
    def _until_closed(handler, server):
        try:
            handler(server)
        except OSError:  # close() at the test's end
            pass

    def _commands(self, server):
        conn, _ = server.accept()
        self.conns.append(conn)
        buf = b""
        while True:
            chunk = conn.recv(4096)
            if not chunk:
                return
            buf += chunk
            while b")" in buf:
                cmd, _, buf = buf.partition(b")")
                cmd = cmd.decode() + ")"
                self.received.append(cmd)
                name = cmd.split("(")[0]
                time.sleep(self.delay_for.get(name, 0.0))
                # the reply arrives in two pieces, as TCP may deliver it
                echo = self.echo_for.get(name, cmd)
                reply = f"{self.error_for.get(name, 0)},{{{self.values_for.get(name, '')}}},{echo};".encode()
                conn.sendall(reply[:3])
                time.sleep(0.01)
                conn.sendall(reply[3:])

    def _feedback(self, server):
        conn, _ = server.accept()
        self.conns.append(conn)
        self.feedback_conn = conn
        self.feedback_ready.set()

    def send_feedback(self, data: bytes, pieces=(7, 700)):
        assert self.feedback_ready.wait(5.0)
        cuts = [0, *pieces, len(data)]
        for a, b in zip(cuts, cuts[1:]):
            self.feedback_conn.sendall(data[a:b])

    def close(self):
        for s in self.conns + self.servers:
            s.close()


@pytest.fixture
def controller():
    fake = FakeController()
    yield fake
    fake.close()


@pytest.fixture
def arm(controller):
    with mg400.MG400("127.0.0.1", limits_mm=((150, 350), (-150, 150), (0, 120)), ports=controller.ports,
                     timeout_s=2.0) as client:
        yield client


def test_commands_are_sent_as_the_protocol_spells_them(arm, controller):
    arm.clear_error()
    arm.enable()
    arm.speed_factor(10)
    arm.mov_l(250, -10.5, 39.25, 12)
    arm.servo_p(251.0004, -10.5, 39.25, 14)  # 1 mm and 2° from the MovL's target
    arm.sync()
    assert controller.received == ["ClearError()", "EnableRobot()", "SpeedFactor(10)",
                                   "MovL(250.000,-10.500,39.250,12.000)", "ServoP(251.000,-10.500,39.250,14.000)",
                                   "Sync()"]


def test_queries_return_the_replys_numbers(arm):
    np.testing.assert_array_equal(arm.get_pose(), [250.0, -10.5, 40.0, 12.0])
    np.testing.assert_array_equal(arm.get_angle(), [1.0, 20.0, 30.0, -4.0])
    assert arm.error_ids() == "[[22],[],[],[],[],[]]"  # nested lists, not numbers


def test_a_late_reply_puts_the_link_out_of_use(controller):
    controller.delay_for["GetPose"] = 0.5
    with mg400.MG400("127.0.0.1", ports=controller.ports, timeout_s=0.2) as arm:
        with pytest.raises(mg400.MG400Error, match="out of step"):
            arm.get_pose()
        time.sleep(0.5)  # the late reply has arrived; it must not be taken for GetAngle's
        with pytest.raises(mg400.MG400Error, match="GetAngle\\(\\) not sent"):
            arm.get_angle()
        assert controller.received == ["GetPose()"]


def test_a_reply_naming_another_command_is_refused(arm, controller):
    controller.echo_for["GetAngle"] = "GetPose()"
    with pytest.raises(mg400.MG400Error, match=r"the reply to GetAngle\(\) names GetPose\(\)"):
        arm.get_angle()


def test_a_non_zero_error_id_raises(arm, controller):
    controller.error_for["MovL"] = -2
    with pytest.raises(mg400.MG400Error, match=r"MovL\(.*\) failed: ErrorID -2"):
        arm.mov_l(250, 0, 40, 0)
    assert arm.enable().command == "EnableRobot()"  # the link is still in step: the next reply is its own


def test_targets_outside_the_limits_are_refused_before_sending(arm, controller):
    with pytest.raises(ValueError, match=r"z = -5.0 mm is outside the limits \[0, 120\] mm"):
        arm.mov_l(250, 0, -5, 0)
    with pytest.raises(ValueError, match="not a finite target"):
        arm.servo_p(float("nan"), 0, 40, 0)
    with pytest.raises(ValueError, match="1..100"):
        arm.speed_factor(0)
    arm.mov_l(250, 0, 40, 0)
    with pytest.raises(ValueError, match="ServoP step of 6.0 mm"):
        arm.servo_p(250, 6, 40, 0)  # streamed, 6 mm from the last target: more than max_step_mm
    with pytest.raises(ValueError, match="6.0°"):
        arm.servo_p(250, 0, 40, -6)
    assert controller.received == ["MovL(250.000,0.000,40.000,0.000)"]


def test_the_first_servo_step_is_measured_from_the_arms_pose(arm, controller):
    arm.servo_p(252, -10.5, 40, 12)  # GetPose says (250, -10.5, 40, 12): 2 mm away
    assert controller.received == ["GetPose()", "ServoP(252.000,-10.500,40.000,12.000)"]


def test_no_move_without_limits(controller):
    with mg400.MG400("127.0.0.1", ports=controller.ports) as arm:
        with pytest.raises(ValueError, match="no move without limits_mm"):
            arm.mov_l(250, 0, 40, 0)
        arm.sync()
    assert controller.received == ["Sync()"]


def test_feedback_is_the_newest_whole_packet(arm, controller):
    # two packets and a part of a third already waiting: the second is the newest whole one
    older, newer = packet(pose=(200, 0, 50, 0)), packet(pose=(210.25, 5, 45, -30), joints=(2, 3, 4, 5), mode=9)
    controller.send_feedback(older + newer + packet()[:100])
    time.sleep(0.1)
    fb = arm.feedback()
    assert fb.robot_mode == 9
    np.testing.assert_array_equal(fb.pose, [210.25, 5, 45, -30])
    np.testing.assert_array_equal(fb.joints_deg, [2, 3, 4, 5])
    # the partial third packet completes later and is then the one returned
    threading.Timer(0.05, lambda: controller.feedback_conn.sendall(packet()[100:])).start()
    np.testing.assert_array_equal(arm.feedback().pose, [250.0, -10.5, 40.0, 12.0])


def test_feedback_survives_a_timeout_mid_packet_and_bytes_lost(controller):
    with mg400.MG400("127.0.0.1", ports=controller.ports, timeout_s=0.2) as arm:
        whole = packet(pose=(220.0, 1.0, 2.0, 3.0))
        controller.send_feedback(whole[:700], pieces=())
        with pytest.raises(mg400.MG400Error, match="feedback"):
            arm.feedback()  # the rest is late
        controller.send_feedback(whole[700:], pieces=())
        np.testing.assert_array_equal(arm.feedback().pose, [220.0, 1.0, 2.0, 3.0])  # the first 700 bytes kept
        # 100 stray bytes (a packet's tail, say) before the next packet: realigned on the check value
        controller.send_feedback(b"\x07" * 100 + packet(pose=(230.0, 0, 0, 0)), pieces=(50,))
        np.testing.assert_array_equal(arm.feedback().pose, [230.0, 0, 0, 0])


def test_a_packet_without_the_check_value_is_refused():
    with pytest.raises(mg400.MG400Error, match="check value 0x1 at byte 48"):
        mg400.parse_feedback(packet(check=1))
    with pytest.raises(mg400.MG400Error, match="1439 bytes"):
        mg400.parse_feedback(packet()[:-1])


def test_replies_parse_with_and_without_values():
    assert mg400.parse_reply("0,{},EnableRobot()") == mg400.Reply(0, "", "EnableRobot()")
    reply = mg400.parse_reply("-1,{1.5, -2},GetPose();")
    assert (reply.error_id, reply.numbers(), reply.command) == (-1, (1.5, -2.0), "GetPose()")
    assert mg400.parse_reply("0,{[[22],[]]},GetErrorID()").values == "[[22],[]]"
    with pytest.raises(mg400.MG400Error, match="not numbers"):
        mg400.parse_reply("0,{[[22],[]]},GetErrorID()").numbers()
    with pytest.raises(mg400.MG400Error, match="unexpected reply"):
        mg400.parse_reply("garbage")


def test_no_controller_is_one_clear_error():
    free = socket.create_server(("127.0.0.1", 0))
    port = free.getsockname()[1]
    free.close()  # nothing listens there now
    with pytest.raises(mg400.MG400Error, match="cannot connect to the MG400 at 127.0.0.1"):
        mg400.MG400("127.0.0.1", ports=(port, port, port), timeout_s=0.5)
