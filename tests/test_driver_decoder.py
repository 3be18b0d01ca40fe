"""tacdex_core.Gen2Decoder / Gen3Parser / Recorder input checks from Python."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import tacdex
import tacdex_core

PULP_WIRE_OF_LAYOUT = [4, 13, 1, 2, 3, 12, 14, 7, 8, 0, 11, 6, 5, 9, 10]


def block(part: str, group: int, counts: np.ndarray, status: int = 1, trailer=(0, 0)) -> bytes:
    b = bytearray(50)
    b[0] = 0xAA if part == "pulp" else 0xCC
    b[1] = 0xEE if group == 0 else 0xFF
    b[2] = status
    for i in range(15):
        w = PULP_WIRE_OF_LAYOUT[i] if part == "pulp" else i
        x, y, z = (int(v) for v in counts[i])
        b[3 + 3 * w: 6 + 3 * w] = bytes([x & 0xFF, y & 0xFF, z & 0xFF])
    b[48], b[49] = trailer
    return bytes(b)


def frame(rng) -> tuple[bytes, list[np.ndarray]]:
    data, cs = b"", []
    for part, group in [("pulp", 0), ("tip", 0), ("pulp", 1), ("tip", 1)]:
        c = np.stack([rng.integers(-40, 41, 15), rng.integers(-40, 41, 15), rng.integers(0, 170, 15)], 1)
        data += block(part, group, c)
        cs.append(c)
    return data, cs


def test_decodes_layout_order_and_types():
    rng = np.random.default_rng(0)
    data, cs = frame(rng)
    d = tacdex_core.Gen2Decoder()
    out = d.push(data)
    assert [(b.part, b.group) for b in out] == [("pulp", 0), ("tip", 0), ("pulp", 1), ("tip", 1)]
    for b, c in zip(out, cs):
        assert b.counts.dtype == np.int16 and b.counts.shape == (15, 3)
        np.testing.assert_array_equal(b.counts, c)
        assert b.status == 1 and b.trailer == b"\x00\x00"
    assert d.stats().blocks_ok == 4


def test_block_returned_without_waiting_and_invalid_status_counted():
    rng = np.random.default_rng(1)
    data, _ = frame(rng)
    d = tacdex_core.Gen2Decoder()
    assert len(d.push(data[:50])) == 1
    bad = bytearray(data[50:100])
    bad[2] = 0x00
    assert d.push(bytes(bad)) == []
    assert d.stats().invalid_status == 1
    assert len(d.push(bytearray(data[100:]))) == 2


def test_truncated_then_next_header_costs_only_truncated():
    rng = np.random.default_rng(2)
    data, _ = frame(rng)
    d = tacdex_core.Gen2Decoder()
    out = d.push(data[:30] + data[50:]) + d.reset()
    assert len(out) == 3
    assert d.stats().bad_length == 1


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(1, 97), min_size=0, max_size=40), st.integers(0, 2**32 - 1))
def test_any_chunking_same_blocks(cuts, seed):
    rng = np.random.default_rng(seed)
    data = b"".join(frame(rng)[0] for _ in range(3))
    ref = tacdex_core.Gen2Decoder().push(data)
    d = tacdex_core.Gen2Decoder()
    got, pos = [], 0
    for c in cuts:
        got += d.push(data[pos:pos + c])
        pos += c
    got += d.push(data[pos:]) + d.reset()
    assert len(got) == len(ref) == 12
    for a, b in zip(got, ref):
        np.testing.assert_array_equal(a.counts, b.counts)


@settings(max_examples=60, deadline=None)
@given(st.binary(max_size=3000))
def test_arbitrary_bytes_never_raise(data):
    d = tacdex_core.Gen2Decoder()
    out = d.push(data) + d.flush() + d.reset()
    assert len(out) * 50 <= len(data)
    s = d.stats()
    assert s.bytes_in == len(data)


def test_bad_input_is_value_error(tmp_path):
    d = tacdex_core.Gen2Decoder()
    with pytest.raises(ValueError, match="bytes"):
        d.push("not bytes")
    with pytest.raises(ValueError, match="taxels"):
        tacdex_core.Gen3Parser(0)
    r = tacdex_core.Recorder(str(tmp_path / "x.mcap"), sensor_names=["a_tip", "b_pulp"])
    with pytest.raises(ValueError, match="integer dtype"):
        r.write_tactile("a_tip", np.zeros((15, 3), np.float32))
    with pytest.raises(ValueError, match=r"\(15, 3\)"):
        r.write_tactile("a_tip", np.zeros((14, 3), np.int16))
    with pytest.raises(ValueError, match="unknown sensor"):
        r.write_tactile("zz", np.zeros((15, 3), np.int16))
    with pytest.raises(ValueError, match=r"\(30, 3\)"):
        r.write_tactile(None, np.zeros((120, 3), np.int16))
    with pytest.raises(ValueError, match="int16"):
        r.write_tactile("a_tip", np.full((15, 3), 40000, np.int32))
    with pytest.raises(ValueError, match="'j1'"):
        r.write_joints(["j0", "j1"], [0.0, float("nan")])
    with pytest.raises(ValueError, match="2 joint names but 1"):
        r.write_joints(["j0", "j1"], [0.0])
    with pytest.raises(ValueError, match="t_ns"):
        r.write_action([1.0], t_ns=-5)
    with pytest.raises(ValueError, match="JPEG nor PNG"):
        r.write_image("cam", b"hello")
    with pytest.raises(ValueError, match="uint8"):
        r.write_image("cam", np.zeros((4, 4, 3), np.float32))
    r.close()
    with pytest.raises(ValueError, match="closed"):
        r.write_action([1.0])
    with pytest.raises(FileNotFoundError, match="nope"):  # its directory is missing
        tacdex_core.Recorder(str(tmp_path / "nope" / "x.mcap"))
    with pytest.raises(OSError, match="does-not-exist"):
        tacdex_core.PortReader(str(tmp_path / "does-not-exist"))


def test_gen3_request_and_parser():
    r = tacdex_core.gen3_read_request(1, 15)
    assert r[:2] == b"\x55\xaa" and r[6] == 0xFB and (sum(r) & 0xFF) == 0
    payload = bytes(range(45))
    resp = b"\xaa\x55" + (54).to_bytes(2, "little") + bytes([1, 0, 0xFB, 0x0E, 0x04, 0, 0]) + (45).to_bytes(2, "little") + b"\x00" + payload
    p = tacdex_core.Gen3Parser(15)
    out = p.push(b"\x01\x02" + resp[:10]) + p.push(resp[10:])
    assert len(out) == 1 and out[0].shape == (15, 3)
    assert out[0][1].tolist() == [3, 4, 5]
    assert p.stats().bytes_skipped == 2


def test_names_exported():
    for n in ["Gen2Decoder", "Recorder", "PortReader", "Gen3Parser", "log_main", "Gen2Block", "StampedBlock", "Gen2Stats",
              "Gen3Stats", "PortStats", "RecorderSummary", "HandWiring"]:
        assert n in tacdex_core.__all__


def test_results_are_frozen_typed_records(tmp_path):
    rng = np.random.default_rng(3)
    data, cs = frame(rng)
    d = tacdex_core.Gen2Decoder()
    b = d.push(data)[1]
    assert isinstance(b, tacdex_core.Gen2Block) and (b.part, b.group, b.status) == ("tip", 0, 1)
    assert repr(b).startswith("Gen2Block(part='tip', group=0, status=1, counts=array(")
    with pytest.raises(AttributeError):
        b.status = 0
    with pytest.raises(ValueError, match="read-only"):
        b.counts[0, 0] = 1
    s = d.stats()
    assert isinstance(s, tacdex_core.Gen2Stats) and s == d.stats() and s.blocks_ok == 4
    assert repr(s) == f"Gen2Stats(bytes_in={len(data)}, blocks_ok=4, bytes_skipped=0, resyncs=0, invalid_status=0, bad_length=0)"
    assert repr(tacdex_core.Gen3Parser(15).stats()).startswith("Gen3Stats(bytes_in=0, responses_ok=0,")

    block = tacdex_core.StampedBlock("pulp", 1, cs[0], 123, seq=4, port=2)
    assert (block.part, block.group, block.mono_ns, block.seq, block.port, block.status, block.trailer) == \
        ("pulp", 1, 123, 4, 2, 1, b"")
    np.testing.assert_array_equal(block.counts, cs[0])
    assert block.counts.dtype == np.int16 and not block.counts.flags.writeable
    with pytest.raises(ValueError, match="'tip' or 'pulp'"):
        tacdex_core.StampedBlock("palm", 0, cs[0], 0)
    with pytest.raises(ValueError, match=r"\(taxels, 3\)"):
        tacdex_core.StampedBlock("tip", 0, np.zeros(15, np.int16), 0)

    r = tacdex_core.Recorder(str(tmp_path / "x.mcap"), sensor_names=["a_tip"])
    r.write_tactile("a_tip", cs[1], t_ns=5)
    summary = r.close()
    assert isinstance(summary, tacdex_core.RecorderSummary)
    assert (summary.files, summary.messages, summary.per_topic, summary.first_ns, summary.last_ns, summary.dropped,
            summary.error) == ([str(tmp_path / "x.mcap")], 1, {"/tactile/a_tip": 1}, 5, 5, 0, None)
    assert repr(summary).startswith("RecorderSummary(files=[")

    w = tacdex.load_hand("leap_paxini").wiring
    assert isinstance(w, tacdex_core.HandWiring) and w.profile == "gen2" and len(w.ports) == 2 and w.gen3 == []
    assert w.ports[0] == ["thumb_pulp", "thumb_tip", "index_pulp", "index_tip"]
    assert repr(w).startswith("HandWiring(profile='gen2', baud=")

