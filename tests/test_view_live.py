"""`--view OUT.rrd` on the commands that capture (tacdex-log record through the emulator,
tacdex deploy and tacdex teleop on SimRig, tacdex sim play): the live stream written offscreen,
read back, and checked against the log the command wrote and the hand; and the follower's
reading of a log that is still being written, byte by byte, against `read_episode`."""
from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rerun")

import tacdex  # noqa: E402
from tacdex import cli  # noqa: E402
from tacdex.io import read_episode, read_messages  # noqa: E402
from test_driver_pty import HAND, record_until_emulators_done, start_emulator  # noqa: E402
from test_view import HAND_OBJ, ChunkPolicy, check_hand, frames, read_rrd  # noqa: E402


@pytest.fixture(scope="module")
def recorded_live(tmp_path_factory):
    """`tacdex-log record --view OUT.rrd` on both ports of the hand, through the emulator."""
    tmp = tmp_path_factory.mktemp("live_record")
    links = [tmp / "pax0", tmp / "pax1"]
    slow = ("--reader-timeout", "120")  # the recorder and its follower start beside other jobs on a shared machine
    ems = [start_emulator(links[0], 150, 300, seed=3, extra=slow), start_emulator(links[1], 150, 300, seed=4, extra=slow)]
    out, rrd = tmp / "rec.mcap", tmp / "rec_live.rrd"
    em_summaries, summary = record_until_emulators_done(HAND, ems, links, out, extra=["--view", str(rrd)], timeout=180)
    return out, rrd, em_summaries, summary


def test_record_view_shows_every_recorded_frame(recorded_live):
    out, rrd, ems, summary = recorded_live
    # the recorder keeps every block the emulators sent (the follower only reads its file)
    assert summary["blocks_recorded"] == sum(e["blocks_sent"] for e in ems) == 2 * 150 * 4
    ep = read_episode(out, hand=HAND_OBJ)
    got = read_rrd(rrd)
    check_hand(got, len(ep))  # the hand, every taxel and force arrow at every frame of the log
    # the stream's frames are the log's, in order: the normal force of every taxel
    from tacdex.view.scene import hand_frames

    drawn = hand_frames(HAND_OBJ, [], ep.joints, ep.forces)
    net = np.array([r["Scalars:scalars"][3] for r in got["/plots/net_force"]["rows"]])
    np.testing.assert_allclose(net, np.linalg.norm(drawn.net_force, axis=1), rtol=1e-6)
    times = [r["time"] for r in got["/world/hand/taxels"]["rows"]]
    assert times == ep.timestamps.tolist()
    assert "live (tacdex-log record)" in got["/info"]["static"]["TextDocument:text"][0]


def test_the_follower_reads_a_growing_log_as_read_episode_does(recorded_live, tmp_path):
    """The recorder's file handed over in pieces that cut records anywhere: the follower takes
    each record once it is whole, and its pieces add up to `read_episode`'s frames."""
    from tacdex.view.live import McapTail, PieceMaker, feed

    out = recorded_live[0]
    data = out.read_bytes()
    growing = tmp_path / "growing.mcap"
    growing.write_bytes(b"")
    tail, maker = McapTail(growing), PieceMaker("growing.mcap", HAND_OBJ, "test")
    pieces = []
    with open(growing, "ab") as f:
        for start in range(0, len(data), 3001):
            f.write(data[start:start + 3001])
            f.flush()
            feed(tail, maker)
            piece = maker.piece(final=tail.finished)
            if piece is not None:
                pieces.append(piece.episode)
    assert tail.finished and len(pieces) >= 2  # one per closed chunk at least: read while it grew
    ep = read_episode(out, hand=HAND_OBJ)
    np.testing.assert_array_equal(np.concatenate([p.timestamps for p in pieces]), ep.timestamps)
    np.testing.assert_array_equal(np.concatenate([p.forces for p in pieces]), ep.forces)


