"""The one safety layer between a command and the robot (`tacdex.rig.safety.MotionGuard`),
on SimRig through `deploy`: a bad action (NaN, inf, a wrong shape) stops the run before
any of it is sent; the wrist's turn is limited per tick as its position is; joint targets
may lead the *measured* joints by one tick's motion at most (a blocked finger's target does
not run away); the first target is reached by a slow approach move; and every stop cause
has its exit code, the one docs/rig.md's table gives (issue 33, findings 1 to 3)."""
from __future__ import annotations

import contextlib
import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

from tacdex.io import read_episode
from tacdex.rig import SimRig
from tacdex.rig.configs import SimRigConfig
from tacdex.rig.deploy import DeployConfig, deploy
from tacdex.geometry import quat_angle
from tacdex.rig.safety import WorkspaceBox, workspace_of_targets
from test_rig_deploy import CALM, TASK, HoldPolicy, actions

PERIOD = 0.1  # the tests' control period (10 Hz)


def config(steps=12, warmup_acts=2, **safety) -> DeployConfig:
    return DeployConfig(max_steps=steps, success_hold=0, verbose=False, warmup_acts=warmup_acts,
                        safety=dataclasses.replace(CALM, **safety))


@pytest.fixture(scope="module")
def rig():
    with SimRig(SimRigConfig(task=TASK)) as r:
        yield r


class SpySends:
    """Every hand and arm target that reached a device's `_send` (after `command()`'s checks)."""

    def __init__(self, rig, monkeypatch):
        self.hand, self.arm = [], []
        real_hand, real_arm = rig.hand._send, rig.arm._send

        def hand(q):
            self.hand.append(np.array(q))
            real_hand(q)

        def arm(p, q):
            self.arm.append((np.array(p), np.array(q)))
            real_arm(p, q)

        monkeypatch.setattr(rig.hand, "_send", hand)
        monkeypatch.setattr(rig.arm, "_send", arm)


def turn_z(quaternion, angle):
    """wxyz `quaternion` followed by a turn of `angle` about the base z axis."""
    w, x, y, z = quaternion
    c, s = np.cos(angle / 2), np.sin(angle / 2)
    return np.array([c * w - s * z, c * x - s * y, c * y + s * x, c * z + s * w])


# ---- finding 1: the wrist's orientation ----------------------------------------------------
def test_the_wrist_turn_is_limited_per_tick(rig, tmp_path):
    def half_turn(first):  # the wrist turned 180 degrees at once
        a = first.copy()
        a[3:7] = turn_z(first[3:7], np.pi)
        return a

    r = deploy(rig, HoldPolicy(target=half_turn), tmp_path / "turn.mcap",
               config(steps=8, max_wrist_turn_speed=1.0, approach=False))
    # from where the wrist was measured before the first step: the half turn was asked of that tick
    sent = np.vstack([read_episode(r.log).arm_pose[0, 3:7], actions(r.log)[:, 3:7]])
    turns = [quat_angle(a, b) for a, b in zip(sent[:-1], sent[1:])]
    assert max(turns) <= 1.0 * PERIOD + 1e-9  # 1 rad/s at 10 Hz
    assert turns[0] == pytest.approx(0.1, abs=1e-6)  # the first tick turned, by one tick's worth
    assert turns[-1] == pytest.approx(0.1, abs=1e-6)  # and it keeps turning the way it was asked
    assert r.clamps.wrist_turn == 8 and not r.safety_stop


# ---- finding 2: bad actions ---------------------------------------------------------------
@pytest.mark.parametrize("what", ["nan wrist", "inf joint", "short"])
def test_a_bad_action_is_a_safety_stop_with_nothing_of_it_sent(rig, tmp_path, monkeypatch, what):
    sends = SpySends(rig, monkeypatch)

    class Bad(HoldPolicy):
        def act(self, obs):
            a = super().act(obs)
            if self.step - 1 == 3:  # the fourth call of the episode (after the warm-up's resets)
                a[7:] += 0.05  # a recognisable hand target
                if what == "nan wrist":
                    a[1] = np.nan
                elif what == "inf joint":
                    a[7 + 2] = np.inf
                else:
                    a = a[:-1]
            return a

    r = deploy(rig, Bad(), tmp_path / "bad.mcap", config(warmup_acts=0))
    assert r.safety_stop and r.steps == 3 and r.exit_code == 1
    assert {"nan wrist": "non-finite", "inf joint": "non-finite", "short": "shape"}[what] in r.cause
    if what == "inf joint":
        assert f"joint '{rig.hand.joint_names[2]}'" in r.cause
    moved = [q for q in sends.hand if np.abs(q - sends.hand[0]).max() > 0.02]
    assert moved == []  # neither half of the bad action reached a device


