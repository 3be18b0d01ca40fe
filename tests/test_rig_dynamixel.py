"""The LEAP hand adapter (dynamixel-sdk) against the Protocol 2.0 servo emulator on a
pseudo-terminal: packets, CRC and stuffing checked against the SDK's own, the LEAP set-up
(mode, gains, current limit) read back from the servos' control tables, exact round trips
of goal and present positions, and the faults: a servo that stops answering, a damaged
status packet, the wrong baud rate, a port that is not there."""
from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import tacdex
from tacdex.rig import CommunicationError, DeviceUnavailable, ServoNotResponding
from tacdex.rig.errors import ServoHardwareError
from tacdex.rig.configs import DynamixelHandConfig
from tacdex.rig.dynamixel import protocol as p
from tacdex.rig.dynamixel.emulator import DynamixelBusEmulator
from tacdex.rig.dynamixel.leap import DynamixelHand
from tacdex.rig.dynamixel.protocol import XSeries as X
from leap_urdf import leap_style_hand

dynamixel_sdk = pytest.importorskip("dynamixel_sdk")  # pinned in requirements.txt: present wherever tests run

HAND = tacdex.load_hand()
TICK = p.POSITION_RAD_PER_TICK
# The emulator shares this process, and the machine, with other work: wait longer for an
# answer than the SDK's 35 ms estimate, which a real U2D2 meets with microseconds to spare.
TIMEOUT_MS = 1000.0  # 250 ms failed once at the first contact with the machine at load 4 (make test beside a training run)


def leap_config(bus, **kw) -> DynamixelHandConfig:
    return DynamixelHandConfig(port=bus.path, timeout_ms=TIMEOUT_MS, **kw)


@pytest.fixture
def bus():
    with DynamixelBusEmulator(range(16)) as b:
        yield b


@pytest.fixture
def leap(bus):
    h = DynamixelHand(leap_config(bus), HAND)
    yield h
    h.close()


# ---- the protocol, against the SDK's implementation ----------------------------------------
def test_crc_table_is_the_sdks():
    sdk = dynamixel_sdk.PacketHandler(2.0)
    rng = np.random.default_rng(0)
    for n in (0, 1, 7, 64, 300):
        data = rng.integers(0, 256, n).tolist()
        assert p.crc16(bytes(data)) == sdk.updateCRC(0, data, n)
    # the e-Manual's example: PING to id 1 is FF FF FD 00 01 03 00 01 19 4E
    assert p.build_packet(1, p.PING) == bytes.fromhex("FFFFFD000103000119 4E".replace(" ", ""))


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=40), st.integers(0, 0xFC))
def test_stuffing_round_trips_and_matches_the_sdk(params, servo_id):
    params = b"\xff\xff\xfd" + params if servo_id % 2 else params  # make headers inside common
    packet = p.build_packet(servo_id, p.WRITE, params)
    assert p.PacketParser().push(b"\x00\xff" + packet) == [p.Packet(servo_id, p.WRITE, params)]
    assert p.HEADER not in packet[4:], "a header inside the body"
    sdk = dynamixel_sdk.PacketHandler(2.0)
    raw = [0xFF, 0xFF, 0xFD, 0x00, servo_id, (len(params) + 3) & 0xFF, (len(params) + 3) >> 8, p.WRITE, *params, 0, 0]
    stuffed = sdk.addStuffing(raw)
    assert bytes(stuffed[:-2]) == packet[:-2]  # same stuffing, same length field


def test_parser_drops_a_damaged_packet_and_keeps_the_next():
    good = p.build_packet(3, p.PING)
    bad = bytearray(p.build_packet(2, p.PING))
    bad[-1] ^= 1
    parser = p.PacketParser()
    assert parser.push(bytes(bad) + good[:5]) == []
    assert parser.push(good[5:]) == [p.Packet(3, p.PING, b"")]
    assert parser.crc_errors == 1


