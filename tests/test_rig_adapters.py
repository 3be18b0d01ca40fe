"""Arm, camera and tactile adapters, each against a fake of its SDK (tacdex.rig.fakes) or the
PaXini emulator: the calls and units each SDK expects, the readings converted back, and the
faults (unreachable, unplugged, stopped) as DeviceErrors that name the component."""
from __future__ import annotations

import dataclasses
import sys
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import tacdex
import tacdex_core
from tacdex.rig import CommunicationError, DeviceUnavailable, RigConfigError, SdkMissing
from tacdex.rig.arm import UrRtdeArm, XArm
from tacdex.rig.camera import OpenCVCamera, RealSenseCamera, ReplayCamera
from tacdex.rig.configs import (OpenCVCameraConfig, PaxiniTactileConfig, RealSenseCameraConfig, ReplayCameraConfig,
                                UrRtdeArmConfig, XArmConfig)
from tacdex.rig.fakes.opencv import FakeOpenCV
from tacdex.rig.fakes.realsense import FakeRealSense
from tacdex.rig.fakes.ur_rtde import FakeUrController
from tacdex.rig.fakes.xarm import FakeXArmController
from tacdex.geometry import quat_to_rotvec, quat_to_rpy, rotvec_to_quat, rpy_to_quat, unit_quaternion
from tacdex.rig.tactile import PaxiniTactile
from test_driver_pty import finish, start_emulator, wait_link

HAND = tacdex.load_hand()
PALM_DOWN_ON_ARM = rotvec_to_quat([np.pi, 0.0, 0.0])


class ManualClock:
    """A clock the test moves by hand."""

    def __init__(self, t_ns: int = 1_000_000_000):
        self.t = t_ns

    def now_ns(self) -> int:
        return self.t

    def sleep_until(self, t_ns: int) -> None:
        self.t = max(self.t, t_ns)


# ---- poses ---------------------------------------------------------------------------------
quaternions = st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 0.1)


@settings(max_examples=200, deadline=None)
@given(quaternions)
def test_pose_conversions_round_trip(q):
    q = unit_quaternion(q)
    same_rotation = lambda a, b, tol: abs(np.dot(a, b)) > 1 - tol  # noqa: E731 (q and -q: one rotation)
    assert same_rotation(rotvec_to_quat(quat_to_rotvec(q)), q, 1e-12)
    assert same_rotation(rpy_to_quat(quat_to_rpy(q)), q, 1e-9)


def test_pose_conventions():
    s = np.sqrt(0.5)
    np.testing.assert_allclose(quat_to_rotvec([s, 0, 0, s]), [0, 0, np.pi / 2])  # 90 deg about z
    np.testing.assert_allclose(quat_to_rpy([s, 0, 0, s]), [0, 0, np.pi / 2])
    np.testing.assert_allclose(quat_to_rpy(rpy_to_quat([0.1, -0.2, 0.3])), [0.1, -0.2, 0.3])
    with pytest.raises(ValueError, match="zero length"):
        unit_quaternion([0, 0, 0, 0])


# ---- arms ----------------------------------------------------------------------------------
def test_ur_rtde_servo_and_read():
    ur = FakeUrController()
    arm = UrRtdeArm(UrRtdeArmConfig(port=ur.host, control_hz=20.0), control_sdk=ur.control, receive_sdk=ur.receive)
    s = arm.read()
    np.testing.assert_allclose(s.position, [0.4, 0.0, 0.3])
    np.testing.assert_allclose(s.quaternion, rotvec_to_quat([3.14159, 0, 0]))
    cmd = arm.command([0.5, 0.1, 0.2], PALM_DOWN_ON_ARM * 2)  # normalised on the way
    name, pose, speed, acc, t, lookahead, gain = ur.calls[-1]
    assert name == "servoL" and (t, lookahead, gain) == (0.05, 0.1, 300.0)
    np.testing.assert_allclose(pose, [0.5, 0.1, 0.2, np.pi, 0, 0])
    np.testing.assert_allclose(cmd.quaternion, PALM_DOWN_ON_ARM)
    np.testing.assert_allclose(arm.read().pose7, [0.5, 0.1, 0.2, *PALM_DOWN_ON_ARM], atol=1e-12)
    arm.close()
    assert [c[0] for c in ur.calls[-4:]] == ["servoStop", "stopScript", "control.disconnect", "receive.disconnect"]