def test_the_cli_exits_1_on_a_safety_stop(rig, tmp_path, monkeypatch, capsys):
    from tacdex import cli
    from tacdex.policy import Policy

    class NanPolicy(HoldPolicy):
        def act(self, obs):
            a = super().act(obs)
            if self.step > 3:
                a[0] = np.nan
            return a

    monkeypatch.setattr(Policy, "load", staticmethod(lambda *a, **k: NanPolicy()))
    code = cli.main(["deploy", "--policy", "unused", "--rig", "sim", "--task", TASK, "--max-steps", "10",
                     "--workspace=-0.3,-0.3,0.05,0.3,0.3,0.4", "--policy-deadline", "5", "--read-deadline", "3",
                     "--max-age", "1", "--no-keys", "--out", str(tmp_path / "r.mcap")])
    assert code == 1
    assert "non-finite" in capsys.readouterr().out


@pytest.mark.parametrize("command", ["collect", "teleop"])
def test_a_bad_action_from_collect_or_teleop_exits_1_with_nothing_of_it_sent(tmp_path, monkeypatch, capsys, command):
    """docs/rig.md's exit codes hold for every command that moves the robot, not deploy's alone."""
    from tacdex import cli
    from tacdex.rig import cli as rig_cli
    from tacdex.rig.commands import RigAction
    from tacdex.rig.sim import SimArm, SimHand
    from tacdex.rig.teleop import TeleopAction, loop

    sent = []
    real_hand, real_arm = SimHand._send, SimArm._send
    monkeypatch.setattr(SimHand, "_send", lambda self, q: (sent.append(np.array(q)), real_hand(self, q)))
    monkeypatch.setattr(SimArm, "_send", lambda self, p, q: (sent.append(np.array(p)), real_arm(self, p, q)))

    def action(obs, k):  # the wrist held; on the fourth step, a NaN in the wrist and a moved hand
        p, q, hand = np.array(obs.arm.position), np.array(obs.arm.quaternion), np.array(obs.hand.position)
        if k == 3:
            p[1], hand = np.nan, hand + 0.3
        return p, q, hand

    class NanSource:  # collect's
        def begin(self, rig, seed):
            self.k = 0

        def next(self, obs):
            self.k += 1
            return RigAction(*action(obs, self.k - 1))

    class NanTeleop:  # teleop's TeleopCommands
        retarget_s = 0.0

        def __init__(self, rig, *args):
            self.rig, self.k = rig, 0

        def __call__(self):
            self.k += 1
            return TeleopAction(*action(self.rig.read(), self.k - 1), self.rig.clock.now_ns())

        def close(self):
            pass

    if command == "collect":
        monkeypatch.setattr(rig_cli, "command_source", lambda spec: NanSource())
        argv = ["collect", "--rig", "sim", "--task", TASK, "--episodes", "1", "--auto", "--max-steps", "8",
                "--workspace=-0.3,-0.3,0.05,0.3,0.3,0.4", "--out", str(tmp_path / "demos")]
    else:
        monkeypatch.setattr(loop, "TeleopCommands", NanTeleop)
        monkeypatch.setattr("tacdex.rig.teleop.cli._keypoint_source", lambda args, rig: contextlib.nullcontext())
        monkeypatch.setattr("tacdex.rig.teleop.retarget.LeapRetargeter", lambda *a, **k: None)
        argv = ["teleop", "--rig", "sim", "--keypoints", "synthetic", "--steps", "8", "--rate", "10"]
    assert cli.main(argv) == 1
    assert "non-finite" in capsys.readouterr().err
    assert not any(np.isnan(v).any() for v in sent)
    hands = [v for v in sent if v.shape == (16,)]
    assert len(hands) >= 3  # the three good steps were sent
    assert np.abs(np.diff(hands, axis=0)).max() < 0.05  # the moved hand of the bad action was not sent either


