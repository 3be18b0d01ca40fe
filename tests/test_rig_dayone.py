"""What a lab needs on day one (issue 33): a dry run that reads every device and sends
nothing (on SimRig, on the Dynamixel emulator, on the UR fake); deploy with the hand alone;
the policy's control rate checked against --hz; the PaXini tare."""
from __future__ import annotations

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
