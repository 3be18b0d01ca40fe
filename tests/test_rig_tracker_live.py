"""The live tracker (tacdex.rig.teleop.live, `tacdex teleop --tracker mediapipe --camera`,
`tacdex collect --source teleop:mediapipe:`): against a fake tracker process (a script run
with this environment's Python through TACDEX_TRACKER_PYTHON / TACDEX_TRACKER_SCRIPT, as
the real one is found), frames arrive and are read without waiting, a silent tracker is
reported stale, a crash says what the tracker printed, and close() stops the process, even
one that ignores SIGTERM. The slow test starts the real MediaPipe tracker on the rendered
hand video played as a camera and teleoperates SimRig from it."""
from __future__ import annotations

import json
import os
import sys
import time

import numpy as np
import pytest

import tacdex
from tacdex.rig.clock import MONOTONIC
from tacdex.rig.teleop import HandNotTracked, KeypointsEnded, keypoints_from_tracker
from tacdex.rig.teleop.errors import TrackerLost, TrackerStale
from tacdex.rig.teleop.mediapipe_hands import mediapipe_source
from tacdex.rig.teleop.synthetic import grasp_poses, interpolate_poses, keypoints_of_poses
from test_rig_tracker import needs_tracker

FAKE_TRACKER = r'''
import json, os, signal, sys, time
import numpy as np

if os.environ.get("FAKE_IGNORE_TERM"):
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
if os.environ.get("FAKE_ARGV"):
    with open(os.environ["FAKE_ARGV"], "w") as f:
        json.dump({"argv": sys.argv[1:], "pid": os.getpid()}, f)
points = np.load(os.environ["FAKE_POINTS"]).tolist()
frames, then = int(os.environ.get("FAKE_FRAMES", "-1")), os.environ.get("FAKE_THEN", "hang")
period = 1.0 / float(os.environ.get("FAKE_FPS", "50"))
print("fake tracker: model loaded", file=sys.stderr)

def line(p):
    t = time.clock_gettime_ns(time.CLOCK_MONOTONIC)
    sys.stdout.write(json.dumps({"t_ns": t, "clock": "monotonic", "keypoints": p}) + "\n")
    sys.stdout.flush()
    time.sleep(period)

n = 0
while frames < 0 or n < frames:
    line(points)
    n += 1
if then == "crash":
    print("fake tracker: camera 0 unplugged", file=sys.stderr)
    sys.exit(7)
if then == "exit":
    sys.exit(0)
if then == "nohand":
    while True:
        line(None)
print("fake tracker: camera frozen", file=sys.stderr)
while True:
    time.sleep(1)
'''


@pytest.fixture
def fake(tmp_path, monkeypatch):
    """Sets up the fake tracker; returns a function of its behaviour (FAKE_* variables)."""
    script = tmp_path / "fake_tracker.py"
    script.write_text(FAKE_TRACKER)
    hand = tacdex.load_hand()
    seq = keypoints_of_poses(hand, interpolate_poses(grasp_poses(hand), 5))
    points = seq.points[4] + [0.0, 0.0, 0.5]  # a hand half a metre in front of the camera
    np.save(tmp_path / "points.npy", points)
    monkeypatch.setenv("TACDEX_TRACKER_PYTHON", sys.executable)
    monkeypatch.setenv("TACDEX_TRACKER_SCRIPT", str(script))
    monkeypatch.setenv("FAKE_POINTS", str(tmp_path / "points.npy"))
    monkeypatch.setenv("FAKE_ARGV", str(tmp_path / "argv.json"))

    def behave(**env):
        for k in ("FAKE_FRAMES", "FAKE_THEN", "FAKE_IGNORE_TERM"):
            monkeypatch.delenv(k, raising=False)
        for k, v in env.items():
            monkeypatch.setenv(f"FAKE_{k.upper()}", str(v))
        return points

    behave.argv = lambda: json.loads((tmp_path / "argv.json").read_text())
    return behave


def wait_for(condition, timeout_s: float = 20.0):
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.02)


def gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def test_frames_arrive_without_waiting_and_a_silent_tracker_is_stale(fake):
    points = fake(frames=15, then="hang")
    with mediapipe_source("0", MONOTONIC, stale_s=0.5) as source:
        source.wait_ready()
        kp = source.read()
        expected = keypoints_from_tracker(points, 0)
        assert np.allclose(kp.points, expected.points) and np.allclose(kp.wrist_position, expected.wrist_position)
        now = MONOTONIC.now_ns()
        assert 0 <= now - kp.t_ns < 0.5e9  # stamped at its capture, on the rig's (monotonic) clock
        t0 = time.perf_counter()
        for _ in range(100):
            source.read()
        assert (time.perf_counter() - t0) / 100 < 0.005  # the newest frame, at once: the loop never waits
        wait_for(lambda: source.frames == 15)
        later = source.read()
        assert later.t_ns >= kp.t_ns
        time.sleep(0.7)
        with pytest.raises(TrackerStale, match=r"sent no frame for 0\.[5-9]\d s .*camera frozen"):
            source.read()
        assert fake.argv()["argv"][fake.argv()["argv"].index("--camera") + 1] == "0"
        assert "--stream" in fake.argv()["argv"]
        pid = source.process.pid
    assert gone(pid)  # the context's close stopped it


