"""The MediaPipe hand tracker (`tacdex track`, tacdex.rig.teleop.mediapipe_hands): a rendered
hand video with known keypoints, tracked by MediaPipe Hands 0.10.21 in its own environment
(`make tracker`), retargeted to LEAP joint targets, with the round-trip error printed. The
end-to-end tests are slow (`make test-all` builds the environment first, about 1 GB); run by
hand without the environment they skip and say how to make it.

Measured (this machine, issue 33): the default video's 10 frames all found, the tracked
keypoints 19.9 mm from the true ones on average (32.6 at the fingertips), the LEAP targets
from them 0.383 rad from those of the true keypoints, and the LEAP pose retargeted from the
true keypoints 15.3 mm from them (the retargeter's vectors: retargeting alone); on seeds 0
to 2, 30 of 30 frames found as a right hand, none as a left. The hand of before (no palm
cues, the camera below the palm at 0.32 m, the tracker reading MediaPipe's mirrored labels
as they came): 7 of 10 found, 30.6 mm, 0.522 rad. The bounds below sit between the two."""
from __future__ import annotations

import json

import numpy as np
import pytest

from tacdex.errors import InputError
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


def test_a_seeded_video_is_its_own_and_the_same_each_time():
    a, b = render_hand_video(frames_between=1, size=64, seed=3), render_hand_video(frames_between=1, size=64, seed=3)
    default = render_hand_video(frames_between=1, size=64)
    np.testing.assert_array_equal(a.frames, b.frames)
    np.testing.assert_array_equal(a.truth[0], default.truth[0])  # both start from the open hand
    assert not np.allclose(a.truth[1:], default.truth[1:])  # then poses of their own


def test_the_round_trip_reads_the_retargeting_apart_from_the_tracker(tmp_path):
    """The true keypoints given as the tracked ones: the tracker's share is zero, and what is
    left is the retargeting's own, the same from both."""
    from tacdex.rig.teleop.mediapipe_hands import round_trip

    truth = render_hand_video(frames_between=1, size=64).truth
    np.savez(tmp_path / "k.npz", t_ns=np.arange(4), keypoints=truth, frame="tracker", frame_index=np.arange(4))
    trip = round_trip(truth, tmp_path / "k.npz")
    assert trip.keypoint_mm.max() < 1e-9 and np.abs(trip.joint_rad).max() < 1e-9
    np.testing.assert_allclose(trip.retarget_tracked_mm, trip.retarget_truth_mm)
    assert 5 < trip.retarget_truth_mm.mean() < 30  # a LEAP is not a human hand: the floor is not zero
    assert "the tracker's keypoints are 0.0 mm" in trip.describe()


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
    captured = capsys.readouterr()
    report = json.loads(captured.out.strip().splitlines()[-1])
    assert report["frames"] == 10 and report["tracked"] >= 8  # measured 10 (the hand of before: 7)
    rt = report["round_trip"]
    # what MediaPipe's monocular 3D gives on this render (measured 19.9 mm, the LEAP targets
    # 0.383 rad; before, 30.6 mm and 0.522): a bound on it, not a claim of accuracy on real hands
    assert rt["keypoint_mm"]["mean"] < 25 and rt["joint_rad"]["mean"] < 0.5
    # retargeting alone (measured 15.3 mm) is less than retargeting the tracked keypoints
    assert rt["retarget_mm"]["truth"]["mean"] < 20 < rt["retarget_mm"]["tracked"]["mean"]
    assert "what retargeting alone leaves" in captured.err
    seq = load_keypoints(out)  # the keypoint file teleop and collect read
    assert len(seq) == report["tracked"] and np.isfinite(seq.points).all()


@pytest.mark.slow
@needs_tracker
def test_mediapipe_finds_the_rendered_right_hand_on_other_seeds_and_as_a_right_hand(tmp_path):
    """Three seeded videos (random poses, the camera moved a little) in one tracker run: the
    hand found in at least 27 of the 30 frames (measured 30) as a right hand, in none as a
    left (MediaPipe labels a mirrored image's hands: the tracker mirrors the frame for it)."""
    from tacdex.rig.teleop.mediapipe_hands import track_video

    videos = [render_hand_video(seed=s) for s in (0, 1, 2)]
    frames = np.concatenate([v.frames for v in videos])
    np.savez(tmp_path / "v.npz", frames=frames, t_ns=np.arange(len(frames)) * 33_333_333)
    right = track_video(tmp_path / "v.npz", tmp_path / "right.npz", hand="right")
    assert right["frames"] == 30 and right["tracked"] >= 27
    with pytest.raises(InputError, match="no hand found in 30 frames"):
        track_video(tmp_path / "v.npz", tmp_path / "left.npz", hand="left")
