"""What a lab needs on day one (issue 33): a dry run that reads every device and sends
nothing (on SimRig, on the Dynamixel emulator, on the UR fake); deploy with the hand alone;
the policy's control rate checked against --hz; the PaXini tare."""
from __future__ import annotations

import dataclasses
import json
import types

import numpy as np
import pytest

import tacdex
from tacdex.io import read_episode
from test_rig_deploy import TASK, HoldPolicy, actions

HAND = tacdex.load_hand()


class SeeingPolicy(HoldPolicy):
    """Reads the camera and the touch (so the rig must have both), and asks the joints to
    move 0.2 rad from where they were first seen; keeps the keys of what it was shown."""

    use_image = True
    featurizer = object()

    def reset(self, seed=None):
        super().reset(seed)
        self.seen = []

    def act(self, obs):
        self.seen.append({k: np.asarray(v).shape for k, v in obs.items()})
        a = super().act(obs)
        a[7:] += 0.2
        return a


def deploy_cli(tmp_path, *flags) -> int:
    from tacdex import cli

    return cli.main(["deploy", "--policy", "unused", "--rig", "sim", "--task", TASK, "--max-steps", "6",
                     "--workspace=-0.3,-0.3,0.05,0.3,0.3,0.4", "--policy-deadline", "5", "--read-deadline", "3",
                     "--max-age", "1", "--no-keys", "--success-hold", "0", "--out", str(tmp_path / "r.mcap"), *flags])


# ---- a dry run -----------------------------------------------------------------------------
def test_a_dry_run_deploy_reads_everything_and_commands_nothing(tmp_path, monkeypatch, capsys):
    from tacdex.policy import Policy
    from tacdex.rig.sim import SimArm, SimHand

    sent = []
    monkeypatch.setattr(SimHand, "_send", lambda self, q: sent.append(("hand", q)))
    monkeypatch.setattr(SimArm, "_send", lambda self, p, q: sent.append(("arm", p)))
    monkeypatch.setattr(SimArm, "stop", lambda self: sent.append(("arm stop",)))
    policy = SeeingPolicy()
    monkeypatch.setattr(Policy, "load", staticmethod(lambda *a, **k: policy))
    assert deploy_cli(tmp_path, "--dry-run") == 0
    assert sent == []  # no target, no stop, reached the simulated hand or arm
    assert {"image", "raw_force", "joints", "arm_pose"} <= set(policy.seen[-1])  # the policy saw every stream
    ep = read_episode(tmp_path / "r.mcap")
    assert len(ep) == 6 and ep.metadata["episode"]["dry_run"] == "true"
    assert all(im is not None for im in ep.images["diagonal"]) and ep.force_valid.all()
    would = actions(tmp_path / "r.mcap")[:, 7:]
    assert np.abs(would - ep.joints).max() > 0.1  # what it would have sent: the policy's move, limited
    out = capsys.readouterr()
    assert "dry run: nothing sent" in out.out and "hand targets" in out.err


def test_a_dry_run_writes_nothing_to_the_servos(tmp_path):
    """On the robot's hand: the servos are probed and read, never written (no torque-on)."""
    from tacdex.rig import open_rig
    from tacdex.rig.dynamixel.emulator import DynamixelBusEmulator
    from tacdex.rig.dynamixel.protocol import XSeries as X

    with DynamixelBusEmulator(range(16)) as bus:
        rig_toml = tmp_path / "hand_only.toml"
        rig_toml.write_text(f'hand_description = "leap_paxini"\n[hand]\nadapter = "dynamixel"\nport = "{bus.path}"\n'
                            "timeout_ms = 1000\n")
        with open_rig(rig_toml, dry_run=True) as rig:
            q = rig.read().hand.position
            assert rig.hand.command(q + 0.3).position == pytest.approx(np.clip(q + 0.3, rig.hand.lower, rig.hand.upper))
            assert rig.withheld.hand == 1
        bus.settle()
        stats = bus.snapshot()
        assert stats["sync_read"] >= 1 and stats.get("write", 0) == stats.get("sync_write", 0) == 0
        assert not any(bus.servo(i).torque_enabled for i in range(16))
        assert all(bus.servo(i).get(X.GOAL_POSITION) == 2048 for i in range(16))


def test_a_dry_run_opens_the_ur_arm_without_its_control_interface():
    from tacdex.rig.arm import UrRtdeArm
    from tacdex.rig.configs import UrRtdeArmConfig
    from tacdex.rig.dryrun import dry_run
    from tacdex.rig.fakes.ur_rtde import FakeUrController

    ur = FakeUrController()
    arm = UrRtdeArm(UrRtdeArmConfig(port=ur.host), control_sdk=ur.control, receive_sdk=ur.receive, read_only=True)
    assert arm.read().position == pytest.approx([0.4, 0.0, 0.3])
    arm.stop()
    arm.close()
    assert [c[0] for c in ur.calls] == ["RTDEReceiveInterface", "receive.disconnect"]  # no control script uploaded