class ChunkingHold(ChunkPolicy):
    """Holds the first measured pose, sampled in chunks of 3 (what deploy logs as chunks)."""

    def __init__(self):
        super().__init__(lambda obs: np.stack([np.concatenate([obs["arm_pose"], obs["joints"]])] * 3))


def test_deploy_view_shows_the_rollout_and_its_chunks(tmp_path, monkeypatch):
    from tacdex.policy import Policy

    monkeypatch.setattr(Policy, "load", staticmethod(lambda path, seed=0: ChunkingHold()))
    out, rrd = tmp_path / "r.mcap", tmp_path / "r.rrd"
    assert cli.main(["deploy", "--policy", "held", "--rig", "sim", "--task", "assembly", "--max-steps", "7",
                     "--success-hold", "0", "--workspace=-0.3,-0.3,0.05,0.3,0.3,0.4", "--policy-deadline", "5",
                     "--read-deadline", "3", "--max-age", "1", "--no-keys", "--out", str(out), "--view", str(rrd)]) == 0
    ep = read_episode(out)
    assert len(ep) == 7
    got = read_rrd(rrd)
    check_hand(got, 7)
    assert frames(got["/camera/diagonal"]) == list(range(7))
    assert frames(got["/world/hand"]) == list(range(7))  # the measured wrist places the hand
    np.testing.assert_allclose([r["Scalars:scalars"] for r in got["/plots/actions"]["rows"]], ep.actions, rtol=1e-6)
    # a chunk of 3 sampled at steps 0, 3, 6, each drawn on the frames it was meant for (the
    # last one's future frames too: live, they were still to come)
    assert len(list(read_messages(out, ["/action_chunk"]))) == 3
    assert frames(got["/world/action_chunk"]) == [0, 3, 6]
    for k, at in enumerate([0, 3, 6]):
        assert frames(got[f"/plots/action_chunk/{k}"]) == [at, at + 1, at + 2]


def test_teleop_view_shows_each_step(tmp_path):
    rrd = tmp_path / "teleop.rrd"
    assert cli.main(["teleop", "--rig", "sim", "--keypoints", "synthetic", "--steps", "4", "--view", str(rrd)]) == 0
    got = read_rrd(rrd)
    check_hand(got, 4)
    assert {len(r["Scalars:scalars"]) for r in got["/plots/actions"]["rows"]} == {7 + HAND_OBJ.num_joints}
    assert frames(got["/plots/joints"]) == list(range(4))


def test_sim_play_view_shows_each_episode_as_it_is_written(tmp_path):
    out, rrd = tmp_path / "play", tmp_path / "play.rrd"
    assert cli.main(["sim", "play", "--episodes", "2", "--steps", "6", "--camera", "--width", "32", "--height", "24",
                     "--no-progress", "--out", str(out), "--view", str(rrd)]) == 0
    eps = [read_episode(out / f"episode_{i:04d}.mcap") for i in range(2)]
    got = read_rrd(rrd)
    check_hand(got, 12)  # two episodes, one after the other on the `frame` timeline
    assert frames(got["/camera/diagonal"]) == list(range(12))
    np.testing.assert_allclose([r["Scalars:scalars"] for r in got["/plots/joints"]["rows"]],
                               np.concatenate([e.joints for e in eps]), rtol=1e-6)


def test_an_old_log_under_the_same_name_is_not_shown(tmp_path):
    from tacdex.view.live import FollowSpec, LiveView, follow_log

    (tmp_path / "old.mcap").write_bytes(b"\x89MCAP0\r\n")
    spec = FollowSpec("dir", str(tmp_path), since_ns=2**62)  # written before the command started
    done = threading.Event()
    done.set()
    view = LiveView(HAND_OBJ, tmp_path / "x.rrd", "old")
    assert follow_log(spec, view, done, "test") == 0
    view.close()
    assert view.frames == 0 and not (tmp_path / "x.rrd").exists()


