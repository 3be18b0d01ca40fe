"""`tacdex deploy` on SimRig: a trained policy runs a full episode through the rig
interface with the rollout logged, and every safety stop fires under its fault: the
joint-limit and joint-speed clamps, the wrist's workspace box (clamped targets, and a
measured wrist outside it), the watchdog on a policy, a read and a command that miss their
deadlines (the arm stopped and the hand held while they hang), a stale reading, a servo
that stops answering, a stop key, SIGINT and SIGTERM; each keeps the log up to the fault."""
from __future__ import annotations

import dataclasses
import json
import os
import re
import signal
import threading
import time
import warnings

import numpy as np
import pytest

from tacdex.io import read_episode, read_messages
from tacdex.rig import ServoNotResponding, SimRig
from tacdex.rig.collect import CollectConfig, collect
from tacdex.rig.commands import SimExpertSource
from tacdex.rig.configs import SimRigConfig
from tacdex.rig.deploy import POLICY_ACTION_TOPIC, DeployConfig, RigMismatch, deploy
from tacdex.rig.keys import AutoKeys, EpisodeKey, ScriptedKeys
from tacdex.rig.recording import EpisodeLog
from tacdex.rig.safety import SafetyConfig, WorkspaceBox

TASK = "assembly"
BOX = WorkspaceBox((-0.3, -0.3, 0.05), (0.3, 0.3, 0.4))  # assembly starts the wrist at (0.15, 0, 0.2)
# generous deadlines where a test is not about them: this 2-core machine is shared
CALM = SafetyConfig(workspace=BOX, read_deadline_s=3.0, policy_deadline_s=5.0, command_deadline_s=3.0,
                    max_observation_age_s=1.0)


def config(steps=12, **safety) -> DeployConfig:
    return DeployConfig(max_steps=steps, success_hold=0, verbose=False, safety=dataclasses.replace(CALM, **safety))


@pytest.fixture(scope="module")
def rig():
    with SimRig(SimRigConfig(task=TASK)) as r:
        yield r


class HoldPolicy:
    """Holds the first observed pose; `hook(step, obs)` runs inside act (to inject faults)."""

    use_image = False

    def __init__(self, hook=None, target=None):
        self.hook, self.target = hook, target

    def reset(self, seed=None):
        self.step, self.first = 0, None

    def act(self, obs):
        if self.first is None:
            self.first = np.concatenate([obs["arm_pose"], obs["joints"]])
        if self.hook is not None:
            self.hook(self.step, obs)
        self.step += 1
        return self.first.copy() if self.target is None else self.target(self.first)


def actions(path, topic="/action") -> np.ndarray:
    return np.array([m["values"] for t, _, _, m in read_messages(path, [topic])])


@pytest.fixture(scope="module")
def trained_policy(rig, tmp_path_factory):
    import torch

    from tacdex.policy import Policy, method_config, train
    from test_policy_train import TINY

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("deploy")
    collect(rig, SimExpertSource(), AutoKeys(), root / "demos", CollectConfig(episodes=2, verbose=False))
    train(method_config("dp", TINY + ["train.num_steps=2", "train.checkpoint_every=2"]), str(root / "demos"),
          root / "run", progress=False)
    return root / "run"