# ---- hand-only deploy ----------------------------------------------------------------------
WRIST = (0.15, 0.0, 0.2, 0.0, 1.0, 0.0, 0.0)  # a fixed pose to show the policy


class WristWatcher(HoldPolicy):
    """Asks the wrist to go far away (which no arm may send) and keeps the wrist it is shown."""

    def reset(self, seed=None):
        super().reset(seed)
        self.wrists = []

    def act(self, obs):
        self.wrists.append(np.asarray(obs["arm_pose"]).copy())
        a = super().act(obs)
        a[:3] += 1.0
        return a


def test_a_rig_without_an_arm_deploys_the_hand_alone(tmp_path, capsys):
    from tacdex.rig import SimRig
    from tacdex.rig.configs import SimRigConfig
    from tacdex.rig.deploy import RigMismatch, deploy
    from test_rig_deploy import config

    with SimRig(SimRigConfig(task=TASK), arm=False) as rig:
        with pytest.raises(RigMismatch, match="no arm and the policy reads the wrist pose: give .*--wrist-pose"):
            deploy(rig, WristWatcher(), tmp_path / "x.mcap", config())
        policy = WristWatcher()
        cfg = config(steps=5)
        r = deploy(rig, policy, tmp_path / "hand.mcap", dataclasses.replace(cfg, verbose=True, wrist_pose=WRIST))
    assert (r.steps, r.cause, r.safety_stop) == (5, "step limit", False)
    assert np.allclose(policy.wrists, WRIST)  # the fixed pose, every step (the warm-up's too)
    err = capsys.readouterr().err
    assert err.count("the rig has no arm: the wrist half of each action is not sent") == 1
    ep = read_episode(r.log)
    assert ep.metadata["episode"]["arm"].startswith("none")
    assert np.allclose(json.loads(ep.metadata["episode"]["wrist_pose"]), WRIST)
    assert r.clamps.workspace == r.clamps.wrist_speed == 0  # no wrist to limit: its half is ignored


def test_the_cli_deploys_with_no_arm(tmp_path, monkeypatch, capsys):
    from tacdex.policy import Policy

    policy = WristWatcher()
    monkeypatch.setattr(Policy, "load", staticmethod(lambda *a, **k: policy))
    assert deploy_cli(tmp_path, "--no-arm") == 2  # the policy reads the wrist: say which pose to show it
    assert "--wrist-pose" in capsys.readouterr().err
    assert deploy_cli(tmp_path, "--no-arm", "--wrist-pose", ",".join(map(str, WRIST))) == 0
    assert np.allclose(policy.wrists, WRIST)
    assert deploy_cli(tmp_path, "--no-arm", "--wrist-pose", "1,2,3") == 2
    assert "--wrist-pose must be 7 numbers" in capsys.readouterr().err


# ---- the policy's control rate -------------------------------------------------------------
class TenHzPolicy(HoldPolicy):
    cfg = types.SimpleNamespace(control_hz=10.0, use_proprio=True)  # as Policy.load gives it


def test_deploy_refuses_another_rate_than_the_policys(tmp_path, monkeypatch, capsys):
    from tacdex.policy import Policy

    monkeypatch.setattr(Policy, "load", staticmethod(lambda *a, **k: TenHzPolicy()))
    assert deploy_cli(tmp_path, "--hz", "5") == 5  # docs/rig.md's RATE_MISMATCH, before anything moved
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--hz 5 is not the policy's control rate, 10 Hz" in err[0] and "--force-hz" in err[0]
    assert not (tmp_path / "r.mcap").exists()
    assert deploy_cli(tmp_path, "--hz", "5", "--force-hz") == 0
    assert read_episode(tmp_path / "r.mcap").metadata["episode"]["control_hz"] == "5.0"
    assert deploy_cli(tmp_path, "--hz", "10.1") == 0  # within the 2 % tolerance
    assert deploy_cli(tmp_path) == 0  # no --hz: the policy's rate
    assert read_episode(tmp_path / "r.mcap").metadata["episode"]["control_hz"] == "10.0"