def test_ur_rtde_faults():
    ur = FakeUrController()
    with pytest.raises(DeviceUnavailable, match="arm: cannot connect to the UR controller at 10.0.0.9"):
        UrRtdeArm(UrRtdeArmConfig(port="10.0.0.9"), control_sdk=ur.control, receive_sdk=ur.receive)
    arm = UrRtdeArm(UrRtdeArmConfig(port=ur.host), control_sdk=ur.control, receive_sdk=ur.receive)
    ur.protective_stop = True
    with pytest.raises(CommunicationError, match="refused servoL"):
        arm.command([0.5, 0.1, 0.2], PALM_DOWN_ON_ARM)
    ur.unplug()
    with pytest.raises(DeviceUnavailable, match=f"UR controller at {ur.host} disconnected"):
        arm.read()
    with pytest.raises(ValueError, match="position must be 3 finite numbers"):
        arm.command([0.5, np.nan, 0.2], PALM_DOWN_ON_ARM)


def test_xarm_servo_mode_units_and_faults():
    xa = FakeXArmController()
    arm = XArm(XArmConfig(port=xa.host), sdk=xa.wrapper)
    assert [c[0] for c in xa.calls] == ["XArmAPI", "clean_error", "motion_enable", "set_mode", "set_state"]
    assert (xa.mode, xa.state) == (1, 0)
    np.testing.assert_allclose(arm.read().position, [0.3, 0.0, 0.3])
    q = rpy_to_quat([np.pi, 0.1, -0.4])
    arm.command([0.25, -0.05, 0.4], q)
    np.testing.assert_allclose(xa.pose[:3], [250.0, -50.0, 400.0])  # mm
    np.testing.assert_allclose(rpy_to_quat(xa.pose[3:]), q, atol=1e-12)
    s = arm.read()
    np.testing.assert_allclose(s.position, [0.25, -0.05, 0.4])
    np.testing.assert_allclose(s.quaternion, q, atol=1e-12)
    xa.mode = 0  # someone switched the arm out of servo mode (e.g. from its pendant)
    with pytest.raises(CommunicationError, match="set_servo_cartesian returned code 1"):
        arm.command([0.25, -0.05, 0.4], q)
    xa.unplug()
    with pytest.raises(DeviceUnavailable, match="disconnected"):
        arm.read()
    arm.close()
    assert xa.calls[-2:] == [("set_state", 4), ("disconnect",)]
    with pytest.raises(DeviceUnavailable, match="cannot connect to the xArm at 1.2.3.4"):
        XArm(XArmConfig(port="1.2.3.4"), sdk=xa.wrapper)


def test_missing_sdks_say_what_to_install(monkeypatch):
    for module in ("pyrealsense2", "cv2", "rtde_control", "rtde_receive", "xarm", "xarm.wrapper"):
        monkeypatch.setitem(sys.modules, module, None)  # as if not installed, even where it is
    with pytest.raises(SdkMissing, match="camera: .*'pyrealsense2'.*pip install pyrealsense2"):
        RealSenseCamera(RealSenseCameraConfig())
    with pytest.raises(SdkMissing, match="'cv2'.*opencv-python-headless"):
        OpenCVCamera(OpenCVCameraConfig())
    with pytest.raises(SdkMissing, match="arm: .*'rtde_control'.*pip install ur-rtde"):
        UrRtdeArm(UrRtdeArmConfig(port="x"))
    with pytest.raises(SdkMissing, match="xarm-python-sdk"):
        XArm(XArmConfig(port="x"))