@pytest.mark.filterwarnings("ignore:normalised observation far outside")  # two training steps: it extrapolates
def test_a_trained_policy_runs_a_full_episode(rig, trained_policy, tmp_path, capsys):
    from tacdex.policy import Policy

    policy = Policy.load(trained_policy)
    assert policy.use_image
    assert policy.cfg.control_hz == 10.0  # training recorded its demonstrations' rate (deploy checks --hz against it)
    cfg = DeployConfig(max_steps=100, success_hold=0, safety=dataclasses.replace(CALM, workspace=None))
    r = deploy(rig, policy, tmp_path / "rollout.mcap", cfg)
    assert (r.steps, r.cause, r.safety_stop) == (100, "step limit", False)
    ep = read_episode(r.log)
    assert len(ep) == 100 and ep.actions.shape == (100, 23) and ep.arm_pose.shape == (100, 7)
    assert ep.force_valid.all() and all(im is not None for im in ep.images["diagonal"])
    assert ep.metadata["episode"]["source"] == "tacdex deploy" and ep.metadata["episode"]["cause"] == "step limit"
    assert actions(r.log, POLICY_ACTION_TOPIC).shape == (100, 23)
    # the default workspace is the demonstrations' wrist range (+ 3 cm): every sent wrist target is in it
    box = json.loads(ep.metadata["episode"]["workspace"])
    assert (ep.actions[:, :3] >= np.array(box["lo"]) - 1e-9).all() and (ep.actions[:, :3] <= np.array(box["hi"]) + 1e-9).all()
    for k in ("read", "map", "policy", "clamp", "command", "record", "overhead", "own", "age"):
        assert set(r.latency[k]) == {"median", "p95", "max"}
    err = capsys.readouterr().err
    assert "latency budget over 100 steps" in err and "loop overhead" in err and "policy.act (inference)" in err


def test_joint_limit_and_speed_clamps(rig, tmp_path):
    upper = rig.hand.upper

    def far(first):  # every joint 2 rad past its upper limit
        return np.concatenate([first[:7], upper + 2.0])

    r = deploy(rig, HoldPolicy(target=far), tmp_path / "clamp.mcap", config(steps=15, max_joint_speed=2.0, approach=False))
    sent = actions(r.log)[:, 7:]
    asked = actions(r.log, POLICY_ACTION_TOPIC)[:, 7:]
    assert (asked > upper).all()
    assert (sent <= upper + 1e-12).all()  # never past a limit
    ep = read_episode(r.log)
    steps = np.abs(np.diff(np.vstack([ep.joints[:1], sent]), axis=0))
    assert steps.max() <= 2.0 * 0.1 + 1e-9  # 2 rad/s at 10 Hz, from where the hand was
    # and it gets there, or, where a finger is blocked (curled into the palm), waits one tick ahead of it
    there = np.isclose(sent[-1], upper) | np.isclose(sent[-1] - ep.joints[-1], 2.0 * 0.1)
    # (LEAP's PIP limit, 1.885 rad, curls a finger into the palm before it: those wait)
    assert there.all() and np.isclose(sent[-1], upper).sum() >= 6
    assert r.clamps.joint_speed > 0 and r.clamps.joint_limit > 0 and not r.safety_stop


def test_the_workspace_box_clamps_wrist_targets(rig, tmp_path):
    def away(first):
        a = first.copy()
        a[:3] = [2.0, 0.0, 0.2]
        return a

    r = deploy(rig, HoldPolicy(target=away), tmp_path / "box.mcap", config(steps=10, max_wrist_speed=50.0, approach=False))
    sent = actions(r.log)[:, :3]
    np.testing.assert_allclose(sent[:, 0], BOX.hi[0])
    assert r.clamps.workspace == 10 and not r.safety_stop
    # a slow wrist: the speed clamp first, 0.05 m/s at 10 Hz = 5 mm a step
    r = deploy(rig, HoldPolicy(target=away), tmp_path / "slow.mcap", config(steps=5, max_wrist_speed=0.05, approach=False))
    np.testing.assert_allclose(np.diff(actions(r.log)[:, 0]), 0.005, atol=1e-9)


def test_a_measured_wrist_outside_the_box_stops(rig, tmp_path):
    low = WorkspaceBox((-0.3, -0.3, 0.0), (0.3, 0.3, 0.1))  # the wrist starts at z 0.2: 7 cm over the margin
    r = deploy(rig, HoldPolicy(), tmp_path / "out.mcap", config(workspace=low))
    assert r.safety_stop and r.steps == 0 and "outside the workspace box" in r.cause