def test_bad_view_arguments_are_one_line_errors(tmp_path, monkeypatch, capsys):
    from tacdex import log_cli

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert cli.main(["teleop", "--rig", "sim", "--keypoints", "synthetic", "--steps", "1", "--view"]) == 2
    err = capsys.readouterr().err
    assert "no display" in err and "give --view OUT.rrd" in err
    assert cli.main(["sim", "play", "--episodes", "1", "--out", str(tmp_path), "--view", "x.png"]) == 2
    assert "give an .rrd file" in capsys.readouterr().err
    assert log_cli.split_view_option(["record", "--out", "a.mcap", "--view", "--hand", "h"]) == (
        ["record", "--out", "a.mcap", "--hand", "h"], "")
    assert log_cli.split_view_option(["record", "--view", "v.rrd", "--out", "a.mcap"]) == (
        ["record", "--out", "a.mcap"], "v.rrd")


def test_sim_play_can_write_the_foxglove_scene(tmp_path):
    out = tmp_path / "play"
    assert cli.main(["sim", "play", "--episodes", "1", "--steps", "3", "--no-progress", "--foxglove-scene",
                     "--out", str(out)]) == 0
    got = list(read_messages(out / "episode_0000.mcap", ["/foxglove/taxels"]))
    assert got and {schema for _, schema, _, _ in got} == {"foxglove.SceneUpdate"}
    scenes = [m for _, _, _, m in got]
    assert sum(len(e["spheres"]) for e in scenes[-1]["entities"]) == HAND_OBJ.num_taxels


def test_the_follower_finds_the_files_each_command_writes(tmp_path):
    from tacdex.runstate import temp_path
    from tacdex.view.live import FollowSpec

    split = FollowSpec("split", str(tmp_path / "rec.mcap"))  # tacdex-log record --split-mb / --split-s
    for i in range(2):
        (tmp_path / f"rec_{i:03d}.mcap").write_bytes(b"")
    assert [split.file(i) for i in range(3)] == [tmp_path / "rec_000.mcap", tmp_path / "rec_001.mcap", None]
    log = FollowSpec("file", str(tmp_path / "r.mcap"), writer_pid=4242)  # deploy: its temporary until the end
    assert log.file(0) is None
    temp_path(tmp_path / "r.mcap", pid=4242).write_bytes(b"")
    assert log.file(0) == tmp_path / ".r.mcap.tmp4242" and log.file(1) is None


def test_the_follower_rereads_a_chunk_that_was_open_when_it_read(recorded_live, tmp_path):
    """The mcap writer puts a placeholder length in an open chunk's header and writes over it
    when the chunk closes: a follower that read the placeholder must read those bytes again."""
    import struct

    from tacdex.view.live import McapTail, PieceMaker, feed

    out = recorded_live[0]
    data = out.read_bytes()
    pos = 8  # after the magic: walk the records to the first chunk (opcode 0x06)
    while data[pos] != 0x06:
        pos += 9 + struct.unpack_from("<Q", data, pos + 1)[0]
    length = struct.unpack_from("<Q", data, pos + 1)[0]
    open_chunk = data[:pos + 1] + struct.pack("<Q", McapTail.OPEN_CHUNK_LENGTH) + data[pos + 9:pos + 9 + length // 2]
    growing = tmp_path / "open.mcap"
    growing.write_bytes(open_chunk)
    tail, maker = McapTail(growing), PieceMaker("open.mcap", HAND_OBJ, "test")
    feed(tail, maker)
    assert not tail.finished
    growing.write_bytes(data)  # the chunk closed (its header written over) and the rest followed
    while not tail.finished and feed(tail, maker):
        pass
    assert tail.finished
    piece = maker.piece(final=True)
    np.testing.assert_array_equal(piece.episode.timestamps, read_episode(out, hand=HAND_OBJ).timestamps)
