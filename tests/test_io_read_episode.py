"""tacdex.io.read_episode on files written by tacdex_core.Recorder: alignment rule,
tolerance, missing samples, sensor order; and the files decode with plain mcap + json."""
from __future__ import annotations

import json

import numpy as np
import pytest

import tacdex_core
from tacdex import io

SENSORS = list(io.DEFAULT_SENSORS)
T0 = 1_700_000_000_000_000_000
MS = 1_000_000


def write_episode(path, n=20, tactile_offset_ms=-3.0, drop_sensor_at=None):
    """Joints at 50 Hz, each step's touch `tactile_offset_ms` from its joints (read 3 ms
    before them by default, as the rig reads touch first)."""
    with tacdex_core.Recorder(str(path), sensor_names=SENSORS, metadata={"task": "pick", "seed": "7"}) as r:
        for i in range(n):
            t = T0 + i * 20 * MS  # joints at 50 Hz
            r.write_joints([f"j{k}" for k in range(16)], [i + k / 100 for k in range(16)], t_ns=t)
            r.write_action([float(i), -float(i)], t_ns=t + 1 * MS)
            hand = np.zeros((120, 3), np.int16)
            hand[:, 2] = np.repeat(np.arange(8), 15) * 10 + i  # sensor s has z = 10 s + i
            ts = t + int(tactile_offset_ms * MS)
            if drop_sensor_at is not None and i == drop_sensor_at:
                for s, name in enumerate(SENSORS):
                    if s != 2:
                        r.write_tactile(name, hand[s * 15:(s + 1) * 15], t_ns=ts)
            else:
                r.write_tactile(None, hand, t_ns=ts)
            if i % 2 == 0:
                img = np.full((6, 8, 3), i, np.uint8)
                r.write_image("wrist", img, t_ns=t)
    return path


def test_roundtrip_alignment_nearest_within_tolerance(tmp_path):
    p = write_episode(tmp_path / "ep.mcap")
    ep = io.read_episode(p)
    assert len(ep) == 20 and ep.timeline == "joints"
    assert ep.sensor_names == SENSORS
    assert ep.forces.shape == (20, 120, 3) and ep.forces.dtype == np.int16
    assert ep.force_valid.all()
    for i in range(20):
        np.testing.assert_array_equal(ep.forces[i, :, 2], np.repeat(np.arange(8), 15) * 10 + i)
    np.testing.assert_allclose(ep.joints[:, 0], np.arange(20))
    np.testing.assert_allclose(ep.actions[:, 1], -np.arange(20))
    assert ep.joint_names[:2] == ["j0", "j1"]
    # images at 25 Hz against a 50 Hz timeline with tolerance 10 ms: every other one missing
    assert ep.images["wrist"][0] is not None and ep.images["wrist"][1] is None
    assert ep.image("wrist", 2)[0, 0, 0] == 2
    assert ep.metadata["episode"] == {"task": "pick", "seed": "7"}
    assert ep.tolerance_ns == 10 * MS


def test_outside_tolerance_is_missing(tmp_path):
    p = write_episode(tmp_path / "ep.mcap", tactile_offset_ms=12.0)
    ep = io.read_episode(p)  # default tolerance 10 ms < 12 ms offset ... but 20-12 = 8 ms to the next one
    # nearest tactile to joint i is the block of frame i-1 (8 ms before), within tolerance
    assert ep.force_valid[1:].all()
    np.testing.assert_array_equal(ep.forces[5, :15, 2], np.full(15, 4))
    assert not ep.force_valid[0].any()  # frame 0's nearest is 12 ms away
    ep2 = io.read_episode(p, tolerance_ms=5)
    assert not ep2.force_valid.any()
    assert (ep2.forces == 0).all()


def test_missing_sensor_block_is_flagged(tmp_path):
    p = write_episode(tmp_path / "ep.mcap", drop_sensor_at=4, tactile_offset_ms=0.0)
    ep = io.read_episode(p, tolerance_ms=1)
    assert not ep.force_valid[4, 2] and ep.force_valid[4, 3] and ep.force_valid[3, 2]
    assert (ep.forces[4, 30:45] == 0).all()


def test_tactile_timeline_and_custom_sensor_order(tmp_path):
    p = write_episode(tmp_path / "ep.mcap")
    ep = io.read_episode(p, timeline="tactile")
    assert ep.timeline == "tactile" and len(ep) == 20
    rev = SENSORS[::-1]
    ep2 = io.read_episode(p, hand=rev)
    np.testing.assert_array_equal(ep2.forces[:, :15], ep.forces[:, 105:])
    with pytest.raises(ValueError, match="not among"):
        io.read_episode(p, hand=SENSORS[:4])
    with pytest.raises(FileNotFoundError):
        io.read_episode(tmp_path / "missing.mcap")