def test_the_watchdog_stops_a_policy_that_misses_its_deadline(rig, tmp_path, monkeypatch):
    stopped_while_hanging, held = [], []
    hanging = threading.Event()
    real_stop, real_command = rig.arm.stop, rig.hand.command

    def spy_stop():
        stopped_while_hanging.append(hanging.is_set())
        real_stop()

    def spy_command(q):
        if hanging.is_set():
            held.append(np.array(q))
        return real_command(q)

    monkeypatch.setattr(rig.arm, "stop", spy_stop)
    monkeypatch.setattr(rig.hand, "command", spy_command)
    seen = {}

    def slow(step, obs):
        if step == 3:
            seen["joints"] = np.array(obs["joints"])
            hanging.set()
            time.sleep(0.6)
            hanging.clear()

    r = deploy(rig, HoldPolicy(hook=slow), tmp_path / "slow.mcap", config(policy_deadline_s=0.1))
    assert r.safety_stop and r.cause == "watchdog: policy missed its 100 ms deadline (still running)"
    assert stopped_while_hanging[0] is True  # the arm stopped while the policy was still computing
    assert held and np.array_equal(held[0], np.clip(seen["joints"], rig.hand.lower, rig.hand.upper))
    assert len(read_episode(r.log)) == r.steps == 3  # the late action was never sent nor logged
    assert read_episode(r.log).metadata["episode"]["cause"].startswith("watchdog: policy")


def hang_hand_read(rig, monkeypatch, events, on_call=4, seconds=0.8):
    """The hand's read hangs on its `on_call`-th call (call 1 is deploy's first reading,
    outside the deadlines); `events` gets ("arm stopped", while hanging) for each arm stop.
    The tests' read deadline (0.3 s) is well above a loaded CI machine's ordinary read, and
    the deadline plus the stop timeout (0.2 s) ends inside the hang."""
    real_read, real_stop = rig.hand.read, rig.arm.stop
    calls = []
    hanging = threading.Event()

    def hung_read():
        calls.append(1)
        if len(calls) == on_call:
            hanging.set()
            time.sleep(seconds)
            hanging.clear()
        return real_read()

    def spy_stop():
        events.append(("arm stopped", hanging.is_set()))
        real_stop()

    monkeypatch.setattr(rig.hand, "read", hung_read)
    monkeypatch.setattr(rig.arm, "stop", spy_stop)


def test_the_watchdog_stops_the_arm_while_a_component_hangs(rig, tmp_path, monkeypatch):
    # as on the robot, where the hand's bus and the arm's network are separate (the fake hang
    # touches no simulator state, so the arm may be stopped meanwhile)
    monkeypatch.setattr(rig, "components_share_state", False)
    events = []
    hang_hand_read(rig, monkeypatch, events)
    r = deploy(rig, HoldPolicy(), tmp_path / "hang.mcap", config(read_deadline_s=0.3, stop_timeout_s=0.2))
    assert r.safety_stop and r.cause.startswith("watchdog: read missed its 300 ms deadline")
    assert events[0] == ("arm stopped", True)
    assert any("hand busy" in n for n in r.notes)  # the hung bus was not forced
    assert r.steps == 2 and len(read_episode(r.log)) == 2


def test_on_a_shared_simulator_the_watchdog_waits_for_the_hung_component(rig, tmp_path, monkeypatch):
    """SimRig's components are one MjData: the watchdog may not touch it while a read is in
    it, so it reports both busy, and the stop follows as soon as the read returns."""
    assert rig.components_share_state
    events = []
    hang_hand_read(rig, monkeypatch, events)
    r = deploy(rig, HoldPolicy(), tmp_path / "hang.mcap", config(read_deadline_s=0.3, stop_timeout_s=0.2))
    assert r.safety_stop and r.cause.startswith("watchdog: read missed")
    assert any("arm busy" in n for n in r.notes) and any("hand busy" in n for n in r.notes)
    assert events and all(not hanging for _, hanging in events)  # stopped, but only after the read
    assert r.steps == 2


def test_the_watchdog_catches_a_command_that_hangs(rig, tmp_path, monkeypatch):
    real_send, calls = rig.hand._send, []

    def slow_send(q):
        calls.append(1)
        if len(calls) == 3:
            time.sleep(0.4)
        real_send(q)

    monkeypatch.setattr(rig.hand, "_send", slow_send)
    r = deploy(rig, HoldPolicy(), tmp_path / "cmd.mcap", config(command_deadline_s=0.05, stop_timeout_s=0.1))
    assert r.safety_stop and r.cause.startswith("watchdog: command missed its 50 ms deadline")
    assert r.steps == 3  # the step whose command was late was sent: it is in the log