# ---- finding 3: speed limits against the measured joints ----------------------------------
def test_a_blocked_fingers_target_does_not_run_ahead(rig, tmp_path, monkeypatch):
    real_read = rig.hand.read
    stuck = {}

    def blocked():  # joint 5 is held by an obstacle at where it started
        s = real_read()
        stuck.setdefault("q", float(s.position[5]))
        s.position[5] = stuck["q"]
        return s

    monkeypatch.setattr(rig.hand, "read", blocked)

    def close(first):  # the policy keeps asking joint 5 to close by 1.2 rad
        a = first.copy()
        a[7 + 5] += 1.2
        return a

    r = deploy(rig, HoldPolicy(target=close), tmp_path / "blocked.mcap",
               config(steps=10, max_joint_speed=2.0, approach=False))
    sent = actions(r.log)[:, 7 + 5]
    lead = sent - stuck["q"]
    assert lead.max() <= 2.0 * PERIOD + 1e-9  # one tick at 2 rad/s ahead of the finger, never more
    assert r.clamps.joint_lead > 0 and not r.safety_stop


def test_joint_targets_are_clipped_to_the_limits_from_the_measured_pose(rig, tmp_path):
    upper = rig.hand.upper

    def far(first):
        return np.concatenate([first[:7], upper + 2.0])

    r = deploy(rig, HoldPolicy(target=far), tmp_path / "far.mcap", config(steps=6, approach=False))
    assert (actions(r.log)[:, 7:] <= upper + 1e-12).all() and r.clamps.joint_limit > 0


# ---- the approach move ---------------------------------------------------------------------
def test_the_first_target_is_approached_slowly(rig, tmp_path, monkeypatch):
    sends = SpySends(rig, monkeypatch)
    start = {}

    def far(first):  # 0.6 rad on every joint (inside the limits), 8 cm and a quarter turn of the wrist
        if "pose" not in start:  # from where the robot was at the start
            start["pose"] = first.copy()
        base = start["pose"]
        a = base.copy()
        a[7:] = np.clip(base[7:] + 0.6, rig.hand.lower, rig.hand.upper)
        a[0] += 0.08
        a[3:7] = turn_z(base[3:7], np.pi / 2)
        return a

    r = deploy(rig, HoldPolicy(target=far), tmp_path / "approach.mcap",
               config(steps=3, approach_joint_speed=1.0, approach_wrist_speed=0.1, approach_turn_speed=0.5))
    n = r.approach_steps
    assert n >= 16  # 0.6 rad at 1 rad/s, 8 cm at 0.1 m/s, 90 degrees at 0.5 rad/s (32 steps)
    hand = np.array(sends.hand[:n])
    assert np.abs(np.diff(np.vstack([start["pose"][7:], hand]), axis=0)).max() <= 1.0 * PERIOD + 1e-9
    wrist = np.array([p for p, _ in sends.arm[:n]])
    assert np.linalg.norm(np.diff(wrist, axis=0), axis=1).max() <= 0.1 * PERIOD + 1e-9
    turns = [quat_angle(a, b) for (_, a), (_, b) in zip(sends.arm[:n - 1], sends.arm[1:n])]
    assert max(turns) <= 0.5 * PERIOD + 1e-9
    np.testing.assert_allclose(actions(r.log)[0], far(None), atol=1e-6)  # step 0 sends the target itself
    assert r.steps == 3 and not r.safety_stop


# ---- exit codes ----------------------------------------------------------------------------
def test_every_stop_cause_has_the_exit_code_the_docs_give():
    from tacdex.rig.exits import ExitCode

    doc = (Path(__file__).parents[1] / "docs" / "rig.md").read_text()
    table = doc.split("### Exit codes", 1)[1].split("\n#", 1)[0]
    rows = {int(m.group(1)): m.group(2) for m in re.finditer(r"^\| (\d+) \| `(\w+)` \|", table, re.M)}
    assert rows == {int(c): c.name for c in ExitCode}
    assert ExitCode.SAFETY_STOP == 1 and ExitCode.USAGE == 2


# ---- finding 9: teleop and collect --source replay: on the robot ---------------------------
class ScriptedTeleop:
    """A stand-in for `TeleopCommands`: `targets(step, start_action)` gives each action;
    `stall_at` makes one call take `stall_s` of the rig's time (a slow retargeting)."""

    def __init__(self, rig, targets, stall_at=None, stall_s=0.0):
        self.rig, self.targets, self.stall_at, self.stall_s = rig, targets, stall_at, stall_s
        self.retarget_s, self.calls, self.start = 0.0, 0, None

    def __call__(self):
        from tacdex.rig.teleop import TeleopAction

        if self.start is None:
            obs = self.rig.read()
            self.start = np.concatenate([obs.arm.pose7, obs.hand.position])
        if self.calls == self.stall_at:
            self.rig.clock.sleep_until(self.rig.clock.now_ns() + int(self.stall_s * 1e9))
        a = self.targets(self.calls, self.start.copy())
        self.calls += 1
        return TeleopAction(a[:3], a[3:7], a[7:], self.rig.clock.now_ns())