def test_sdk_ping_read_write_against_the_emulator(bus, monkeypatch):
    # the SDK waits 2 x its latency timer (16 ms) + 2 ms for an answer; on a loaded CI core
    # the emulator thread can miss that, and this test is about the protocol, not the timing
    monkeypatch.setattr(dynamixel_sdk.port_handler, "LATENCY_TIMER", 100)
    port = dynamixel_sdk.PortHandler(bus.path)
    assert port.openPort() and port.setBaudRate(4_000_000)
    ph = dynamixel_sdk.PacketHandler(2.0)
    model, result, error = ph.ping(port, 7)
    assert (model, result, error) == (1240, dynamixel_sdk.COMM_SUCCESS, 0)  # the e-Manual's XC330-M288 (the LEAP hand's)
    assert ph.write2ByteTxRx(port, 7, X.POSITION_P_GAIN.address, 640)[0] == dynamixel_sdk.COMM_SUCCESS
    assert ph.read2ByteTxRx(port, 7, X.POSITION_P_GAIN.address)[:2] == (640, dynamixel_sdk.COMM_SUCCESS)
    # EEPROM with torque on: the access error, and the value stays
    ph.write1ByteTxRx(port, 7, X.TORQUE_ENABLE.address, 1)
    assert ph.write1ByteTxRx(port, 7, X.OPERATING_MODE.address, 5) == (dynamixel_sdk.COMM_SUCCESS, p.ERR_ACCESS)
    assert bus.servo(7).get(X.OPERATING_MODE) == 3
    assert ph.ping(port, 40)[1] == dynamixel_sdk.COMM_RX_TIMEOUT  # nobody at id 40
    port.closePort()
    assert bus.snapshot()["crc_errors"] == 0


# ---- the LEAP hand adapter -----------------------------------------------------------------
def test_connect_sets_up_the_hand_as_leap_hand_api_does(bus, leap):
    bus.settle()  # the last sync writes have no reply to wait for
    assert bus.line_speed() == 4_000_000
    for i in range(16):
        s = bus.servo(i)
        assert s.get(X.OPERATING_MODE) == p.OPERATING_MODE_CURRENT_BASED_POSITION
        assert s.torque_enabled
        side = i in (0, 4, 8)
        assert s.get(X.POSITION_P_GAIN) == (450 if side else 600)
        assert s.get(X.POSITION_D_GAIN) == (150 if side else 200)
        assert s.get(X.POSITION_I_GAIN) == 0
        assert s.get(X.GOAL_CURRENT) == 350
        assert s.get(X.GOAL_POSITION) == 2048  # held where it was: flat, the URDF's zero
    counts = bus.snapshot()
    # model number and operating mode of each, and the first servo's torque (off: no grip to keep)
    assert counts["read"] == 33 and counts["sync_read"] == 1
    assert "ping" not in counts
    assert counts.get("crc_errors", 0) == counts.get("wrong_speed_packets", 0) == 0


def test_command_and_read_round_trip_in_driver_order(bus, leap):
    assert leap.joint_names == list(HAND.joint_names)
    lo, hi = np.asarray(HAND.joint_limits).T
    q = lo + (hi - lo) * np.linspace(0.1, 0.9, 16)
    sent = leap.command(q)
    bus.settle()
    ticks = [bus.servo(i).get(X.GOAL_POSITION, signed=True) for i in range(16)]
    assert ticks == np.round((q + np.pi) / TICK).astype(int).tolist()  # servo id i = driver joint i
    state = leap.read()
    assert np.abs(state.position - q).max() <= TICK / 2 + 1e-12
    np.testing.assert_allclose(state.position, np.array(ticks) * TICK - np.pi)
    assert sent.t_ns <= state.t_ns <= time.monotonic_ns()
    # past the limits: clipped to them, exactly as the simulated hand clips
    far = leap.command(np.full(16, 10.0))
    np.testing.assert_array_equal(far.position, hi)