# ---- cameras -------------------------------------------------------------------------------
def test_realsense_colour_depth_and_unplug():
    rs = FakeRealSense()
    clock = ManualClock()
    cam = RealSenseCamera(RealSenseCameraConfig(port="123456789", width=64, height=48, fps=30, depth=True), clock, sdk=rs)
    i = cam.intrinsics  # the colour stream's, as the SDK reports them (the episode logs record them)
    assert (i.width, i.height, i.cx, i.cy, i.model) == (64, 48, 32.0, 24.0, "distortion.brown_conrady")
    assert rs.calls[0] == ("start", "123456789", {"color": (64, 48, "rgb8", 30), "depth": (64, 48, "z16", 30)})
    f = cam.read()
    assert f.t_ns == clock.t and f.color.shape == (48, 64, 3) and f.color.dtype == np.uint8
    assert f.depth.dtype == np.float32 and f.depth[0, 0] == pytest.approx(1.001)  # Z16 1001 x 0.001 m
    assert f.device_t_ns == int(1000.0 / 30 * 1e6)
    assert cam.read().color[0, 0, 0] == 2
    rs.unplug()
    with pytest.raises(DeviceUnavailable, match="camera: RealSense 123456789 delivered no frame within 1000 ms"):
        cam.read()
    cam.close()
    assert rs.calls[-1] == ("stop",)
    with pytest.raises(DeviceUnavailable, match="cannot start RealSense 999"):
        RealSenseCamera(RealSenseCameraConfig(port="999"), clock, sdk=FakeRealSense())


def test_realsense_depth_is_in_the_episode_log_and_replays(tmp_path):
    """Depth streamed is depth recorded (finding 4): each step's depth image on
    /depth/<camera> in the camera's own units, read back in metres, one per step, beside the
    colour; a replay of the log plays it again."""
    from tacdex.io import read_episode
    from tacdex.rig import SimRig
    from tacdex.rig.commands import RigAction, send_action
    from tacdex.rig.configs import SimRigConfig
    from tacdex.rig.recording import EpisodeLog
    from tacdex.view.source import load_source

    rs = FakeRealSense()
    seen = []
    with SimRig(SimRigConfig(image=False), camera=False, tactile=False) as rig:
        rig.camera = RealSenseCamera(RealSenseCameraConfig(width=32, height=24, depth=True), rig.clock, sdk=rs)
        log = EpisodeLog(tmp_path / "d.mcap", rig, {"source": "test"})
        for k in range(3):
            obs = rig.read()
            obs.camera.depth[0, :2] = (0.0, np.nan)  # no reading, either way the SDK may say it
            seen.append(obs.camera.depth.copy())
            a = RigAction(obs.arm.position, obs.arm.quaternion, obs.hand.position)
            log.write_step(obs, send_action(rig, a), a)
            rig.clock.sleep_until(rig.clock.now_ns() + 100_000_000)
        log.finish(True)
    ep = read_episode(tmp_path / "d.mcap")
    assert len(ep) == 3 and ep.depth_scale == {"realsense": FakeRealSense.DEPTH_SCALE}
    for k in range(3):
        d = ep.depth_m("realsense", k)
        assert d.shape == (24, 32) and d.dtype == np.float32 and ep.image("realsense", k).shape == (24, 32, 3)
        assert d[0, 0] == d[0, 1] == 0.0  # 0 = no reading
        np.testing.assert_allclose(d[1:], seen[k][1:], atol=1e-6)  # Z16 1000 + n, exactly
        assert d[5, 5] == pytest.approx(1.0 + (k + 1) * 0.001)
    assert len(load_source(tmp_path / "d.mcap").episode) == 3  # the viewer reads it too
    replay = ReplayCamera(ReplayCameraConfig(port=str(tmp_path / "d.mcap")), ManualClock())
    np.testing.assert_allclose(replay.read().depth, ep.depth_m("realsense", 0))


def test_opencv_webcam_rgb_and_unplug():
    cv2 = FakeOpenCV()
    cam = OpenCVCamera(OpenCVCameraConfig(port="0", width=32, height=24), ManualClock(), sdk=cv2)
    f = cam.read()
    assert f.color.shape == (24, 32, 3)
    assert f.color[0, 0].tolist() == [1, 0, 255]  # BGR (255, 0, 1) -> RGB
    cv2.unplug()
    with pytest.raises(DeviceUnavailable, match="failed 3 grabs in a row"):
        cam.read()
    with pytest.raises(DeviceUnavailable, match="cannot open camera '5'"):
        OpenCVCamera(OpenCVCameraConfig(port="5"), sdk=cv2)


def write_log_with_images(path, n=5, period_ns=100_000_000):
    t0 = time.time_ns()
    with tacdex_core.Recorder(str(path), HAND.sensor_names) as rec:
        for i in range(n):
            img = np.full((8, 8, 3), 10 * i, np.uint8)
            rec.write_joints(HAND.joint_names, [0.0] * 16, t_ns=t0 + i * period_ns)
            rec.write_image("front", img, t_ns=t0 + i * period_ns)
    return t0