def test_plain_mcap_reader_decodes_everything(tmp_path):
    from mcap.reader import make_reader

    p = write_episode(tmp_path / "ep.mcap", n=3)
    seen = {}
    with open(p, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            d = json.loads(message.data)
            assert json.loads(schema.data)["title"] == schema.name
            assert d["timestamp"]["sec"] * 10**9 + d["timestamp"]["nsec"] == message.log_time
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
        stats = reader.get_summary().statistics
    assert seen["/tactile/thumb_tip"] == 3 and seen["/joint_states"] == 3 and seen["/camera/wrist"] == 2
    assert stats.message_count == sum(seen.values())


def test_recorder_split_and_flush(tmp_path):
    base = tmp_path / "split.mcap"
    r = tacdex_core.Recorder(str(base), sensor_names=SENSORS, split_bytes=20_000)
    for i in range(300):
        r.write_tactile(None, np.full((120, 3), i % 100, np.int16), t_ns=T0 + i * MS)
    r.flush()
    s = r.close()
    assert len(s.files) > 1 and s.messages == 2400
    total = 0
    for f in s.files:
        ep = io.read_episode(f)
        total += len(ep)
    assert total == 300


def _write_frames(r, start, n):
    for i in range(start, start + n):
        t = T0 + i * 20 * MS
        r.write_joints([f"j{k}" for k in range(16)], [float(i)] * 16, t_ns=t)
        r.write_tactile(None, np.full((120, 3), i % 100, np.int16), t_ns=t - MS)  # touch read first, as on the rig


def test_killed_recorder_file_reads_to_its_last_chunk_with_a_warning(tmp_path):
    """What a SIGKILL leaves: flushed chunks, no summary, no footer."""
    p = tmp_path / "live.mcap"
    killed = tmp_path / "killed.mcap"
    r = tacdex_core.Recorder(str(p), sensor_names=SENSORS)
    _write_frames(r, 0, 30)
    r.flush()  # the chunk is on the OS, as the 500 ms timer would leave it
    killed.write_bytes(p.read_bytes())
    _write_frames(r, 30, 10)  # after the "kill": not in the copy
    r.close()
    with pytest.warns(UserWarning, match="unfinished.*last complete chunk.*tacdex-log recover"):
        ep = io.read_episode(killed)
    assert len(ep) == 30
    np.testing.assert_allclose(ep.joints[:, 0], np.arange(30))
    assert ep.force_valid.all()


def test_file_cut_short_reads_the_chunks_before_the_cut(tmp_path):
    p = tmp_path / "ep.mcap"
    r = tacdex_core.Recorder(str(p), sensor_names=SENSORS)
    for k in range(4):
        _write_frames(r, 10 * k, 10)
        r.flush()  # four chunks
    r.close()
    data = p.read_bytes()
    whole = len(io.read_episode(p))
    for cut in (len(data) // 3, len(data) // 2, len(data) - 30):
        c = tmp_path / f"cut{cut}.mcap"
        c.write_bytes(data[:cut])
        with pytest.warns(UserWarning, match="unfinished"):
            ep = io.read_episode(c)
        assert 0 < len(ep) <= whole
        assert len(ep) % 10 == 0, "only whole chunks"
        np.testing.assert_allclose(ep.joints[:, 0], np.arange(len(ep)))


@pytest.mark.parametrize("content", [b"hello\n", b"", b"\x89MCAP0\r\n" + bytes(range(256)) * 4])
def test_damaged_or_foreign_files_name_the_fix(tmp_path, content):
    p = tmp_path / "bad.mcap"
    p.write_bytes(content)
    with pytest.raises(ValueError, match="tacdex-log recover"):
        io.read_episode(p)


def test_corrupt_chunk_names_the_fix(tmp_path):
    p = write_episode(tmp_path / "ep.mcap")
    data = bytearray(p.read_bytes())
    data[len(data) // 3] ^= 0x10  # inside a chunk: its CRC no longer matches
    p.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="tacdex-log recover"):
        io.read_episode(p)


def _zero_chunk_index_entry(data: bytes, k: int) -> bytes:
    """`data` with the body of the k-th ChunkIndex record of its summary zeroed (opcode and
    length kept: the summary still parses, and the entry indexes nothing)."""
    import struct

    pos = struct.unpack_from("<Q", data, len(data) - 8 - 20)[0]  # the footer's summary_start
    seen = 0
    while data[pos] != 0x02:  # up to the footer
        n = struct.unpack_from("<Q", data, pos + 1)[0]
        if data[pos] == 0x08:
            if seen == k:
                return data[:pos + 9] + bytes(n) + data[pos + 9 + n:]
            seen += 1
        pos += 9 + n
    raise AssertionError(f"the summary has {seen} chunk index records, not {k + 1}")


def test_a_zeroed_chunk_index_entry_falls_back_to_a_linear_read(tmp_path):
    """Issue 35, item 7: every data chunk intact, one entry of the summary's chunk index
    zeroed: the indexed read misses that chunk's messages, so read_episode reads the file
    again linearly (with a warning naming the counts) instead of returning fewer frames."""
    p = tmp_path / "ep.mcap"
    r = tacdex_core.Recorder(str(p), sensor_names=SENSORS)
    for k in range(20):
        _write_frames(r, 25 * k, 25)
        r.flush()  # twenty chunks of 25 frames
    _write_frames(r, 500, 1)
    r.close()
    assert len(io.read_episode(p)) == 501
    bad = tmp_path / "bad_index.mcap"
    bad.write_bytes(_zero_chunk_index_entry(p.read_bytes(), 3))
    with pytest.warns(UserWarning, match=r"index led to \d+ of the \d+ messages its statistics count.*linear scan"):
        ep = io.read_episode(bad)
    assert len(ep) == 501
    np.testing.assert_allclose(ep.joints[:, 0], np.arange(501))
    assert ep.force_valid.all()
    # read_messages cannot take back what it yielded: it ends with the counts and the fix.
    with pytest.raises(ValueError, match=r"of the \d+ messages its statistics count.*tacdex-log recover"):
        list(io.read_messages(bad))


def _touch_between_steps(path, block_offsets_ms, n=6):
    """Joints at 10 Hz; each sensor's blocks at `block_offsets_ms` from every step's joints
    (z = the block's offset + 100, x = the step), as pads faster than the loop send them."""
    with tacdex_core.Recorder(str(path), sensor_names=SENSORS) as r:
        for i in range(n):
            t = T0 + (i + 1) * 100 * MS
            for off in block_offsets_ms:
                block = np.zeros((120, 3), np.int16)
                block[:, 0], block[:, 2] = i, off + 100
                r.write_tactile(None, block, t_ns=t + off * MS)
            r.write_joints([f"j{k}" for k in range(16)], [float(i)] * 16, t_ns=t)
    return path


def test_touch_is_the_newest_block_at_or_before_the_step_not_the_nearest(tmp_path):
    """Issue 33, touch at full rate: blocks 30 ms and 8 ms before each step's joints and
    5 ms after. The nearest is the one after, which the policy did not have when it read
    its touch; the step gets the one 8 ms before."""
    p = _touch_between_steps(tmp_path / "ep.mcap", (-30, -8, 5))
    ep = io.read_episode(p)
    assert ep.force_valid.all()
    assert (ep.forces[:, :, 2] == 92).all()  # the block at -8 ms, not the nearest (+5 ms: z 105)
    np.testing.assert_array_equal(ep.forces[:, 0, 0], np.arange(6))  # each its own step's
    with pytest.warns(UserWarning, match="stamped after"):
        assert (io.read_episode(p, tolerance_ms=7).forces == 0).all()  # no block within 7 ms before


def test_touch_stamped_after_the_joints_reads_missing_and_says_why(tmp_path):
    """A writer that stamps each step's touch after its joints (3 ms): no block at or before
    the step within the tolerance, so missing, with a warning that names the fix; a wider
    tolerance takes the step before's."""
    p = _touch_between_steps(tmp_path / "ep.mcap", (3,))
    with pytest.warns(UserWarning, match=r"stamped after the instant's tactile read.*tolerance_ms="):
        ep = io.read_episode(p)
    assert not ep.force_valid.any()
    wide = io.read_episode(p, tolerance_ms=100)
    assert not wide.force_valid[0].any() and wide.force_valid[1:].all()
    np.testing.assert_array_equal(wide.forces[1:, 0, 0], np.arange(5))


def test_one_block_a_step_at_the_steps_stamp_reads_as_before(tmp_path):
    """The simulator's logs (one block a step, stamped as the joints): every step its own."""
    p = _touch_between_steps(tmp_path / "ep.mcap", (0,))
    ep = io.read_episode(p)
    assert ep.force_valid.all()
    np.testing.assert_array_equal(ep.forces[:, 0, 0], np.arange(6))