def test_velocity_and_current_in_si_units_and_the_current_limit_holds(bus, leap):
    bus.servo(2).set(X.PRESENT_VELOCITY, -10)
    bus.servo(3).load_ma = 200
    bus.servo(4).load_ma = -5000  # pushing harder than the limit
    s = leap.read()
    assert s.velocity[2] == pytest.approx(-10 * p.VELOCITY_RAD_S_PER_UNIT)
    # the XC330's control table: Present Current and Goal Current in 1.0 mA a unit (e-Manual)
    assert s.current_ma[3] == pytest.approx(200.0)
    assert s.current_ma[4] == pytest.approx(-350.0)  # the goal current caps it: the 350 limit is 350 mA
    assert leap.current_ma_per_unit == 1.0 and leap.models == {i: 1240 for i in range(16)}


@pytest.mark.parametrize("model", [1200, 1220, 1240])  # XL330-M288, XC330-T288, XC330-M288: all 1.0 mA
def test_current_units_come_from_the_servos_model(model):
    with DynamixelBusEmulator(range(16), model_number=model) as b:
        hand = DynamixelHand(leap_config(b), HAND)
        b.servo(3).load_ma = 120
        assert hand.read().current_ma[3] == pytest.approx(120.0) and hand.current_limit_ma == 350.0
        hand.close()


def test_an_unknown_servo_model_is_refused_by_name():
    with DynamixelBusEmulator(range(16), model_number=1020) as b:  # an XM430-W350: another current unit
        with pytest.raises(CommunicationError, match=r"model 1020, .*current_ma_per_unit"):
            DynamixelHand(leap_config(b), HAND)


def test_a_servo_that_stops_answering_is_named_and_does_not_hang(bus, leap):
    leap.read()
    bus.silence(9)
    t0 = time.monotonic()
    with pytest.raises(ServoNotResponding) as e:
        leap.read()
    assert time.monotonic() - t0 < 2 * TIMEOUT_MS / 1e3 + 2 * 2 * TIMEOUT_MS / 1e3 + 1.0  # sync reads + probes
    assert e.value.ids == [9]
    assert f"servo id 9 (joint '{HAND.joint_names[9]}')" in str(e.value) and bus.path in str(e.value)
    assert isinstance(e.value, OSError)


def test_a_servo_missing_at_connect_is_named(bus):
    bus.silence(0)
    bus.silence(13)
    with pytest.raises(ServoNotResponding, match=r"servos id 0 \(joint '1'\), id 13 .*first contact") as e:
        DynamixelHand(leap_config(bus), HAND)
    assert e.value.ids == [0, 13]


def test_a_damaged_status_packet_is_retried_once(bus, leap):
    before = bus.snapshot()
    bus.corrupt_next_status(5)
    state = leap.read()  # the first sync read fails its CRC; the probes find everyone; the retry succeeds
    after = bus.snapshot()
    assert after["status_corrupted"] - before.get("status_corrupted", 0) == 1
    assert after["sync_read"] - before["sync_read"] == 2
    assert after["read"] - before["read"] == 16
    assert state.position.shape == (16,)


def test_damage_beyond_the_retries_is_a_communication_error(bus):
    hand = DynamixelHand(leap_config(bus, retries=0), HAND)
    bus.corrupt_next_status(5)
    with pytest.raises(CommunicationError, match=r"sync read on .* failed on 1 try: \[TxRxResult\] Incorrect status packet"):
        hand.read()
    hand.close()


def test_the_wrong_baud_rate_gets_no_answer(bus):
    with pytest.raises(ServoNotResponding, match="first contact"):
        DynamixelHand(DynamixelHandConfig(port=bus.path, baud=1_000_000, timeout_ms=50.0), HAND)
    assert bus.snapshot()["wrong_speed_packets"] == 16 * 2  # two probes of each servo