def test_the_data_control_rate_reaches_the_policy_config(tmp_path):
    """Training fills `control_hz` from the demonstrations: their logs' control_hz, else the
    spacing of their timeline (test_rig_deploy's trained policy checks the whole way)."""
    from tacdex.data.logs import episode_control_hz, open_data
    from tacdex.policy import method_config
    from tacdex.policy.train import resolve_control_hz
    from tacdex.rig import SimRig
    from tacdex.rig.collect import CollectConfig, collect
    from tacdex.rig.commands import SimExpertSource
    from tacdex.rig.configs import SimRigConfig
    from tacdex.rig.keys import AutoKeys

    with SimRig(SimRigConfig(task=TASK)) as rig:
        collect(rig, SimExpertSource(), AutoKeys(), tmp_path / "demos",
                CollectConfig(episodes=1, max_steps=4, verbose=False, hz=10.0))
    buffer = open_data(tmp_path / "demos", progress=False)
    assert buffer.control_hz == 10.0
    assert resolve_control_hz(method_config("dp"), buffer).control_hz == 10.0
    ep = read_episode(next((tmp_path / "demos").glob("*.mcap")))
    ep.metadata["episode"].pop("control_hz")
    assert episode_control_hz(ep) == pytest.approx(10.0, rel=1e-3)  # from the 100 ms steps


# ---- the PaXini tare -----------------------------------------------------------------------
class TouchPolicy(HoldPolicy):
    """Holds still and keeps every tactile frame it was shown."""

    featurizer = object()

    def reset(self, seed=None):
        super().reset(seed)
        self.touch = []

    def act(self, obs):
        self.touch.append(np.asarray(obs["raw_force"]).copy())
        return super().act(obs)


def taxels_of(sensor: str) -> slice:
    first, count = HAND.sensor_taxels[HAND.sensor_names.index(sensor)]
    return slice(first, first + count)


def resting_bias(monkeypatch, counts: tuple[int, int, int], sensor: str = "middle_tip") -> None:
    """The simulated pads read `counts` more on every taxel of `sensor`, as a PaXini pad's rest can."""
    from tacdex.rig.sim import SimTactile

    where = taxels_of(sensor)
    raw = SimTactile._read

    def biased(self):
        frame = raw(self)
        counts_ = frame.counts.astype(np.int32)
        counts_[where] += counts
        return dataclasses.replace(frame, counts=counts_.astype(np.int16))

    monkeypatch.setattr(SimTactile, "_read", biased)


def test_deploy_tare_keeps_a_pads_rest_from_the_policy_and_the_log(tmp_path, monkeypatch, capsys):
    from tacdex.policy import Policy

    resting_bias(monkeypatch, (0, 0, 15))  # 1.5 N of rest on the middle tip: under the 2 N refusal
    policy = TouchPolicy()
    monkeypatch.setattr(Policy, "load", staticmethod(lambda *a, **k: policy))
    assert deploy_cli(tmp_path, "--tare", "8", "--no-approach") == 0
    tip = taxels_of("middle_tip")
    seen = np.stack(policy.touch)
    assert np.abs(seen[:, tip, 2].mean()) < 3  # the policy saw the pad at rest, not 15 counts
    ep = read_episode(tmp_path / "r.mcap")
    tare = json.loads(ep.metadata["episode"]["tactile_tare"])
    assert tare["frames"] == 8 and np.mean(np.asarray(tare["offset"]["middle_tip"])[:, 2]) > 12
    assert np.abs(ep.forces[:, tip, 2].mean()) < 3  # the log's counts are tared too
    assert "tactile tare over 8 readings a pad" in capsys.readouterr().err


def test_deploy_tare_refuses_a_pressed_pad_and_sends_nothing(tmp_path, monkeypatch, capsys):
    from tacdex.policy import Policy
    from tacdex.rig.sim import SimArm, SimHand

    resting_bias(monkeypatch, (0, 0, 40))  # 4 N: a finger on the pad
    sent = []
    monkeypatch.setattr(SimHand, "_send", lambda self, q: sent.append(q))
    monkeypatch.setattr(SimArm, "_send", lambda self, p, q: sent.append(p))
    monkeypatch.setattr(Policy, "load", staticmethod(lambda *a, **k: TouchPolicy()))
    assert deploy_cli(tmp_path, "--tare", "4") == 2
    err = capsys.readouterr().err
    assert "tare refused: pad 'middle_tip' reads 4." in err.strip().splitlines()[-1] and "Traceback" not in err
    assert sent == [] and not (tmp_path / "r.mcap").exists()


def test_collect_tare_is_in_every_episodes_metadata(tmp_path, monkeypatch):
    from tacdex import cli

    resting_bias(monkeypatch, (0, 0, 12))
    assert cli.main(["collect", "--rig", "sim", "--task", TASK, "--episodes", "1", "--max-steps", "3", "--auto",
                     "--tare", "3", "--out", str(tmp_path / "demos")]) == 0
    ep = read_episode(tmp_path / "demos" / "episode_0000.mcap")
    tare = json.loads(ep.metadata["episode"]["tactile_tare"])
    assert tare["frames"] == 3 and np.mean(np.asarray(tare["offset"]["middle_tip"])[:, 2]) > 9
    assert np.abs(ep.forces[:, taxels_of("middle_tip"), 2].mean()) < 3