def test_a_crash_says_what_the_tracker_printed(fake):
    fake(frames=3, then="crash")
    source = mediapipe_source("0", MONOTONIC)
    try:
        with pytest.raises(TrackerLost, match=r"exited with status 7 after 3 frames \(3 with a hand\): .*camera 0 unplugged"):
            source.wait_ready()
            wait_for(lambda: source.process.ended)
            source.read()
    finally:
        source.close()
    fake(frames=0, then="crash")  # before its first frame: while teleop waits for it to start
    with mediapipe_source("0", MONOTONIC) as source:
        with pytest.raises(TrackerLost, match=r"status 7 after 0 frames \(0 with a hand\): fake tracker: model loaded \| fake tracker: camera 0 unplugged"):
            source.read()


def test_a_lost_hand_is_held_briefly_and_a_played_video_ends(fake):
    fake(frames=5, then="nohand")
    with mediapipe_source("0", MONOTONIC, max_age_s=0.4) as source:
        source.wait_ready()
        wait_for(lambda: source.frames > 8)  # lines without a hand now
        held = source.read()
        assert source.read() is held  # a blink: the last hand, with its own stamp
        time.sleep(0.5)
        with pytest.raises(HandNotTracked, match="no hand for"):
            source.read()
    fake(frames=0, then="nohand")  # up, but no hand in view: teleop does not begin
    with mediapipe_source("0", MONOTONIC) as source:
        with pytest.raises(HandNotTracked):
            source.wait_ready(timeout_s=1.0)
    fake(frames=3, then="exit")
    with mediapipe_source("clip.npz", MONOTONIC) as source:
        source.wait_ready()
        wait_for(lambda: source.process.ended)
        with pytest.raises(KeypointsEnded, match="stream ended after 3 frames"):
            source.read()


def test_close_stops_the_tracker_even_when_it_ignores_sigterm(fake):
    fake(ignore_term=1)
    source = mediapipe_source("0", MONOTONIC, stop_timeout_s=0.3)
    source.wait_ready()
    pid = source.process.pid
    wait_for(lambda: fake.argv()["pid"] == pid)
    source.close()
    assert source.process.proc.returncode == -9 and gone(pid)  # SIGKILL after the SIGTERM it ignored
    source.close()  # twice is fine
    fake()
    with pytest.raises(RuntimeError):
        with mediapipe_source("0", MONOTONIC) as source:
            source.wait_ready()
            raise RuntimeError("the control loop failed")
    assert source.process.proc.returncode == -15 and gone(source.process.pid)


def test_teleop_and_collect_from_a_live_tracker_on_sim(fake, tmp_path, capsys):
    from tacdex import cli
    from tacdex.io import read_episode

    fake()
    assert cli.main(["teleop", "--rig", "sim", "--tracker", "mediapipe", "--camera", "hand.npz", "--loop",
                     "--camera-fps", "15", "--steps", "6"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["steps"] == 6 and out["ended"] == "steps" and out["tracker_frames"] >= 1
    argv = fake.argv()
    assert argv["argv"][argv["argv"].index("--camera"):][:2] == ["--camera", "hand.npz"]
    assert "--loop" in argv["argv"] and argv["argv"][argv["argv"].index("--fps") + 1] == "15.0"
    assert gone(argv["pid"])
    demos = tmp_path / "demos"
    assert cli.main(["collect", "--rig", "sim", "--task", "sort", "--source", "teleop:mediapipe:0", "--episodes",
                     "1", "--max-steps", "4", "--auto", "--out", str(demos)]) == 0
    assert len(read_episode(demos / "episode_0000.mcap")) == 4
    assert gone(fake.argv()["pid"])
    fake(frames=20, then="crash")  # mid-run: a device fault, exit 3, saying what the tracker said
    capsys.readouterr()
    assert cli.main(["teleop", "--rig", "sim", "--tracker", "mediapipe", "--steps", "1000000"]) == 3
    assert "exited with status 7" in capsys.readouterr().err and gone(fake.argv()["pid"])


@pytest.mark.slow
@needs_tracker
def test_teleop_from_mediapipe_on_the_rendered_hand_played_as_a_camera(tmp_path, capsys):
    from tacdex.cli import main
    from tacdex.rig.teleop.rendered_hand import render_hand_video

    video = render_hand_video().save(tmp_path / "hand_video.npz")
    assert main(["teleop", "--rig", "sim", "--tracker", "mediapipe", "--camera", str(video), "--loop",
                 "--steps", "30", "--hand-length", "0.189"]) == 0  # a 0.33 s clip, played again and again
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["steps"] == 30 and out["ended"] == "steps" and out["tracker_frames"] >= 3
