"""SimRig: the rig interface on the MuJoCo hand, and the promise that code written against a
Rig cannot tell the simulator from the robot: one control step runs on SimRig and on a rig
of real adapters (the Dynamixel emulator, the PaXini emulator, SDK fakes) and sees the same
types, shapes, units and clipping."""
from __future__ import annotations

import time
from dataclasses import fields

import numpy as np
import pytest

import tacdex
from tacdex.rig import (DeviceUnavailable, HandCommand, MonotonicClock, Rig, RigObservation, SimRig,
                        load_rig_description, open_rig, parse_rig_description)
from tacdex.rig.arm import UrRtdeArm
from tacdex.rig.camera import RealSenseCamera
from tacdex.rig.configs import (DynamixelHandConfig, PaxiniTactileConfig, RealSenseCameraConfig, SimRigConfig,
                                UrRtdeArmConfig)
from tacdex.rig.dynamixel.emulator import DynamixelBusEmulator
from tacdex.rig.dynamixel.leap import DynamixelHand
from tacdex.rig.dynamixel.protocol import XSeries as X
from tacdex.rig.fakes.realsense import FakeRealSense
from tacdex.rig.fakes.ur_rtde import FakeUrController
from tacdex.rig.tactile import PaxiniTactile
from test_driver_pty import start_emulator, wait_link

# The emulated Dynamixel hands in this file get 1 s to answer (not the rig default): a
# loaded CI machine can delay the emulator's thread past 250 ms, and these tests are not
# about timeouts.

HAND = tacdex.load_hand()
EXAMPLES = tacdex.ASSETS.parent / "rig" / "examples"


@pytest.fixture(scope="module")
def sim_rig():
    with SimRig() as rig:
        yield rig


def control_step(rig: Rig) -> dict:
    """What a teleop or deploy loop does once, written against the interface only."""
    t0 = rig.clock.now_ns()
    obs = rig.read()
    target = obs.hand.position + 0.1
    target[0] = 50.0  # far past the limit: clipped the same way everywhere
    sent = rig.hand.command(target)
    arm = rig.arm.read()
    rig.arm.command(arm.position + [0.0, 0.0, 0.01], arm.quaternion)
    rig.clock.sleep_until(t0 + 100_000_000)
    after = rig.read()
    return {"obs": obs, "sent": sent, "after": after, "t0": t0, "t1": rig.clock.now_ns()}


def describe(value):
    """The shape of a result: types, array shapes and dtypes, never values."""
    if isinstance(value, np.ndarray):
        return ("array", value.shape, str(value.dtype))
    if hasattr(value, "__dataclass_fields__"):
        return (type(value).__name__, {f.name: describe(getattr(value, f.name)) for f in fields(value)})
    if isinstance(value, dict):
        return {k: describe(v) for k, v in value.items()}
    return type(value).__name__


def check_step(step: dict, rig: Rig) -> None:
    obs, sent, after = step["obs"], step["sent"], step["after"]
    assert isinstance(obs, RigObservation) and isinstance(sent, HandCommand)
    assert sent.position[0] == HAND.joint_limits[0][1]
    assert step["t0"] <= obs.t_ns <= obs.hand.t_ns <= sent.t_ns <= after.t_ns <= step["t1"]
    assert step["t1"] - step["t0"] >= 100_000_000
    assert obs.tactile.counts.shape == (HAND.num_taxels, 3)


@pytest.fixture
def real_rig(tmp_path):
    links = [tmp_path / "pax0", tmp_path / "pax1"]
    ems = [start_emulator(link, 2000, 200, seed=i) for i, link in enumerate(links)]
    for link in links:
        wait_link(link)
    ur, rs = FakeUrController(), FakeRealSense()
    with DynamixelBusEmulator() as bus:
        clock = MonotonicClock()
        rig = Rig(DynamixelHand(DynamixelHandConfig(port=bus.path, timeout_ms=1000.0), HAND, clock), clock,
                  arm=UrRtdeArm(UrRtdeArmConfig(port=ur.host), clock, control_sdk=ur.control, receive_sdk=ur.receive),
                  camera=RealSenseCamera(RealSenseCameraConfig(width=96, height=96), clock, sdk=rs),
                  tactile=PaxiniTactile(PaxiniTactileConfig(ports=tuple(map(str, links)), wait_s=0.02), HAND, clock))
        yield rig
        rig.close()
    for e in ems:
        e.kill()
        e.wait()


def test_the_same_code_on_sim_and_real(sim_rig, real_rig):
    sim_step, real_step = control_step(sim_rig), control_step(real_rig)
    check_step(sim_step, sim_rig)
    check_step(real_step, real_rig)
    sim_shape, real_shape = describe(sim_step), describe(real_step)
    # the real camera has its own clock's stamp; everything else must be identical
    real_shape["obs"][1]["camera"][1]["device_t_ns"] = real_shape["after"][1]["camera"][1]["device_t_ns"] = "NoneType"
    assert sim_shape == real_shape
    assert sim_rig.hand.joint_names == real_rig.hand.joint_names == list(HAND.joint_names)
    assert sim_rig.tactile.sensor_names == real_rig.tactile.sensor_names


