"""Teleoperation without a person: keypoints (their wrist frame, files, replay, a tracker),
the wrist sources (tracked, SpaceMouse against a fake of pyspacemouse), and the teleop loop
commanding SimRig; `tacdex teleop --help` stays light. The retargeting round trip is in
test_rig_teleop_retarget.py."""
from __future__ import annotations

import argparse
import json
import subprocess
import sys

import numpy as np
import pytest

import tacdex
from tacdex.rig import DeviceUnavailable, SdkMissing
from tacdex.rig.configs import SimRigConfig
from tacdex.geometry import quat_to_matrix, rotvec_to_quat, unit_quaternion
from tacdex.rig.teleop import (HandKeypoints, HandNotTracked, HoldWrist, KeypointError, KeypointFileError,
                               KeypointFileSource, KeypointsEnded, KeypointSequence, LeapRetargeter,
                               ReplayKeypointSource, SpaceMouseWrist, TeleopCommands, TrackedWrist, TrackerSource,
                               keypoints_from_tracker, load_keypoints, run_teleop, save_keypoints, wrist_frame)
from tacdex.rig.teleop.fakes import FakePySpaceMouse
from tacdex.geometry import matrix_to_quaternion
from tacdex.rig.teleop.synthetic import grasp_poses, interpolate_poses, keypoints_of_poses
from test_rig_adapters import ManualClock

HAND = tacdex.load_hand()


def grasp_sequence(frames_between: int = 5) -> KeypointSequence:
    return keypoints_of_poses(HAND, interpolate_poses(grasp_poses(HAND), frames_between))


def in_tracker_frame(seq: KeypointSequence, positions, rotations) -> np.ndarray:
    """The sequence's points as a tracker would see them: each frame's wrist at positions[i]
    with orientation rotations[i]."""
    return np.stack([p @ r.T + x for p, x, r in zip(seq.points, positions, rotations)])


# keypoints and the wrist frame

def test_tracker_points_come_back_in_the_wrist_frame_with_the_wrist_pose():
    local = grasp_sequence().points[7]
    r = quat_to_matrix(rotvec_to_quat([0.3, -1.2, 2.0]))
    x = np.array([0.1, -0.2, 0.6])
    kp = keypoints_from_tracker(local @ r.T + x, t_ns=5)
    assert np.allclose(kp.points, local, atol=1e-9)  # the synthetic points are already in their wrist frame
    assert np.allclose(kp.wrist_position, x)
    assert np.allclose(quat_to_matrix(kp.wrist_quaternion), r, atol=1e-9)
    origin, frame = wrist_frame(kp.points)
    assert np.allclose(origin, 0) and np.allclose(frame, np.eye(3), atol=1e-9)