def send_times(rig, monkeypatch):
    times = []
    real = rig.hand._send

    def spy(q):
        times.append(rig.clock.now_ns())
        real(q)

    monkeypatch.setattr(rig.hand, "_send", spy)
    return times


def test_teleop_does_not_burst_to_catch_up_after_a_stall(rig, monkeypatch):
    from tacdex.rig.teleop import run_teleop

    rig.begin_episode(0)
    times = send_times(rig, monkeypatch)
    run = run_teleop(rig, ScriptedTeleop(rig, lambda k, a: a, stall_at=3, stall_s=0.5), rate_hz=10, max_steps=10)
    gaps = np.diff(times) / 1e9
    assert gaps.min() >= 0.1 - 1e-3  # every command a period after the last, the stall's included
    assert run.overruns == 1


def test_teleop_targets_are_limited_boxed_and_approached(rig, monkeypatch):
    from tacdex.rig.teleop import run_teleop

    rig.begin_episode(0)
    start = rig.read().hand.position
    sends = SpySends(rig, monkeypatch)

    def wild(k, a):  # 0.5 rad from the start on every joint, then the wrist flung 0.6 m away
        a[7:] = np.clip(a[7:] + 0.5, rig.hand.lower, rig.hand.upper)
        if k >= 2:
            a[0] += 0.6
        return a

    run = run_teleop(rig, ScriptedTeleop(rig, wild), rate_hz=10, max_steps=12,
                     safety=dataclasses.replace(CALM, workspace=None))
    hand = np.vstack([start, sends.hand])
    assert np.abs(np.diff(hand, axis=0)).max() <= 4.0 * PERIOD + 1e-9  # the joint speed limit
    assert np.abs(np.diff(hand[:5], axis=0)).max() <= 1.0 * PERIOD + 1e-9  # the approach: 0.5 rad at 1 rad/s
    wrist = np.array([p for p, _ in sends.arm])
    assert np.linalg.norm(np.diff(wrist, axis=0), axis=1).max() <= 0.25 * PERIOD + 1e-9
    assert np.abs(wrist - wrist[0]).max() <= 0.2 + 1e-9  # teleop's box: 0.2 m around where the wrist started
    assert run.clamps.workspace > 0 and run.approach_steps >= 4


def test_collect_replay_is_limited_boxed_and_approached(rig, tmp_path, monkeypatch):
    from tacdex.rig.collect import CollectConfig, collect
    from tacdex.rig.commands import LogActionSource, RigAction
    from tacdex.rig.keys import AutoKeys

    class Hold:  # a short recording to replay
        def begin(self, rig, seed):
            self.k = 0

        def next(self, obs):
            self.k += 1
            return None if self.k > 8 else RigAction(obs.arm.position, obs.arm.quaternion, obs.hand.position)

    quiet = CollectConfig(episodes=1, verbose=False)
    collect(rig, Hold(), AutoKeys(), tmp_path / "rec", quiet)
    source = LogActionSource(tmp_path / "rec" / "episode_0000.mcap")
    source.actions[:, 7:] = np.clip(source.actions[:, 7:] + 0.5, rig.hand.lower, rig.hand.upper)  # a far start
    source.actions[4:, 0] += 0.5  # a jump of the wrist, out of the recording's range
    rig.begin_episode(0)  # the scene collect's episode starts from
    start = rig.read().hand.position
    sends = SpySends(rig, monkeypatch)
    x0 = float(source.actions[0, 0])
    box = WorkspaceBox((x0 - 0.3, -0.3, 0.05), (x0 + 0.06, 0.3, 0.4))
    r = collect(rig, source, AutoKeys(), tmp_path / "replayed",
                dataclasses.replace(quiet, safety=dataclasses.replace(CALM, workspace=box)))
    hand = np.vstack([start, sends.hand])
    assert np.abs(np.diff(hand[:5], axis=0)).max() <= 1.0 * PERIOD + 1e-9  # approached slowly
    wrist = np.array([p for p, _ in sends.arm])
    assert np.linalg.norm(np.diff(wrist, axis=0), axis=1).max() <= 0.25 * PERIOD + 1e-9
    assert wrist[:, 0].max() == pytest.approx(x0 + 0.06)  # clipped to the box
    assert workspace_of_targets(source.wrist_targets(), 0.03).hi[0] == pytest.approx(x0 + 0.5 + 0.03)  # by default: the log's range + 3 cm
    assert r[0].steps == 8  # the approach is not recorded: the episode is the replay