def test_sim_time_is_the_physics_and_never_goes_back(sim_rig):
    clock = sim_rig.clock
    t0 = clock.now_ns()
    assert abs(t0 - time.monotonic_ns()) < 3600e9  # stamps look like the host's monotonic ns
    steps = sim_rig.sim.data.time
    clock.sleep_until(t0 + 50_000_000)
    assert sim_rig.sim.data.time - steps == pytest.approx(0.05)
    assert clock.now_ns() - t0 == 50_000_000
    clock.sleep_until(t0)  # the past: no steps
    assert clock.now_ns() - t0 == 50_000_000
    before = clock.now_ns()
    sim_rig.begin_episode(1)
    assert clock.now_ns() >= before


def test_sim_hand_servos_and_reports_current(sim_rig):
    sim_rig.begin_episode(0)
    target = np.asarray(HAND.joint_limits)[:, 0] * 0 + 0.4
    sim_rig.hand.command(target)
    sim_rig.clock.sleep_until(sim_rig.clock.now_ns() + 500_000_000)
    s = sim_rig.hand.read()
    assert np.abs(s.position - target).max() < 0.1
    assert s.current_ma.shape == (16,) and np.isfinite(s.current_ma).all()
    limit_ma = DynamixelHandConfig(port="").current_limit_ma
    assert np.abs(s.current_ma).max() <= limit_ma + 1e-6  # saturates where the real servo's current does


def test_sim_arm_moves_the_wrist(sim_rig):
    a = sim_rig.arm.read()
    sim_rig.arm.command(a.position + [0.02, 0.0, 0.0], a.quaternion)
    sim_rig.clock.sleep_until(sim_rig.clock.now_ns() + 300_000_000)
    b = sim_rig.arm.read()
    assert b.position[0] - a.position[0] == pytest.approx(0.02, abs=3e-3)
    assert b.t_ns > a.t_ns


def test_sim_task_scene_is_reset_by_seed():
    with SimRig(SimRigConfig(task="sort", seed=2, image=False), tactile=False) as rig:
        assert rig.camera is None and rig.tactile is None
        first = rig.read().hand.position
        rig.hand.command(first + 0.3)
        rig.clock.sleep_until(rig.clock.now_ns() + 200_000_000)
        rig.begin_episode(2)
        np.testing.assert_array_equal(rig.read().hand.position, first)
        assert rig.env is not None and rig.env.init  # the task sampled its scene


def test_open_rig_from_descriptions(tmp_path):
    with open_rig(EXAMPLES / "sim.toml") as rig:
        assert isinstance(rig, SimRig) and rig.description.name == "leap_paxini_sim"
    with DynamixelBusEmulator() as bus:
        rig_toml = tmp_path / "rig.toml"
        rig_toml.write_text(f'[hand]\nadapter = "dynamixel"\nport = "{bus.path}"\ntimeout_ms = 1000\n')
        with open_rig(rig_toml) as rig:
            assert type(rig) is Rig and rig.arm is None and rig.camera is None and rig.tactile is None
            assert rig.read().hand.position.shape == (16,)
            assert isinstance(rig.clock, MonotonicClock)


def test_a_component_that_fails_to_open_closes_the_others(tmp_path):
    with DynamixelBusEmulator() as bus:
        d = parse_rig_description(f'[hand]\nadapter = "dynamixel"\nport = "{bus.path}"\ntimeout_ms = 1000\n'
                                  f'[tactile]\nadapter = "paxini"\nports = ["{tmp_path}/a", "{tmp_path}/b"]\n')
        with pytest.raises(DeviceUnavailable, match="tactile: cannot open PaXini port"):
            open_rig(d)
        bus.settle()
        # the hand was closed as every close leaves it (docs/rig.md's safe stop): holding where it was found
        assert all(bus.servo(i).torque_enabled for i in range(16))
        assert {bus.servo(i).get(X.GOAL_POSITION) for i in range(16)} == {2048}
        assert bus.snapshot()["sync_write"] > 0  # it had been set up before the tactile failed


def test_the_jaka_arm_has_a_place_and_says_so():
    with DynamixelBusEmulator() as bus:
        d = parse_rig_description(f'[hand]\nadapter = "dynamixel"\nport = "{bus.path}"\ntimeout_ms = 1000\n'
                                  '[arm]\nadapter = "jaka"\nport = "10.5.5.100"\n')
        with pytest.raises(DeviceUnavailable, match="'jaka' .*not implemented yet: see docs/rig.md"):
            open_rig(d)


def test_every_component_shares_the_rig_clock(sim_rig):
    with DynamixelBusEmulator() as bus:
        hand = DynamixelHand(DynamixelHandConfig(port=bus.path, timeout_ms=1000.0), HAND)  # on MONOTONIC
        with pytest.raises(ValueError, match="share one clock"):
            Rig(hand, sim_rig.clock)
        hand.close()


def test_the_sim_example_matches_the_real_example():
    real, sim = load_rig_description(EXAMPLES / "leap_paxini.toml"), load_rig_description(EXAMPLES / "sim.toml")
    assert list(real.components()) == list(sim.components())
    assert real.hand_description == sim.hand_description