def test_a_port_that_is_not_there(tmp_path):
    with pytest.raises(DeviceUnavailable, match="cannot open .*nope.*plugged in"):
        DynamixelHand(DynamixelHandConfig(port=str(tmp_path / "nope")), HAND)


def test_a_closed_hand_keeps_its_grip_until_released(bus, tmp_path, monkeypatch):
    """docs/rig.md's safe stop: closing the rig (after a stop, or at the end of an episode)
    leaves the torque on, each servo at its last goal, and opening it again keeps that grip
    (no torque-off to rewrite the mode); the hand goes limp only when asked."""
    from tacdex import cli

    hand = DynamixelHand(leap_config(bus), HAND)
    q = hand.read().position + 0.3
    hand.command(q)
    hand.close()
    bus.settle()
    goals = [bus.servo(i).get(X.GOAL_POSITION, signed=True) for i in range(16)]
    assert all(bus.servo(i).torque_enabled for i in range(16))
    assert goals == [int(round((v + np.pi) / TICK)) for v in q]
    writes = []
    real = DynamixelHand._sync_write

    def spy(self, values, f):
        writes.append((f.address, sorted(set(values.values()))))
        return real(self, values, f)

    monkeypatch.setattr(DynamixelHand, "_sync_write", spy)
    DynamixelHand(leap_config(bus), HAND).close()  # opened again by the next run, and closed
    bus.settle()
    assert (X.TORQUE_ENABLE.address, [0]) not in writes and X.GOAL_POSITION.address not in [a for a, _ in writes]
    assert all(bus.servo(i).torque_enabled for i in range(16))
    assert [bus.servo(i).get(X.GOAL_POSITION, signed=True) for i in range(16)] == goals
    rig = tmp_path / "rig.toml"
    rig.write_text(f'hand_description = "leap_paxini"\n[hand]\nadapter = "dynamixel"\nport = "{bus.path}"\n'
                   f"timeout_ms = {TIMEOUT_MS}\n")
    assert cli.main(["release-hand", "--rig", str(rig)]) == 0  # the operator asks: limp
    bus.settle()
    assert not any(bus.servo(i).torque_enabled for i in range(16))


def test_torque_off_on_close_makes_the_hand_limp_at_close(bus):
    DynamixelHand(leap_config(bus, torque_off_on_close=True), HAND).close()
    bus.settle()
    assert not any(bus.servo(i).torque_enabled for i in range(16))


def test_read_write_cycle_time(bus, leap):
    """Measured and printed (issue 13 asks for the number): one sync read + one sync write."""
    q = np.zeros(16)
    n = 200
    bus.settle()
    before = bus.snapshot()
    t0 = time.perf_counter()
    for _ in range(n):
        leap.read()
        leap.command(q)
    ms = (time.perf_counter() - t0) / n * 1e3
    bus.settle()
    after = bus.snapshot()
    print(f"\nDynamixel read+write cycle against the emulator: {ms:.2f} ms")
    # exactly one sync read and one sync write a cycle: no retry, no probe
    assert (after["sync_read"] - before["sync_read"], after["sync_write"] - before["sync_write"]) == (n, n)
    assert after.get("read", 0) == before.get("read", 0)
    assert ms < TIMEOUT_MS  # no cycle waits out a timeout (about 2 ms here on a quiet machine)