# ---- finding 4: camera frames as the policy was trained -----------------------------------
def test_camera_frames_are_fitted_to_the_policys_image_size(tmp_path):
    from types import SimpleNamespace

    from tacdex.rig.configs import SimCameraConfig

    seen = []

    class Sighted(HoldPolicy):
        use_image = True
        cfg = SimpleNamespace(vision=SimpleNamespace(image_size=(96, 96), crop_size=(84, 84)))

        def act(self, obs):
            seen.append(obs["image"].shape)
            return super().act(obs)

    with SimRig(SimRigConfig(task=TASK), camera=SimCameraConfig(width=128, height=96)) as wide:  # a 4:3 camera
        assert wide.read().camera.color.shape == (96, 128, 3)
        with pytest.warns(UserWarning, match=r"128x96 .*aspect 1\.33.* policy's 96x96 .*aspect 1\.00"):
            r = deploy(wide, Sighted(), tmp_path / "cam.mcap", config(steps=3))
    assert set(seen) == {(96, 96, 3)} and r.steps == 3


def test_fitting_a_frame_crops_the_centre_then_resizes():
    from tacdex.rig.frames import FrameFit

    frame = np.zeros((480, 640, 3), np.uint8)
    frame[:, 80:560] = 200  # the centre 480 x 480 square bright, the sides dark
    with pytest.warns(UserWarning, match="aspect"):
        out = FrameFit((96, 96)).apply(frame)
    assert out.shape == (96, 96, 3) and out.dtype == np.uint8 and (out == 200).all()
    assert FrameFit((48, 64)).apply(frame).shape == (48, 64, 3)  # the same aspect: resized only, no warning


def test_a_trained_policy_records_its_data_image_size():
    from tacdex.data.synthetic import synthetic_buffer
    from tacdex.policy import method_config
    from tacdex.policy.train import resolve_image_size

    cfg = method_config("dp", [])
    assert tuple(resolve_image_size(cfg, synthetic_buffer(n=1, length=4, image_size=(90, 120))).vision.image_size) == (90, 120)


# ---- finding 11: a machine that cannot keep the rate is refused at start --------------------
def test_a_policy_too_slow_for_the_rate_is_refused_before_anything_moves(rig, tmp_path, monkeypatch):
    import time

    sends = SpySends(rig, monkeypatch)

    class Slow(HoldPolicy):
        def act(self, obs):
            time.sleep(0.12)
            return super().act(obs)

    r = deploy(rig, Slow(), tmp_path / "slow.mcap", config(steps=5, policy_deadline_s=0.1))
    assert r.exit_code == 4 and r.steps == 0 and "cannot keep the rate" in r.cause
    assert sends.arm == [] and len(sends.hand) <= 1  # nothing sent but the safe stop's hold


def test_a_simulator_that_charges_compute_time_shows_timing_faults(tmp_path):
    """`[sim] charge_compute = true`: the host's time between the loop's waits passes on the
    simulated clock too, so observation age and overruns read as on the robot."""
    import time

    from tacdex.rig.teleop import run_teleop

    with SimRig(SimRigConfig(task=TASK, charge_compute=True)) as r:
        class Thinking(HoldPolicy):
            def act(self, obs):
                time.sleep(0.03)
                return super().act(obs)

        res = deploy(r, Thinking(), tmp_path / "age.mcap", config(steps=4))
        assert res.latency["age"]["median"] >= 30.0  # ms: the policy's 30 ms passed on the rig's clock
        t0 = r.clock.now_ns()
        time.sleep(0.02)
        assert r.clock.now_ns() - t0 >= 20_000_000  # the clock moves with the host between waits
        stalls = ScriptedTeleop(r, lambda k, a: a)
        real_call = stalls.__call__

        def slow_call():
            if stalls.calls == 2:
                time.sleep(0.15)  # a slow retargeting step, past the 100 ms period
            return real_call()

        stalls_fn = type("Slow", (), {"__call__": lambda self: slow_call(), "retarget_s": 0.0})()
        run = run_teleop(r, stalls_fn, rate_hz=10, max_steps=5)
        assert run.overruns >= 1