def test_a_stale_reading_stops(rig, tmp_path, monkeypatch):
    real_read, calls = rig.camera.read, []

    def stale():
        calls.append(1)
        frame = real_read()
        return dataclasses.replace(frame, t_ns=frame.t_ns - 500_000_000) if len(calls) > 3 else frame

    monkeypatch.setattr(rig.camera, "read", stale)
    r = deploy(rig, HoldPolicy(), tmp_path / "stale.mcap", config(max_observation_age_s=0.2))
    assert r.safety_stop and r.cause.startswith("the camera reading is 500 ms old, past the 200 ms limit")
    assert r.steps == 2


def test_a_servo_that_stops_answering_stops_with_the_log_kept(rig, tmp_path, monkeypatch):
    real_read, calls = rig.hand.read, []

    def silent():
        calls.append(1)
        if len(calls) > 6:
            raise ServoNotResponding("hand", "/dev/ttyUSB0", [5], ["5"], "sync read")
        return real_read()

    monkeypatch.setattr(rig.hand, "read", silent)
    r = deploy(rig, HoldPolicy(), tmp_path / "servo.mcap", config())
    assert r.safety_stop and "ServoNotResponding" in r.cause and "id 5" in r.cause
    ep = read_episode(r.log)
    assert len(ep) == 5 and "id 5" in ep.metadata["episode"]["cause"]


def test_a_stop_key_ends_the_episode(rig, tmp_path):
    r = deploy(rig, HoldPolicy(), tmp_path / "key.mcap", config(), keys=ScriptedKeys({4: EpisodeKey.STOP}))
    assert (r.steps, r.cause, r.safety_stop) == (4, "stop key", False)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_ends_the_episode_with_the_log_finished(rig, tmp_path, signum):
    before = signal.getsignal(signum)

    def kill(step, obs):
        if step == 2:
            os.kill(os.getpid(), signum)

    r = deploy(rig, HoldPolicy(hook=kill), tmp_path / "sig.mcap", config())
    assert r.cause == f"signal {signal.Signals(signum).name}" and r.steps == 3 and not r.safety_stop
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a finished file: no "unfinished log" warning
        assert len(read_episode(r.log)) == 3
    assert signal.getsignal(signum) is before


def test_a_second_signal_interrupts_a_stuck_loop(rig, tmp_path):
    def twice(step, obs):
        if step == 2:
            os.kill(os.getpid(), signal.SIGINT)
            os.kill(os.getpid(), signal.SIGINT)

    with pytest.raises(KeyboardInterrupt, match="second signal"):
        deploy(rig, HoldPolicy(hook=twice), tmp_path / "int.mcap", config())
    ep = read_episode(tmp_path / "int.mcap")  # finished, with what came before
    assert len(ep) == 2 and ep.metadata["episode"]["cause"].startswith("error: KeyboardInterrupt")


def test_a_killed_recorder_leaves_its_chunks_readable(rig, tmp_path):
    """What SIGKILL leaves: the temporary file, readable up to its last flushed chunk."""
    from tacdex.rig.commands import RigAction, send_action

    log = EpisodeLog(tmp_path / "killed.mcap", rig, {"source": "test"})
    for _ in range(4):
        obs = rig.read()
        a = RigAction(obs.arm.position, obs.arm.quaternion, obs.hand.position)
        log.write_step(obs, send_action(rig, a), a)
        rig.clock.sleep_until(rig.clock.now_ns() + 100_000_000)
    log.flush()  # (the recorder does this by itself at least every 0.5 s)
    assert not log.path.exists() and log.tmp.exists()
    with pytest.warns(UserWarning, match="unfinished"):
        assert len(read_episode(log.tmp)) == 4
    log.finish(keep=False)
    assert not log.tmp.exists()


def test_a_policy_reading_a_missing_stream_is_refused(tmp_path):
    class Sighted(HoldPolicy):
        use_image = True

    with SimRig(SimRigConfig(task=TASK, image=False)) as blind:
        with pytest.raises(RigMismatch, match="reads the camera"):
            deploy(blind, Sighted(), tmp_path / "x.mcap", config())


