"""`tacdex collect` on SimRig: demonstrations driven by a command source through the rig
interface, recorded in the sim demos' topics and format, read by `tacdex train` unchanged;
the episode keys (start, success, stop, discard, quit; scripted and on a terminal), a
replayed log as the source, and a fault mid-episode keeping the log up to it."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest

from tacdex.io import read_episode, read_messages
from tacdex.rig import DeviceUnavailable, SimRig
from tacdex.rig.collect import CollectConfig, collect
from tacdex.rig.commands import ACTION_NAMES_WRIST, LogActionSource, SimExpertSource
from tacdex.rig.configs import SimRigConfig
from tacdex.rig.keys import AutoKeys, EpisodeKey, ScriptedKeys, TerminalKeys
from tacdex.rig.safety import SafetyConfig

K = EpisodeKey
TASK = "assembly"  # the shortest expert (about 44 steps)
QUIET = CollectConfig(verbose=False, source_name="expert")


@pytest.fixture(scope="module")
def rig():
    with SimRig(SimRigConfig(task=TASK)) as r:
        yield r


@pytest.fixture(scope="module")
def demos(rig, tmp_path_factory):
    out = tmp_path_factory.mktemp("demos")
    results = collect(rig, SimExpertSource(), AutoKeys(), out, CollectConfig(episodes=2, verbose=False, source_name="expert"))
    return out, results


def topics(path) -> set:
    return {(topic, schema) for topic, schema, _, _ in read_messages(path)}


def test_collect_writes_the_sim_demos_format(demos, tmp_path):
    from tacdex.sim.tasks import make_task
    from tacdex.sim.tasks.base import run_episode
    from tacdex.sim.tasks.demos import write_demo

    out, results = demos
    assert [r.file for r in results] == ["episode_0000.mcap", "episode_0001.mcap"]
    assert all(r.kept and r.success and r.cause == "source finished" for r in results)
    ep = read_episode(out / "episode_0000.mcap")
    n = len(ep)
    assert n == results[0].steps > 20
    assert ep.joints.shape == (n, 16) and ep.actions.shape == (n, 23) and ep.arm_pose.shape == (n, 7)
    assert ep.forces.shape == (n, 120, 3) and ep.force_valid.all()
    assert list(ep.images) == ["diagonal"] and all(im is not None for im in ep.images["diagonal"])
    assert np.isfinite(ep.joints).all() and np.isfinite(ep.actions).all()
    meta = ep.metadata["episode"]
    assert meta["source"] == "tacdex collect" and meta["task"] == TASK and meta["success"] == "true"
    assert meta["steps"] == str(n) and meta["control_hz"] == "10.0"

    # the same episode through the simulator's own demo writer: same topics and schemas,
    # and (the rig being the same physics) the same joints and actions, step for step
    res = run_episode(make_task(TASK), 0, record=True)
    ref = write_demo(tmp_path / "sim.mcap", res, ep.joint_names, list(ep.sensor_names))
    # /privileged is the simulator's state for the privileged baseline: no rig has it
    assert topics(out / "episode_0000.mcap") == topics(ref) - {("/privileged", "tacdex.Action")}
    np.testing.assert_array_equal(ep.actions, np.stack([r.action for r in res.records]))
    np.testing.assert_array_equal(ep.joints, np.stack([r.joints for r in res.records]))
    np.testing.assert_allclose(ep.arm_pose, np.stack([r.arm_pose for r in res.records]), atol=1e-12)
    index = json.loads((out / "demos.json").read_text())
    assert [e["file"] for e in index["episodes"]] == ["episode_0000.mcap", "episode_0001.mcap"]
    assert not [p for p in os.listdir(out) if ".tmp" in p]  # no temporaries left


def test_collected_demos_train_unchanged(demos, tmp_path):
    import torch

    from tacdex.policy import Policy, method_config, train
    from test_policy_train import TINY

    torch.set_num_threads(1)
    out, _ = demos
    cfg = method_config("dp", TINY + ["train.num_steps=2", "train.checkpoint_every=2"])
    r = train(cfg, str(out), tmp_path / "run", progress=False)
    assert r["step"] == 2 and all(np.isfinite(l) for _, l in r["history"])
    assert (tmp_path / "run" / "policy" / "model.safetensors").is_file()
    Policy.load(tmp_path / "run")


def test_keys_frame_episodes(rig, tmp_path):
    # poll 0 starts (and records); 6 discards; 7 starts again; 12 success; 13 starts; 16 stop; 17 idle; 18 quit
    keys = ScriptedKeys({0: K.START, 6: K.DISCARD, 7: K.START, 12: K.SUCCESS, 13: K.START, 16: K.STOP, 18: K.QUIT})
    results = collect(rig, SimExpertSource(), keys, tmp_path, QUIET)
    assert [(r.cause, r.kept, r.success, r.steps, r.seed) for r in results] == [
        ("discard key", False, False, 6, 0), ("success key", True, True, 5, 1), ("stop key", True, False, 3, 2)]
    assert sorted(p.name for p in tmp_path.glob("*.mcap")) == ["episode_0000.mcap", "episode_0001.mcap"]
    assert read_episode(tmp_path / "episode_0000.mcap").metadata["episode"]["success"] == "true"
    assert len(read_episode(tmp_path / "episode_0001.mcap")) == 3
    assert not [p for p in os.listdir(tmp_path) if ".tmp" in p]
    # a second session numbers on and adds to the index
    collect(rig, SimExpertSource(), ScriptedKeys({0: K.START, 3: K.SUCCESS, 4: K.QUIT}), tmp_path, QUIET)
    assert (tmp_path / "episode_0002.mcap").is_file()
    assert len(json.loads((tmp_path / "demos.json").read_text())["episodes"]) == 3


def test_step_limit_and_quit_while_recording(rig, tmp_path):
    r = collect(rig, SimExpertSource(), ScriptedKeys({0: K.START}), tmp_path / "a", CollectConfig(max_steps=7, episodes=1, verbose=False))
    assert [(x.cause, x.steps) for x in r] == [("step limit", 7)]
    r = collect(rig, SimExpertSource(), ScriptedKeys({0: K.START, 4: K.QUIT}), tmp_path / "b", QUIET)
    assert [(x.cause, x.kept, x.steps) for x in r] == [("quit key", True, 4)]


def test_replayed_log_as_the_command_source(demos, rig, tmp_path):
    out, _ = demos
    source = LogActionSource(out / "episode_0000.mcap")
    # the expert moves the wrist at up to 0.33 m/s, past the safety layer's default 0.25: allow it here
    # (tests/test_rig_safety.py shows the replay limited)
    safety = SafetyConfig(max_wrist_speed=0.5)
    r = collect(rig, source, AutoKeys(), tmp_path, CollectConfig(episodes=1, verbose=False, source_name="replay",
                                                                 safety=safety))
    assert r[0].cause == "source finished" and r[0].steps == len(source.actions)
    replayed = read_episode(tmp_path / "episode_0000.mcap")
    np.testing.assert_allclose(replayed.actions, source.actions, atol=1e-12)
    # the same seed and the same commands: the same motion
    np.testing.assert_allclose(replayed.joints, read_episode(out / "episode_0000.mcap").joints, atol=1e-9)


def test_a_fault_keeps_the_log_up_to_it(rig, tmp_path, monkeypatch):
    camera = rig.camera
    real_read, calls = camera.read, []

    def unplugged():
        calls.append(1)
        if len(calls) > 5:
            raise DeviceUnavailable("camera", "frame timed out (unplugged?)")
        return real_read()

    monkeypatch.setattr(camera, "read", unplugged)
    with pytest.raises(DeviceUnavailable, match="unplugged"):
        collect(rig, SimExpertSource(), AutoKeys(), tmp_path, QUIET)
    ep = read_episode(tmp_path / "episode_0000.mcap")
    assert len(ep) == 5
    assert ep.metadata["episode"]["cause"].startswith("fault: DeviceUnavailable: camera: frame timed out")
    assert json.loads((tmp_path / "demos.json").read_text())["episodes"][0]["steps"] == 5


def test_terminal_keys_on_a_pty():
    master, slave = os.openpty()
    with os.fdopen(slave, "r") as stream:
        keys = TerminalKeys(stream)
        try:
            assert keys.poll() == []
            os.write(master, b" yDxq")
            assert keys.poll() == [K.START, K.SUCCESS, K.DISCARD, K.QUIT]
        finally:
            keys.close()
    os.close(master)
    with pytest.raises(OSError, match="not a terminal"):
        with open(os.devnull) as f:
            TerminalKeys(f)


def test_action_names_are_the_sims_and_the_policys():
    from tacdex.policy.arm_hand import ARM_POSE_NAMES
    from tacdex.sim.tasks.base import WRIST_ACTION_NAMES

    assert list(ACTION_NAMES_WRIST) == WRIST_ACTION_NAMES == list(ARM_POSE_NAMES)