def test_matrix_to_quaternion_inverts_quat_to_matrix():
    rng = np.random.default_rng(0)
    for q in [*rng.normal(size=(200, 4)), [1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]:
        q = unit_quaternion(q)
        assert np.allclose(matrix_to_quaternion(quat_to_matrix(q)), q, atol=1e-9)


def test_bad_keypoints_are_named():
    with pytest.raises(KeypointError, match=r"\(21, 3\)"):
        HandKeypoints(0, np.zeros((20, 3)))
    bad = grasp_sequence().points[0].copy()
    bad[8] = np.nan
    with pytest.raises(KeypointError, match="indices \\[8\\]"):
        HandKeypoints(0, bad)
    with pytest.raises(KeypointError, match="degenerate"):
        wrist_frame(np.zeros((21, 3)))
    with pytest.raises(KeypointError, match="both"):
        HandKeypoints(0, grasp_sequence().points[0], wrist_position=np.zeros(3))


# files

@pytest.mark.parametrize("suffix", [".npz", ".json"])
def test_keypoint_files_round_trip(tmp_path, suffix):
    seq = grasp_sequence()
    n = len(seq)
    with_wrist = KeypointSequence(seq.t_ns, seq.points, np.tile([0.1, 0.2, 0.3], (n, 1)), np.tile([1.0, 0, 0, 0], (n, 1)))
    for s in (seq, with_wrist):
        back = load_keypoints(save_keypoints(tmp_path / f"k{suffix}", s))
        assert np.array_equal(back.t_ns, s.t_ns)
        assert np.allclose(back.points, s.points)
        assert (back.wrist_position is None) == (s.wrist_position is None)


def test_a_tracker_frame_file_gives_wrist_frame_points_and_poses(tmp_path):
    seq = grasp_sequence()
    positions = np.linspace([0, 0, 0.5], [0.1, 0, 0.5], len(seq))
    rotations = [quat_to_matrix(rotvec_to_quat([0, 0, a])) for a in np.linspace(0, 0.5, len(seq))]
    path = tmp_path / "tracked.json"
    path.write_text(json.dumps({"t_s": (seq.t_ns / 1e9).tolist(), "frame": "tracker",
                                "keypoints": in_tracker_frame(seq, positions, rotations).tolist()}))
    back = load_keypoints(path)
    assert np.allclose(back.points, seq.points, atol=1e-9)
    assert np.allclose(back.wrist_position, positions)
    assert np.array_equal(back.t_ns, seq.t_ns)


def test_bad_keypoint_files_name_the_file_and_the_problem(tmp_path):
    seq = grasp_sequence()
    cases = {
        "missing.npz": None,
        "k.txt": "x",
        "nokey.npz": {"t_ns": seq.t_ns},
        "shape.npz": {"t_ns": seq.t_ns, "keypoints": seq.points[:, :20]},
        "times.npz": {"t_ns": seq.t_ns[::-1], "keypoints": seq.points},
        "count.npz": {"t_ns": seq.t_ns[:3], "keypoints": seq.points},
        "frame.npz": {"t_ns": seq.t_ns, "keypoints": seq.points, "frame": "camera"},
        "half_pose.npz": {"t_ns": seq.t_ns, "keypoints": seq.points, "wrist_position": np.zeros((len(seq), 3))},
        "flat.npz": {"t_ns": seq.t_ns, "keypoints": np.zeros_like(seq.points), "frame": "tracker"},
        "broken.json": "{not json",
    }
    messages = {"missing.npz": "no such", "k.txt": r"\.npz or \.json", "nokey.npz": "no 'keypoints'",
                "shape.npz": r"\(N, 21, 3\)", "times.npz": "backwards", "count.npz": "times",
                "frame.npz": "'frame'", "half_pose.npz": "both", "flat.npz": "degenerate", "broken.json": "unreadable"}
    for name, content in cases.items():
        path = tmp_path / name
        if isinstance(content, dict):
            np.savez(path, **content)
        elif content is not None:
            path.write_text(content)
        with pytest.raises(KeypointFileError, match=messages[name]) as e:
            load_keypoints(path)
        assert name in str(e.value)


# sources

def test_file_source_reads_frame_after_frame_then_ends():
    clock = ManualClock()
    seq = grasp_sequence()
    source = KeypointFileSource(seq, clock)
    for i in range(len(seq)):
        kp = source.read()
        assert np.allclose(kp.points, seq.points[i]) and kp.t_ns == clock.now_ns()
    with pytest.raises(KeypointsEnded, match=f"all {len(seq)} frames"):
        source.read()


def test_replay_plays_on_the_clock_and_loops():
    clock = ManualClock()
    seq = grasp_sequence()  # 30 Hz
    replay = ReplayKeypointSource(seq, clock)
    start = clock.now_ns()
    assert np.allclose(replay.read().points, seq.points[0])
    clock.t = start + int(0.1e9) + 1  # 0.1 s in: frame 3
    kp = replay.read()
    assert np.allclose(kp.points, seq.points[3]) and kp.t_ns == start + int(seq.t_ns[3] - seq.t_ns[0])
    clock.t = start + int(seq.t_ns[-1] - seq.t_ns[0]) + 1
    with pytest.raises(KeypointsEnded, match="replay ended"):
        replay.read()
    looping = ReplayKeypointSource(seq, clock, loop=True)
    looping.read()
    clock.t += int(seq.t_ns[-1] - seq.t_ns[0]) + int(0.1e9) + 1
    assert np.allclose(looping.read().points, seq.points[3])


def test_tracker_source_holds_a_lost_hand_briefly_then_stops():
    clock = ManualClock()
    seq = grasp_sequence()
    seen = {"points": None}
    source = TrackerSource(lambda: seen["points"], clock, max_age_s=0.2)
    with pytest.raises(HandNotTracked):  # nothing seen yet: nothing to hold
        source.read()
    seen["points"] = seq.points[4] + [0.0, 0.0, 0.5]
    first = source.read()
    seen["points"] = None
    clock.t += int(0.1e9)
    assert source.read() is first  # a blink: the last hand, with its own stamp
    clock.t += int(0.2e9)
    with pytest.raises(HandNotTracked, match="no hand for 0.30 s"):
        source.read()


# wrist sources

def test_hold_and_tracked_wrist():
    start_p, start_q = np.array([0.4, 0.0, 0.3]), rotvec_to_quat([np.pi, 0, 0])
    hold = HoldWrist()
    hold.begin(start_p, start_q)
    p, q = hold.target(None)
    assert np.allclose(p, start_p) and np.allclose(q, start_q)

    base_from_tracker = quat_to_matrix(rotvec_to_quat([0, 0, np.pi / 2]))  # tracker x is the arm's y
    tracked = TrackedWrist(base_from_tracker, translation_scale=0.5)
    tracked.begin(start_p, start_q)
    points = grasp_sequence().points[0]
    r0 = quat_to_matrix(rotvec_to_quat([0.1, 0.2, 0.3]))
    at = lambda x, r: keypoints_from_tracker(points @ r.T + x, 0)  # noqa: E731
    p, q = tracked.target(at(np.array([0.0, 0.0, 1.0]), r0))  # the first frame is the start: no motion
    assert np.allclose(p, start_p) and np.allclose(q, start_q)
    turn = quat_to_matrix(rotvec_to_quat([0.0, 0.0, 0.4]))  # the hand turns 0.4 rad about the tracker's z
    p, q = tracked.target(at(np.array([0.2, 0.0, 1.0]), turn @ r0))
    assert np.allclose(p, start_p + [0.0, 0.1, 0.0])  # 0.2 m along tracker x = 0.1 m along the arm's y
    assert np.allclose(quat_to_matrix(q), quat_to_matrix(rotvec_to_quat([0, 0, 0.4])) @ quat_to_matrix(start_q))
    with pytest.raises(DeviceUnavailable, match="wrist's pose"):
        tracked.target(HandKeypoints(0, points))
    with pytest.raises(ValueError, match="rotation"):
        TrackedWrist(np.ones((3, 3)))


def test_spacemouse_wrist_against_a_fake_of_pyspacemouse():
    clock = ManualClock()
    fake = FakePySpaceMouse()
    wrist = SpaceMouseWrist(clock, linear_speed_m_s=0.1, angular_speed_rad_s=0.8, sdk=fake)
    assert fake.opened_with == {"axis_convention": fake.AxisConvention.HID_Z_UP}
    wrist.begin(np.zeros(3), np.array([1.0, 0, 0, 0]))
    wrist.target(None)  # the first reading starts the clock: no motion yet
    fake.state.x, fake.state.yaw, fake.state.z = 1.0, 0.5, 0.03  # push right, twist; z within the deadband
    for _ in range(10):
        clock.t += int(0.1e9)
        p, q = wrist.target(None)
    assert np.allclose(p, [0.1, 0.0, 0.0])  # 1.0 x 0.1 m/s for 1 s
    assert np.allclose(q, rotvec_to_quat([0, 0, 0.4]))  # 0.5 x 0.8 rad/s for 1 s
    assert fake.reads == 11
    wrist.close()
    assert fake.closed
    with pytest.raises(DeviceUnavailable, match="cannot open a SpaceMouse"):
        SpaceMouseWrist(clock, sdk=FakePySpaceMouse(connected=False))


def test_spacemouse_without_pyspacemouse_names_the_module(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyspacemouse", None)  # an import of it fails, installed or not
    with pytest.raises(SdkMissing, match="pyspacemouse"):
        SpaceMouseWrist(ManualClock())


# the loop on SimRig

@pytest.fixture(scope="module")
def sim_rig():
    from tacdex.rig import SimRig

    with SimRig(SimRigConfig(image=False), camera=False, tactile=False) as rig:
        yield rig


@pytest.fixture(scope="module")
def retargeter():
    r = LeapRetargeter(HAND)
    yield r
    r.close()


def test_teleop_loop_drives_the_simulated_hand(sim_rig, retargeter):
    rig = sim_rig
    rig.begin_episode(0)
    seq = keypoints_of_poses(HAND, interpolate_poses(grasp_poses(HAND)[:2], 20))  # open to the power grasp
    commands = TeleopCommands(rig, KeypointFileSource(seq, rig.clock), retargeter)
    start_arm = rig.arm.read()
    t0 = rig.clock.now_ns()
    sent = []
    run = run_teleop(rig, commands, rate_hz=30, max_steps=12, on_step=sent.append)
    assert run.steps == 12 and run.ended == "steps"
    assert run.seconds == pytest.approx(12 / 30, abs=0.01)  # the rig's clock kept the rate
    assert rig.clock.now_ns() - t0 == pytest.approx(12 / 30 * 1e9, abs=0.01e9)
    assert all(a.vector().shape == (7 + 16,) for a in sent)
    assert np.allclose(sent[-1].wrist_pose, start_arm.pose7, atol=1e-9)  # HoldWrist: the arm stays
    # the hand follows the retargeted grasp: past half-way on its largest joint motion
    target = sent[-1].hand
    moved = rig.hand.read().position
    j = int(np.argmax(np.abs(target)))
    assert moved[j] > 0.5 * target[j] > 0.1
    rest = run_teleop(rig, commands, rate_hz=30)  # to the end of the keypoints
    assert rest.ended == "keypoints ended" and rest.steps == len(seq) - 12
    assert commands.next(None) is None  # the capture loop's call: None at the end
    from tacdex.rig.commands import CommandSource

    assert isinstance(commands, CommandSource)  # what `tacdex collect` drives a rig with


def test_tracked_wrist_moves_the_simulated_arm(sim_rig, retargeter):
    rig = sim_rig
    rig.begin_episode(0)
    seq = grasp_sequence()
    positions = np.linspace([0, 0, 0.5], [0.05, 0, 0.5], len(seq))  # the operator's wrist moves 5 cm along x
    tracked = KeypointSequence.from_frames([keypoints_from_tracker(p, t) for p, t in
                                            zip(in_tracker_frame(seq, positions, [np.eye(3)] * len(seq)), seq.t_ns)])
    start = rig.arm.read()
    commands = TeleopCommands(rig, KeypointFileSource(tracked, rig.clock), retargeter, TrackedWrist())
    first = next(iter(commands))  # the iterator: one action per keypoint frame
    assert np.allclose(first.wrist_pose, start.pose7, atol=1e-9)  # the first frame anchors: no jump
    # a replay paced by the simulator's clock: the loop's sleeps advance it
    replayed = TeleopCommands(rig, ReplayKeypointSource(tracked, rig.clock), retargeter, TrackedWrist())
    run = run_teleop(rig, replayed, rate_hz=30)
    assert run.ended == "keypoints ended" and abs(run.steps - len(seq)) <= 1
    rig.clock.sleep_until(rig.clock.now_ns() + int(0.3e9))
    assert np.allclose(rig.arm.read().position, start.position + [0.05, 0, 0], atol=0.005)


def test_teleop_cli_on_sim(tmp_path, capsys):
    from tacdex.rig.teleop.cli import add_commands

    path = save_keypoints(tmp_path / "hand.npz", grasp_sequence(frames_between=2))
    parser = argparse.ArgumentParser(prog="tacdex")
    add_commands(parser.add_subparsers())
    args = parser.parse_args(["teleop", "--rig", "sim", "--keypoints", str(path), "--rate", "20"])
    assert args.func(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["steps"] == len(load_keypoints(path)) and out["ended"] == "keypoints ended"


def test_collect_records_teleop_demos_that_train_reads(tmp_path, capsys):
    # tacdex collect --source teleop:KEYPOINTS on sim: two episodes, each the whole file,
    # whose joints follow the retargeted hand, in a directory the replay buffer loads
    from tacdex import cli
    from tacdex.data.logs import load_mcap_dir
    from tacdex.io import read_episode

    seq = keypoints_of_poses(HAND, interpolate_poses(grasp_poses(HAND)[:2], 15))  # open to the power grasp
    path = save_keypoints(tmp_path / "hand.npz", seq)
    out = tmp_path / "demos"
    assert cli.main(["collect", "--rig", "sim", "--task", "sort", "--source", f"teleop:{path}", "--episodes", "2",
                     "--auto", "--out", str(out)]) == 0
    eps = [read_episode(out / f"episode_{i:04d}.mcap") for i in range(2)]
    assert [len(e) for e in eps] == [len(seq)] * 2  # each episode plays the file from its start
    commanded = eps[1].actions[:, 7:]
    j = int(np.argmax(np.abs(commanded[-1] - commanded[0])))
    assert abs(commanded[-1, j] - commanded[0, j]) > 0.2  # the grasp is in the commands
    assert abs(eps[1].joints[-1, j] - eps[1].joints[0, j]) > 0.1  # and the hand followed them
    assert load_mcap_dir(out, progress=False).n_episodes == 2


def test_teleop_help_imports_no_heavy_module():
    code = ("import sys\n"
            "from tacdex.cli import main\n"
            "try:\n    main(['teleop', '--help'])\nexcept SystemExit:\n    pass\n"
            "print([m for m in ('torch', 'mujoco', 'rerun', 'dex_retargeting') if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert "--keypoints" in out
    assert out.strip().splitlines()[-1] == "[]"