def test_the_cli_collects_and_deploys(trained_policy, tmp_path, capsys):
    from tacdex import cli

    assert cli.main(["collect", "--rig", "sim", "--task", TASK, "--episodes", "1", "--auto", "--max-steps", "5",
                     "--out", str(tmp_path / "demos")]) == 0
    assert len(read_episode(tmp_path / "demos" / "episode_0000.mcap")) == 5
    assert cli.main(["deploy", "--policy", str(trained_policy), "--rig", "sim", "--task", TASK, "--max-steps", "6",
                     "--policy-deadline", "5", "--read-deadline", "3", "--max-age", "1",
                     "--out", str(tmp_path / "r.mcap")]) == 0
    assert len(read_episode(tmp_path / "r.mcap")) == 6
    assert "deploy: 6 steps, step limit" in capsys.readouterr().out
    assert cli.main(["deploy", "--policy", str(trained_policy), "--rig", "sim", "--workspace", "1,2,3",
                     "--out", str(tmp_path / "bad.mcap")]) == 2


@pytest.mark.filterwarnings("ignore:normalised observation far outside")
def test_the_docs_deploy_command_ends_at_its_limit_refuses_at_start_or_stops_on_a_deadline(trained_policy, tmp_path,
                                                                                            capsys):
    """docs/rig.md's command, default deadlines: on a machine that keeps 10 Hz it runs to its
    end (the step limit, or success); on one that cannot it refuses before anything moves; on a
    shared machine whose load spikes mid-run (CI) a phase can overrun its deadline, and then the
    watchdog stops it with every step it took in a finished log."""
    from tacdex import cli

    log = tmp_path / "a0.mcap"
    code = cli.main(["deploy", "--policy", str(trained_policy), "--rig", "sim", "--task", TASK, "--no-keys",
                     "--out", str(log)])
    out = capsys.readouterr()
    assert code in (0, 1, 4), out.out + out.err
    if code == 4:
        assert "cannot keep the rate" in out.out and "deploy: 0 steps" in out.out
    elif code == 1:
        stopped = re.search(r"deploy: (\d+) steps, watchdog: \w+ missed its \d+ ms deadline", out.out)
        assert stopped, out.out  # a safety stop for any other reason is a failure
        assert len(read_episode(log)) == int(stopped.group(1))
    else:
        assert "step limit" in out.out or "success" in out.out


def test_sigint_to_a_deploy_process_stops_it_with_the_log_kept(trained_policy, tmp_path):
    import subprocess
    import sys

    out = tmp_path / "run.mcap"
    p = subprocess.Popen([sys.executable, "-m", "tacdex.cli", "deploy", "--policy", str(trained_policy), "--rig", "sim",
                          "--task", TASK, "--max-steps", "100000", "--success-hold", "0", "--policy-deadline", "5",
                          "--read-deadline", "3", "--max-age", "1", "--out", str(out)],
                         stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    import threading

    err_lines: list[str] = []
    stepping = threading.Event()

    def read_stderr():  # the process says when its warm-up (seconds under load) is over
        for line in p.stderr:
            err_lines.append(line)
            if "warmed up; stepping" in line:
                stepping.set()

    reader = threading.Thread(target=read_stderr, daemon=True)
    reader.start()
    try:
        assert stepping.wait(180) or p.poll() is not None, "deploy never started stepping"
        time.sleep(1.0)  # some steps in
        p.send_signal(signal.SIGINT)
        p.wait(timeout=60)
        reader.join(10)
        stdout = p.stdout.read()  # a few lines: the pipe never filled
    finally:
        if p.poll() is None:
            p.kill()
    stderr = "".join(err_lines)
    assert p.returncode == 130, stderr  # docs/rig.md's exit codes: 128 + SIGINT
    assert "signal SIGINT" in stdout and "latency budget" in stderr
    ep = read_episode(out)
    assert len(ep) > 0 and ep.metadata["episode"]["cause"] == "signal SIGINT"
    assert not list(tmp_path.glob(".run.mcap.tmp*"))
