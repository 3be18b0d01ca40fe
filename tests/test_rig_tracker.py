"""The MediaPipe hand tracker (`tacdex track`, tacdex.rig.teleop.mediapipe_hands): a rendered
hand video with known keypoints, tracked by MediaPipe Hands 0.10.21 in its own environment
(`make tracker`), retargeted to LEAP joint targets, with the round-trip error printed. The
end-to-end test is slow (`make test-all` builds the environment first, about 1 GB); run by
hand without the environment it skips and says how to make it."""
from __future__ import annotations

import json

import numpy as np
import pytest

from tacdex.rig.teleop import load_keypoints
from tacdex.rig.teleop.mediapipe_hands import TrackerUnavailable, tracker_python
from tacdex.rig.teleop.rendered_hand import render_hand_video


def tracker_env() -> bool:
    try:
        tracker_python()
    except TrackerUnavailable:
        return False
    return True


needs_tracker = pytest.mark.skipif(not tracker_env(), reason="no MediaPipe environment: make tracker")


def test_the_rendered_hand_knows_its_keypoints():
    video = render_hand_video(frames_between=2, size=128)
    assert video.frames.shape == (7, 128, 128, 3) and video.truth.shape == (7, 21, 3)
    open_hand = video.truth[0]
    assert np.linalg.norm(open_hand[12] - open_hand[0]) == pytest.approx(0.189, abs=0.002)  # wrist to middle tip
    assert np.ptp(open_hand[:, 2]) < 0.03 < np.ptp(video.truth[2][:, 2])  # flat, then curled towards the camera
    assert not np.allclose(video.truth[1], video.truth[2])  # each frame its own pose (not views of one state)


def test_a_missing_tracker_environment_says_how_to_make_it(monkeypatch, tmp_path):
    monkeypatch.setenv("TACDEX_TRACKER_PYTHON", str(tmp_path / "nothing" / "python"))
    with pytest.raises(TrackerUnavailable, match="make tracker"):
        tracker_python()


@pytest.mark.slow
@needs_tracker
def test_tacdex_track_turns_a_rendered_hand_video_into_leap_targets(tmp_path, capsys):
    from tacdex.cli import main

    out = tmp_path / "hand.npz"
    assert main(["track", "--render", "--out", str(out)]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["frames"] == 10 and report["tracked"] >= 5  # MediaPipe finds the rendered hand
    rt = report["round_trip"]
    # what MediaPipe's monocular 3D gives on this render (measured: 30 mm mean, 56 at the tips;
    # the LEAP targets 0.52 rad mean off the true keypoints'): a bound on it, not a claim of accuracy
    assert rt["keypoint_mm"]["mean"] < 45 and rt["joint_rad"]["mean"] < 0.8
    seq = load_keypoints(out)  # the keypoint file teleop and collect read
    assert len(seq) == report["tracked"] and np.isfinite(seq.points).all()