def test_replay_camera_plays_a_log_on_the_rig_clock(tmp_path):
    log = tmp_path / "ep.mcap"
    t0 = write_log_with_images(log)
    clock = ManualClock()
    cam = ReplayCamera(ReplayCameraConfig(port=str(log)), clock)
    assert cam.camera == "front" and len(cam) == 5
    seen = []
    for step_ms in (0, 50, 50, 150, 100, 50):
        clock.t += step_ms * 1_000_000
        f = cam.read()
        assert f.t_ns == clock.t
        seen.append((int(f.color[0, 0, 0]), f.device_t_ns - t0))
    assert seen == [(0, 0), (0, 0), (10, 100_000_000), (20, 200_000_000), (30, 300_000_000), (40, 400_000_000)]
    clock.t += 1_000_000
    with pytest.raises(DeviceUnavailable, match="replay of .*ep.mcap \\(front\\) ended after 5 frames"):
        cam.read()
    looped = ReplayCamera(ReplayCameraConfig(port=str(log), loop=True), clock)
    looped.read()
    clock.t += 450_000_000
    assert looped.read().color[0, 0, 0] == 0
    with pytest.raises(RigConfigError, match="has cameras \\['front'\\]; name one \\(got 'side'\\)"):
        ReplayCamera(ReplayCameraConfig(port=str(log), camera="side"), clock)