# ---- hardware errors: the alert bit, the Hardware Error Status register, a reboot ----------
def test_a_servo_in_overload_is_named_with_its_cause_and_rebooted(bus, leap, monkeypatch):
    monkeypatch.setattr(dynamixel_sdk.port_handler, "LATENCY_TIMER", 100)  # the REBOOT's reply window, as below
    leap.read()
    bus.fault(6, p.HW_ERROR_OVERLOAD)  # the servo shuts its torque off, as its Shutdown register says
    assert not bus.servo(6).torque_enabled
    with pytest.raises(ServoHardwareError, match=rf"servo id 6 \(joint '{HAND.joint_names[6]}'\) on .* overload") as e:
        leap.read()
    assert e.value.ids == [6] and e.value.causes == {6: ["overload"]} and "reboot" in str(e.value)
    assert isinstance(e.value, OSError)
    leap.reboot([6])
    bus.settle()
    assert bus.snapshot()["reboot"] == 1
    assert bus.servo(6).get(X.HARDWARE_ERROR_STATUS) == 0 and bus.servo(6).torque_enabled
    q = leap.read().position.copy()
    q[6] = 0.5
    leap.command(q)
    bus.settle()
    assert leap.read().position[6] == pytest.approx(0.5, abs=TICK)  # it moves again


def test_a_servo_already_in_error_at_connect_is_named(bus):
    bus.fault(2, p.HW_ERROR_OVERHEATING | p.HW_ERROR_INPUT_VOLTAGE)
    with pytest.raises(ServoHardwareError, match=r"first contact: servo id 2 .*input voltage, overheating"):
        DynamixelHand(leap_config(bus), HAND)


def test_broadcast_ping_and_a_crc_error_reply(bus, monkeypatch):
    monkeypatch.setattr(dynamixel_sdk.port_handler, "LATENCY_TIMER", 100)
    port = dynamixel_sdk.PortHandler(bus.path)
    assert port.openPort() and port.setBaudRate(4_000_000)
    ph = dynamixel_sdk.PacketHandler(2.0)
    found, result = ph.broadcastPing(port)
    assert result == dynamixel_sdk.COMM_SUCCESS
    assert found == {i: [1240, 52] for i in range(16)}  # model number and firmware of each
    bad = bytearray(p.build_packet(3, p.READ, bytes([126, 0, 2, 0])))
    bad[-1] ^= 0xFF
    port.writePort(list(bad))
    bus.wait_for("crc_error_replies", 1)  # servo 3 answered with the CRC error (CI once looked too soon)
    bus.settle()
    assert bus.snapshot()["crc_error_replies"] == 1
    port.closePort()


def test_the_reboot_command_clears_a_fault_the_hand_cannot_open_with(bus, tmp_path, monkeypatch):
    from tacdex import cli

    # the SDK's REBOOT waits 2 x its latency timer for the status packet (as in the ping test
    # above): on a loaded core the emulator thread missed it once (make test beside a training run)
    monkeypatch.setattr(dynamixel_sdk.port_handler, "LATENCY_TIMER", 100)

    rig = tmp_path / "rig.toml"
    rig.write_text(f'hand_description = "leap_paxini"\n[hand]\nadapter = "dynamixel"\nport = "{bus.path}"\n'
                   f"timeout_ms = {TIMEOUT_MS}\n")
    bus.fault(6, p.HW_ERROR_OVERLOAD)
    assert cli.main(["reboot-servos", "--rig", str(rig), "--ids", "6"]) == 0
    assert bus.servo(6).hardware_error == 0
    DynamixelHand(leap_config(bus), HAND).close()  # opens again


def test_torque_on_holds_a_finger_curled_past_its_limit_where_it_is(bus):
    """A finger found past its limit (the PIP at 2.0 rad, past LEAP's 1.885) is held there
    when torque comes on (no 0.1 rad snap), with a warning naming it."""
    ticks = int(round((2.0 + np.pi) / TICK))
    bus.servo(2).set(X.PRESENT_POSITION, ticks)
    with pytest.warns(UserWarning, match=r"joint '2' .*2\.00 rad.*upper limit 1\.89"):
        hand = DynamixelHand(leap_config(bus), HAND)
    bus.settle()
    assert bus.servo(2).get(X.GOAL_POSITION, signed=True) == ticks
    assert hand.upper[2] == pytest.approx(ticks * TICK - np.pi)  # may stay where it was found, no further
    q = hand.read().position.copy()
    q[2] = 1.95
    assert hand.command(q).position[2] == pytest.approx(1.95)  # on its way back: not snapped to 1.885
    hand.close()