# ---- tactile (the PaXini driver against its emulator) --------------------------------------
def read_until(tactile, done, timeout=20.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        frame = tactile.read()
        if done(frame):
            return frame
        time.sleep(0.01)
    raise AssertionError("timed out")


def test_paxini_gen2_fills_every_sensor_in_description_order(tmp_path):
    links = [tmp_path / "pax0", tmp_path / "pax1"]
    ems = [start_emulator(links[0], 400, 200, seed=1), start_emulator(links[1], 400, 200, seed=2)]
    for link in links:
        wait_link(link)
    tactile = PaxiniTactile(PaxiniTactileConfig(ports=tuple(map(str, links)), wait_s=0.05), HAND)
    assert tactile.sensor_names == list(HAND.sensor_names)
    before = time.monotonic_ns()
    frame = read_until(tactile, lambda f: (f.sensor_t_ns > before).all())
    assert frame.counts.shape == (HAND.num_taxels, 3) and frame.counts.dtype == np.int16
    assert frame.t_ns == frame.sensor_t_ns.min() <= time.monotonic_ns()  # the driver's stamps: the rig's clock
    assert np.abs(frame.counts).sum() > 0
    tactile.close()
    for e in ems:
        e.kill()
        e.wait()


def test_paxini_block_to_sensor_follows_the_wiring():
    # [driver] ports: port 0 carries thumb (0xEE = group 0) and index (0xFF = group 1)
    t = PaxiniTactile.__new__(PaxiniTactile)
    t.profile = "gen2"
    names = list(HAND.sensor_names)
    t.port_sensors = [[names.index(n) for n in wire] for wire in HAND.wiring.ports]
    expect = {(0, "pulp", 0): "thumb_pulp", (0, "tip", 0): "thumb_tip", (0, "tip", 1): "index_tip",
              (1, "pulp", 0): "middle_pulp", (1, "tip", 1): "ring_tip"}
    for (port, part, group), sensor in expect.items():
        assert names[t._sensor_of(port, tacdex_core.StampedBlock(part, group, np.zeros((15, 3), np.int16), 0))] == sensor


def test_paxini_cable_pulled_is_an_error_that_names_the_port(tmp_path):
    link = tmp_path / "pax0"
    em = start_emulator(link, 60, 200, seed=4)  # sends 60 frames, then closes the line
    wait_link(link)
    one_port = tmp_path / "one_port.toml"
    text = tacdex.hand_description_path("leap_paxini").read_text()
    text = text.replace('urdf = "leap_paxini.urdf"', f'urdf = "{tacdex.ASSETS / "hands/leap_paxini.urdf"}"')
    one_port.write_text(text.replace('ports = [{ first = "thumb", second = "index" }, { first = "middle", second = "ring" }]',
                                     'ports = [{ first = "thumb", second = "index" }]'))
    hand = tacdex.load_hand(one_port)
    tactile = PaxiniTactile(PaxiniTactileConfig(ports=(str(link),), wait_s=0.05), hand)
    last = None
    with pytest.raises(DeviceUnavailable, match=f"tactile: PaXini port {link} disconnected") as e:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 20:
            last = tactile.read()
    assert "cable" in str(e.value)
    assert last is not None and last.t_ns > 0  # the touch up to the fault was read
    tactile.close()
    finish(em)


def test_paxini_stale_port_and_port_count(tmp_path):
    link = tmp_path / "pax0"
    em = start_emulator(link, 5, 50, seed=5, extra=["--reader-timeout", "5"])
    wait_link(link)
    with pytest.raises(RigConfigError, match=r"\[tactile\] ports: hand 'leap_paxini' \(gen2\) is wired to 2 ports, the rig names 1"):
        PaxiniTactile(PaxiniTactileConfig(ports=(str(link),)), HAND)
    em.kill()
    em.wait()
    with pytest.raises(DeviceUnavailable, match="cannot open PaXini port .*nope"):
        PaxiniTactile(PaxiniTactileConfig(ports=(str(tmp_path / "nope"), str(tmp_path / "nope2"))), HAND)


def test_paxini_gen3_one_module_per_port(tmp_path):
    gen3 = tmp_path / "gen3.toml"
    text = tacdex.hand_description_path("leap_paxini").read_text()
    text = text.replace('urdf = "leap_paxini.urdf"', f'urdf = "{tacdex.ASSETS / "hands/leap_paxini.urdf"}"')
    text = text.replace('profile = "gen2"\nbaud = 460800', 'profile = "gen3"\nbaud = 921600')
    gen3.write_text(text)
    hand = tacdex.load_hand(gen3)
    assert hand.wiring.profile == "gen3"
    links = [tmp_path / "g0", tmp_path / "g1"]
    ems = [start_emulator(l, 100, 100, seed=i, extra=["--profile", "gen3"]) for i, l in enumerate(links)]
    for l in links:
        wait_link(l)
    tactile = PaxiniTactile(PaxiniTactileConfig(ports=tuple(map(str, links)), wait_s=0.05), hand)
    frame = read_until(tactile, lambda f: (f.sensor_t_ns[:2] > 0).all())
    assert (frame.sensor_t_ns[2:] == 0).all()  # sensors with no port of their own stay empty
    assert np.abs(frame.counts[:30]).sum() > 0 and not frame.counts[30:].any()
    tactile.close()
    for e in ems:
        e.kill()
        e.wait()


class FakePortReader:
    """A stand-in for tacdex_core.PortReader: GEN2 blocks of every pad on its port, stamped
    now, except `silent` pads (never a block) and `stale` pads (one block, `stale_s` ago)."""

    silent: set = set()
    stale: dict = {}
    bias: dict = {}  # a pad's resting reading per axis (counts), added to every block
    burst: int = 1  # blocks of each live pad per call, 10 ms apart (the pads outrun a 10 Hz loop)

    def __init__(self, path, profile, baud, index):
        self.path, self.sent_stale = path, set()
        self.index = index

    def read(self, wait_s):
        now = time.monotonic_ns()
        blocks = []
        for k, name in enumerate(HAND.wiring.ports[self.index]):  # first pulp, first tip, second pulp, second tip
            if name in self.silent or name in self.sent_stale:
                continue
            stamps = [now - 10_000_000 * j for j in reversed(range(self.burst))]
            if name in self.stale:
                self.sent_stale.add(name)
                stamps = [now - int(self.stale[name] * 1e9)]
            n = dict(zip(HAND.sensor_names, [c for _, c in HAND.sensor_taxels]))[name]
            rest = np.asarray(self.bias.get(name, (0, 0, 0)), np.int16)
            blocks += [tacdex_core.StampedBlock("tip" if k % 2 else "pulp", k // 2, np.full((n, 3), j + 1, np.int16) + rest, t)
                       for j, t in enumerate(stamps)]
        return blocks

    def events(self):
        return []

    def close(self):
        pass


def fake_pads(monkeypatch, silent=(), stale=None, bias=None):
    monkeypatch.setattr(FakePortReader, "silent", set(silent))
    monkeypatch.setattr(FakePortReader, "stale", dict(stale or {}))
    monkeypatch.setattr(FakePortReader, "bias", dict(bias or {}))
    return PaxiniTactileConfig(ports=("/dev/fake0", "/dev/fake1"), start_timeout_s=0.3)


def test_a_pad_that_never_answers_is_named_at_start(monkeypatch):
    config = fake_pads(monkeypatch, silent={"index_tip"})
    with pytest.raises(DeviceUnavailable, match=r"PaXini pad 'index_tip' on /dev/fake0 sent nothing"):
        PaxiniTactile(config, HAND, reader=FakePortReader)


def test_one_stale_pad_stops_the_read_by_name(monkeypatch):
    config = fake_pads(monkeypatch, stale={"ring_pulp": 5.0})  # its one block is 5 s old; the other pads are live
    tactile = PaxiniTactile(config, HAND, reader=FakePortReader)
    with pytest.raises(DeviceUnavailable, match=r"PaXini pad 'ring_pulp' on /dev/fake1: .*5\.\d+ s old"):
        tactile.read()
    tactile.close()


def test_a_frames_stamp_is_its_oldest_pads(monkeypatch):
    config = dataclasses.replace(fake_pads(monkeypatch, stale={"thumb_tip": 0.2}), stale_s=1.0)
    tactile = PaxiniTactile(config, HAND, reader=FakePortReader)
    frame = tactile.read()
    assert frame.t_ns == frame.sensor_t_ns.min() < frame.sensor_t_ns.max() - 100_000_000
    tactile.close()


def test_every_pad_block_reaches_the_log_with_its_own_stamp(monkeypatch, tmp_path):
    from tacdex.io import read_messages
    from tacdex.rig import SimRig
    from tacdex.rig.commands import RigAction, send_action
    from tacdex.rig.configs import SimRigConfig
    from tacdex.rig.recording import EpisodeLog
    from tacdex.rig.states import RigObservation

    config = fake_pads(monkeypatch)
    monkeypatch.setattr(FakePortReader, "burst", 3)  # three blocks a pad between two steps
    tactile = PaxiniTactile(config, HAND, reader=FakePortReader)
    with SimRig(SimRigConfig(image=False), camera=False, tactile=False) as rig:
        log = EpisodeLog(tmp_path / "touch.mcap", rig, {"source": "test"})
        for _ in range(2):
            frame = tactile.read()
            assert len(frame.blocks) == 3 * len(HAND.sensor_names)  # the policy still sees one frame
            obs = RigObservation(hand=rig.hand.read(), arm=rig.arm.read(), tactile=frame)
            a = RigAction(obs.arm.position, obs.arm.quaternion, obs.hand.position)
            log.write_step(obs, send_action(rig, a), a)
            time.sleep(0.05)
        log.finish(True)
    msgs = [(t, m) for _, _, t, m in read_messages(tmp_path / "touch.mcap", ["/tactile/thumb_pulp"])]
    assert len(msgs) == 6  # 3 a step, not 1
    reads = [t for _, _, t, _ in read_messages(tmp_path / "touch.mcap", ["/tactile_read"])]
    assert len(reads) == 2 and reads[1] >= max(t for t, _ in msgs)  # each step's read: after its blocks
    times = [t for t, _ in msgs]
    assert times == sorted(times) and len(set(times)) == 6
    tactile.close()


def test_a_log_of_every_block_loads_one_frame_a_step_for_training(tmp_path):
    """Three blocks a pad between two steps in the log, one frame a step out of it
    (`read_episode`, what training and the viewer read): each step's newest block, the one
    the policy saw."""
    from tacdex.io import read_episode, read_messages
    from tacdex.rig import SimRig
    from tacdex.rig.commands import RigAction, send_action
    from tacdex.rig.configs import SimRigConfig
    from tacdex.rig.recording import EpisodeLog
    from tacdex.rig.states import RigObservation, TactileBlock, TactileFrame

    sizes = [int(k) for k in HAND.taxels_per_sensor]
    with SimRig(SimRigConfig(image=False), camera=False, tactile=False) as rig:
        log = EpisodeLog(tmp_path / "b.mcap", rig, {"source": "test"})
        for step in range(4):
            now = rig.clock.now_ns()
            blocks = tuple(TactileBlock(s, now - 10_000_000 * (2 - j), np.full((n, 3), 10 * step + j, np.int16))
                           for j in range(3) for s, n in enumerate(sizes))
            frame = TactileFrame(now, np.concatenate([b.counts for b in blocks[-len(sizes):]]),
                                 np.full(len(sizes), now, np.int64), blocks)
            obs = RigObservation(hand=rig.hand.read(), arm=rig.arm.read(), tactile=frame)
            a = RigAction(obs.arm.position, obs.arm.quaternion, obs.hand.position)
            log.write_step(obs, send_action(rig, a), a)
            rig.clock.sleep_until(now + 100_000_000)
        log.finish(True)
    assert len(list(read_messages(tmp_path / "b.mcap", ["/tactile/thumb_tip"]))) == 12
    ep = read_episode(tmp_path / "b.mcap")
    assert len(ep) == 4 and ep.force_valid.all()
    assert [int(ep.forces[i].min()) for i in range(4)] == [2, 12, 22, 32]  # the newest of each step


def test_each_step_loads_the_touch_its_policy_read_not_a_block_that_came_after(tmp_path):
    """Issue 33, touch at full rate, aligned exactly: eight pads at 30 Hz, each on its own
    phase, and a 10 Hz loop that reads touch 4 ms before the joints (the rig's order). A
    block that arrives between the two reads is the nearest to the step's joints (and at or
    before them) but not in the frame the policy had; with the log's /tactile_read, every
    step loads exactly the frame the policy read."""
    from tacdex.io import read_episode, read_messages
    from tacdex.rig import SimRig
    from tacdex.rig.commands import RigAction, send_action
    from tacdex.rig.configs import SimRigConfig
    from tacdex.rig.recording import EpisodeLog
    from tacdex.rig.states import RigObservation, TactileBlock, TactileFrame

    ms, period = 1_000_000, 33_000_000
    sizes = [int(k) for k in HAND.taxels_per_sensor]
    with SimRig(SimRigConfig(image=False), camera=False, tactile=False) as rig:
        rig.clock.sleep_until(rig.clock.now_ns() + 500 * ms)
        start = rig.clock.now_ns()
        pad_blocks = [TactileBlock(s, start - 300 * ms + 4 * ms * s + m * period,
                                   np.full((n, 3), m, np.int16) + np.int16(100 * s))
                      for m in range(40) for s, n in enumerate(sizes)]
        log = EpisodeLog(tmp_path / "t.mcap", rig, {"source": "test"})
        frames, late, previous = [], 0, -1
        for _ in range(8):
            hand = rig.hand.read()
            read = hand.t_ns - 4 * ms
            blocks = tuple(sorted((b for b in pad_blocks if previous < b.t_ns <= read), key=lambda b: b.t_ns))
            newest = [max((b for b in pad_blocks if b.sensor == s and b.t_ns <= read), key=lambda b: b.t_ns)
                      for s in range(len(sizes))]
            late += sum(read < b.t_ns <= hand.t_ns for b in pad_blocks)
            frame = TactileFrame(min(b.t_ns for b in newest), np.concatenate([b.counts for b in newest]),
                                 np.array([b.t_ns for b in newest], np.int64), blocks, read_ns=read)
            frames.append(frame)
            obs = RigObservation(hand=hand, arm=rig.arm.read(), tactile=frame)
            a = RigAction(obs.arm.position, obs.arm.quaternion, obs.hand.position)
            log.write_step(obs, send_action(rig, a), a)
            previous = read
            rig.clock.sleep_until(hand.t_ns + 100 * ms)
        log.finish(True)
    assert late >= 4  # blocks that came in between the touch and the joints' reads
    reads = list(read_messages(tmp_path / "t.mcap", ["/tactile_read"]))
    assert len(reads) == 8 and reads[0][3]["names"] == list(HAND.sensor_names)
    assert 0 <= min(reads[0][3]["values"]) and max(reads[0][3]["values"]) < 33  # each pad's age at the read, ms
    ep = read_episode(tmp_path / "t.mcap")
    assert len(ep) == 8 and ep.force_valid.all()
    for i, frame in enumerate(frames):
        np.testing.assert_array_equal(ep.forces[i], frame.counts, err_msg=f"step {i}")


def test_a_tare_takes_each_pads_rest_off_every_reading_and_the_log_says_so(monkeypatch, tmp_path):
    """Issue 33, day one: a pad's resting bias (here thumb_tip's (5, -3, 12) counts) reaches
    neither the frame the policy sees nor the log's blocks; the log records what was taken off."""
    import json

    from tacdex.io import read_messages
    from tacdex.rig import SimRig
    from tacdex.rig.commands import RigAction, send_action
    from tacdex.rig.configs import SimRigConfig
    from tacdex.rig.recording import EpisodeLog
    from tacdex.rig.states import RigObservation

    config = fake_pads(monkeypatch, bias={"thumb_tip": (5, -3, 12), "ring_pulp": (0, 0, -7)})
    monkeypatch.setattr(FakePortReader, "burst", 3)  # readings 1, 2, 3 on every axis: their mean is 2
    tactile = PaxiniTactile(config, HAND, reader=FakePortReader)
    tare = tactile.tare(6)
    thumb, ring = (tactile.taxel_slices[HAND.sensor_names.index(n)] for n in ("thumb_tip", "ring_pulp"))
    assert tare.offset[thumb].tolist() == [[7, -1, 14]] * 15 and tare.offset[ring].tolist() == [[2, 2, -5]] * 15
    frame = tactile.read()
    assert np.abs(frame.counts).max() <= 1  # what is left: each block's own -1..1 around the mean
    assert all(np.abs(b.counts).max() <= 1 for b in frame.blocks)  # the log's full-rate blocks too
    with SimRig(SimRigConfig(image=False), camera=False, tactile=False) as rig:
        rig.tactile = tactile  # the PaXini pads on the simulated hand and arm
        log = EpisodeLog(tmp_path / "tared.mcap", rig, {"source": "test"})
        obs = RigObservation(hand=rig.hand.read(), arm=rig.arm.read(), tactile=tactile.read())
        a = RigAction(obs.arm.position, obs.arm.quaternion, obs.hand.position)
        log.write_step(obs, send_action(rig, a), a)
        log.finish(True)
    logged = [m for _, _, _, m in read_messages(tmp_path / "tared.mcap", ["/tactile/thumb_tip"])]
    assert logged and all(np.abs(np.asarray(m["counts"], float)).max() <= 1 for m in logged)
    from tacdex.io import read_episode

    meta = json.loads(read_episode(tmp_path / "tared.mcap").metadata["episode"]["tactile_tare"])
    assert meta["frames"] == 6 and meta["offset"]["thumb_tip"][0] == [7, -1, 14]
    tactile.close()


def test_a_tare_is_refused_while_a_pad_is_pressed(monkeypatch):
    from tacdex.rig.errors import TareRefused

    config = fake_pads(monkeypatch, bias={"index_pulp": (0, 0, 59)})  # 60 counts = 6 N: a finger on it
    tactile = PaxiniTactile(config, HAND, reader=FakePortReader)
    with pytest.raises(TareRefused, match=r"tare refused: pad 'index_pulp' reads 6\.0 N \(above 2 N\)") as e:
        tactile.tare(5)
    assert "\n" not in str(e.value) and tactile.tared is None
    assert tactile.read().counts.max() == 60  # nothing subtracted
    tactile.close()


def test_the_cameras_intrinsics_are_in_the_episode_metadata(tmp_path, monkeypatch):
    import json

    from tacdex.io import read_episode
    from tacdex.rig import SimRig
    from tacdex.rig.commands import RigAction, send_action
    from tacdex.rig.configs import SimRigConfig
    from tacdex.rig.recording import EpisodeLog
    from tacdex.rig.states import CameraIntrinsics

    with SimRig(SimRigConfig()) as rig:
        monkeypatch.setattr(rig.camera, "intrinsics", CameraIntrinsics(96, 96, 80.0, 80.0, 48.0, 48.0), raising=False)
        log = EpisodeLog(tmp_path / "k.mcap", rig, {"source": "test"})
        obs = rig.read()
        a = RigAction(obs.arm.position, obs.arm.quaternion, obs.hand.position)
        log.write_step(obs, send_action(rig, a), a)
        log.finish(True)
    meta = json.loads(read_episode(tmp_path / "k.mcap").metadata["episode"]["camera_intrinsics"])
    assert meta["fx"] == 80.0 and meta["width"] == 96