# ---- finding 8: the hand description against LEAP's official URDF -------------------------
def test_a_leap_style_urdf_with_the_shipped_joint_order_is_refused(bus, tmp_path):
    """The shipped joint_order is for the shipped URDF's names; on LEAP's it would drive the
    index's flexion joint with the side servo, to the side joint's limits, silently."""
    from tacdex.rig import RigConfigError

    hand = leap_style_hand(tmp_path, list(HAND.joint_names))
    assert hand.joint_limits[0] == pytest.approx((-0.314, 2.23))  # what the servo 0 would get: flexion's
    with pytest.raises(RigConfigError, match=r"joint_order puts URDF joint '1' \(palm_lower -> mcp_joint\), the index "
                       r"MCP forward \(flexion\) in its tree, at driver joint 0, the LEAP's index MCP side \(abduction\) "
                       r"servo.*write joint_order = \['0', '1', '2', '3', '4', '5',"):
        DynamixelHand(leap_config(bus), hand)
    assert bus.servo(0).get(X.TORQUE_ENABLE) == 0  # refused before anything reached the bus


def test_a_leap_style_urdf_with_leaps_joint_order_maps_side_and_flexion(bus, tmp_path):
    """LEAP's naming with joint_order "0".."15": servo 0 is the side joint, with its +-1.047
    limits and the side joints' softer gains; servo 1 flexes to 2.23; the PIP reaches 1.885."""
    from tacdex.rig.leap_joints import LEAP_JOINT_ORDER

    hand = DynamixelHand(leap_config(bus), leap_style_hand(tmp_path, list(LEAP_JOINT_ORDER)))
    assert (hand.lower[:3], hand.upper[:3]) == (pytest.approx([-1.047, -0.314, -0.506]), pytest.approx([1.047, 2.23, 1.885]))
    bus.settle()  # the gains go by sync write, which has no reply to wait for
    assert bus.servo(0).get(X.POSITION_P_GAIN) < bus.servo(1).get(X.POSITION_P_GAIN)  # LEAP's 0.75 on the side joint
    q = np.zeros(16)
    q[[0, 1, 2]] = 1.5
    assert hand.command(q).position[:3].tolist() == pytest.approx([1.047, 1.5, 1.5])  # side clipped, flexion not
    hand.close()


def test_the_shipped_description_is_leaps_kinematics_with_its_pip_limit():
    """The shipped URDF's names differ from LEAP's, its joint_order makes up for it, and its
    PIP limit is LEAP's 1.885 rad (a finger curled to 1.7 rad is in range)."""
    from tacdex.rig.leap_joints import check_leap_joint_order, leap_driver_order, urdf_joints

    check_leap_joint_order(HAND)  # no error
    joints = urdf_joints(HAND.urdf_path)
    assert (joints["0"].parent, joints["1"].parent) == ("palm_lower", "mcp_joint")  # the other way from LEAP's names
    assert leap_driver_order(list(HAND.joint_names), joints, HAND.base_link) == (list(HAND.joint_names), [])
    assert [HAND.joint_limits[i][1] for i in (2, 6, 10)] == [1.885] * 3


def test_a_urdf_that_cannot_tell_side_from_flexion_is_warned_about(tmp_path):
    from tacdex.rig.leap_joints import check_leap_joint_order

    hand = leap_style_hand(tmp_path, [str(i) for i in (0, 5, 2, 3, 4, 1, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15)])
    with pytest.warns(UserWarning) as warned:
        check_leap_joint_order(hand)
    lines = [str(w.message) for w in warned]
    assert len(lines) == 2 and "driver joints 0..3 (0, 5, 2, 3) are not one chain from 'palm_lower'" in lines[0]
    assert "driver joints 4..7 (4, 1, 6, 7)" in lines[1] and "check its joint_order" in lines[1]
