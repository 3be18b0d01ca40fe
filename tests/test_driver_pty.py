"""End to end through the emulator on a pty: `tacdex-log emulate` + `tacdex-log record`
(the installed console script, i.e. the real Rust CLI), files read back with the PyPI
`mcap` library and json only."""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

mcap_reader = pytest.importorskip("mcap.reader")

ROOT = Path(__file__).resolve().parents[1]
HAND = ROOT / "python/tacdex/assets/hands/leap_paxini.toml"
PORT_SENSORS = [
    ["thumb_pulp", "thumb_tip", "index_pulp", "index_tip"],
    ["middle_pulp", "middle_tip", "ring_pulp", "ring_tip"],
]


def tacdex_log() -> list[str]:
    if os.environ.get("TACDEX_LOG"):  # e.g. target/release/tacdex-log while developing
        return [os.environ["TACDEX_LOG"]]
    exe = Path(sys.executable).with_name("tacdex-log")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("tacdex-log")
    if found:
        return [found]
    return [sys.executable, "-m", "tacdex.log_cli"]


def hand_file(tmp_path: Path) -> Path:
    if HAND.exists():
        return HAND
    p = tmp_path / "hand.toml"
    p.write_text('name = "leap"\n' + "".join(
        f'[[sensors]]\nname = "{n}"\n' for n in
        ["thumb_tip", "thumb_pulp", "index_tip", "index_pulp", "middle_tip", "middle_pulp", "ring_tip", "ring_pulp"]))
    return p


def start_emulator(link: Path, frames: int, rate: float, faults: str = "", seed: int = 0, extra=()):
    return subprocess.Popen(
        [*tacdex_log(), "emulate", "--link", str(link), "--rate", str(rate), "--frames", str(frames),
         "--faults", faults, "--seed", str(seed), *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_link(link: Path, timeout=20.0):
    t0 = time.time()
    while not link.exists():
        if time.time() - t0 > timeout:
            raise TimeoutError(f"emulator did not create {link}")
        time.sleep(0.02)


def start_record(hand: Path, links, out: Path, duration=None, extra=()):
    cmd = [*tacdex_log(), "record", "--hand", str(hand), "--out", str(out)]
    for link in links:
        cmd += ["--port", str(link)]
    if duration is not None:
        cmd += ["--duration", str(duration)]
    return subprocess.Popen([*cmd, *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def record_until_emulators_done(hand: Path, em_ps: list[subprocess.Popen], links, out: Path, sig=signal.SIGINT,
                                timeout=60, extra=()):
    """Record `links` until every emulator exits, then stop the recorder with `sig`; the
    emulators' summaries (in `em_ps` order) and the recorder's. `extra`: more record options."""
    for link in links:
        wait_link(link)
    rec = start_record(hand, links, out, extra=extra)
    try:
        ems = [finish(e, timeout=timeout) for e in em_ps]
    except BaseException:
        rec.kill()  # an emulator that failed leaves a recorder that would wait forever
        raise
    time.sleep(0.3)
    rec.send_signal(sig)
    return ems, finish(rec, timeout=timeout)


def finish(p: subprocess.Popen, timeout=60):
    out, err = p.communicate(timeout=timeout)
    assert p.returncode == 0, f"rc={p.returncode}\nstdout={out}\nstderr={err}"
    return json.loads(out)


def tactile_messages(path: Path):
    """topic -> list of decoded messages, in file order, using only mcap + json."""
    got: dict[str, list] = {}
    with open(path, "rb") as f:
        for schema, channel, message in mcap_reader.make_reader(f).iter_messages(log_time_order=False):
            if channel.topic.startswith("/tactile/"):
                assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
                got.setdefault(channel.topic[len("/tactile/"):], []).append(json.loads(message.data))
    return got


def expected_per_sensor(em: dict, port: int):
    """sensor -> list of trailer ids of the blocks the emulator sent uncorrupted, in order."""
    bad = set(em["corrupted_blocks"])
    exp: dict[str, list] = {s: [] for s in PORT_SENSORS[port]}
    for idx in range(em["blocks_sent"]):
        if idx not in bad:
            exp[PORT_SENSORS[port][idx % 4]].append([idx & 0x7F, (idx >> 7) & 0x7F])
    return exp


def test_faults_every_uncorrupted_block_recorded_in_order(tmp_path):
    hand = hand_file(tmp_path)
    links = [tmp_path / "pax0", tmp_path / "pax1"]
    faults = "garbage=0.05,flip=0.02,truncate=0.03,status=0.02,pause=0.005"
    ems = [start_emulator(links[0], 1500, 500, faults, seed=11), start_emulator(links[1], 1500, 500, faults, seed=12)]
    out = tmp_path / "rec.mcap"
    em, summary = record_until_emulators_done(hand, ems, links, out)
    got = tactile_messages(out)
    assert sum(e["blocks_corrupted"] for e in em) > 0, "the faults must have damaged something"
    total_expected = sum(e["blocks_sent"] - e["blocks_corrupted"] for e in em)
    assert summary["blocks_recorded"] == total_expected
    assert sum(len(v) for v in got.values()) == total_expected
    for port in (0, 1):
        for sensor, ids in expected_per_sensor(em[port], port).items():
            assert [m["trailer"] for m in got[sensor]] == ids, sensor
            assert summary["per_sensor"][sensor] == len(ids)
            seqs = [m["seq"] for m in got[sensor]]
            assert seqs == sorted(seqs)
            assert all(len(m["counts"]) == 45 for m in got[sensor])
            assert all(m["status"] == 1 and m["port"] == port for m in got[sensor])
    # every corrupted block is accounted for by a decoder counter
    errs = summary["errors"]
    assert errs["invalid_status"] + errs["bad_length"] > 0
    assert summary["resyncs"] > 0
    assert summary["reconnects"] == 0
    assert summary["first_ns"] <= summary["last_ns"]


def test_pulled_cable_counts_one_reconnect(tmp_path):
    hand = hand_file(tmp_path)
    link = tmp_path / "pax0"
    em_p = start_emulator(link, 600, 300, seed=3, extra=["--disconnect-at", "300"])
    out = tmp_path / "rec.mcap"
    (em,), summary = record_until_emulators_done(hand, [em_p], [link], out, signal.SIGTERM)
    assert em["disconnects"] == 1
    assert summary["reconnects"] == 1
    assert summary["blocks_recorded"] == em["blocks_sent"] == 2400
    got = tactile_messages(out)
    for sensor, ids in expected_per_sensor(em, 0).items():
        assert [m["trailer"] for m in got[sensor]] == ids
    kinds = []
    with open(out, "rb") as f:
        for _s, ch, msg in mcap_reader.make_reader(f).iter_messages(topics=["/driver/events"]):
            kinds.append(json.loads(msg.data)["kind"])
    assert kinds[:3] == ["open", "disconnect", "reconnect"]


def test_one_port_recording_reads_without_hand(tmp_path):
    """`tacdex-log record` with one port of the 2-port hand: the recording names all 8
    sensors, 4 have messages; read_episode sizes the other 4 from the hand it names."""
    import warnings

    import numpy as np

    import tacdex
    from tacdex import io

    link = tmp_path / "pax0"
    em_p = start_emulator(link, 50, 500, seed=7)
    out = tmp_path / "one_port.mcap"
    record_until_emulators_done(HAND, [em_p], [link], out)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the recording's own (shipped) hand: nothing to warn about
        ep = io.read_episode(out)
    names = ep.sensor_names
    assert names == list(io.DEFAULT_SENSORS) and ep.forces.shape[1] == 120
    on_port = [names.index(n) for n in PORT_SENSORS[0]]
    off_port = [names.index(n) for n in PORT_SENSORS[1]]
    assert ep.force_valid[:, on_port].any(axis=0).all() and not ep.force_valid[:, off_port].any()
    assert not ep.forces[:, 60:].any()  # the unrecorded port's taxels: zero counts, flagged missing

    # A lab's own description with the shipped sensors, under another name: the shipped
    # hand's sizes, with a warning that says so.
    lab = tmp_path / "lab_hand.toml"
    lab.write_text(HAND.read_text().replace('name = "leap_paxini"', 'name = "lab_hand"', 1))
    link = tmp_path / "pax1"
    em_p = start_emulator(link, 20, 500, seed=8)
    out = tmp_path / "lab.mcap"
    record_until_emulators_done(lab, [em_p], [link], out)
    with pytest.warns(UserWarning, match="hand 'lab_hand', which is not shipped.*'leap_paxini'.*pass hand="):
        ep = io.read_episode(out)
    assert ep.forces.shape[1] == 120 and ep.force_valid[:, on_port].any()
    assert np.array_equal(io.read_episode(out, hand=tacdex.load_hand()).forces, ep.forces)


def blocks_per_port(got: dict) -> dict:
    """port -> its messages (of every sensor) in the reader's order (`seq`)."""
    ports: dict[int, list] = {}
    for msgs in got.values():
        for m in msgs:
            ports.setdefault(m["port"], []).append(m)
    return {p: sorted(ms, key=lambda m: m["seq"]) for p, ms in ports.items()}


def global_indices(msgs) -> list[int]:
    """The emulator's send index of each block, from its trailer (the index in two 7-bit
    bytes, so modulo 2**14), unwrapped along the reader's order: a step back of more than
    2**13 is a wrap; a smaller one (a block repeated or out of order) stays a step back."""
    out, base, prev = [], 0, 0
    for m in msgs:
        low = m["trailer"][0] | (m["trailer"][1] << 7)
        if low < prev - (1 << 13):
            base += 1 << 14
        prev = low
        out.append(base + low)
    return out


def test_two_ports_half_a_minute_with_faults_and_pulled_cables(tmp_path):
    """The 10-minute capture test's fast version (`make test`, ~30 s): two ports at 1 kHz for 20 s,
    every emulator fault that damages bytes, and pulled cables (two on port 0, one on
    port 1). Every block the emulator sent is in the log exactly once, in order, on its own
    port and sensor, unless the emulator reports it corrupted or the bytes it was sent in
    never reached the reader across a pulled cable; timestamps rise."""
    hand = hand_file(tmp_path)
    links = [tmp_path / "pax0", tmp_path / "pax1"]
    frames, rate = 20_000, 1000
    faults = "garbage=0.02,flip=0.005,truncate=0.005,status=0.005,pause=0.0005"
    pulls = [[5_000, 13_000], [9_000]]
    ems = [start_emulator(link, frames, rate, faults, seed=41 + port,
                          extra=[a for f in pulls[port] for a in ("--disconnect-at", str(f))])
           for port, link in enumerate(links)]
    out = tmp_path / "rec.mcap"
    em, summary = record_until_emulators_done(hand, ems, links, out, timeout=180)
    ports = blocks_per_port(tactile_messages(out))
    assert sorted(ports) == [0, 1]
    assert summary["reconnects"] == sum(len(p) for p in pulls)
    for port in (0, 1):
        e, stats, msgs = em[port], summary["ports"][port], ports[port]
        assert e["frames_sent"] == frames and e["disconnects"] == len(pulls[port]) == stats["reconnects"]
        assert e["blocks_corrupted"] > 0 and e["faults"]["garbage"] > 0, "the faults must have damaged something"
        assert [m["seq"] for m in msgs] == list(range(len(msgs))) == list(range(stats["blocks"]))
        mono = [m["mono_ns"] for m in msgs]
        assert all(a <= b for a, b in zip(mono, mono[1:])), f"port {port}: mono_ns goes back"
        idx = global_indices(msgs)
        assert all(a < b for a, b in zip(idx, idx[1:])), f"port {port}: a block twice or out of order"
        corrupted = set(e["corrupted_blocks"])
        assert not corrupted & set(idx), f"port {port}: a corrupted block was recorded"
        assert idx[-1] < e["blocks_sent"]
        assert all(m["sensor"] == PORT_SENSORS[port][i % 4] and m["port"] == port and m["status"] == 1
                   and len(m["counts"]) == 45 for m, i in zip(msgs, idx))
        # What did not arrive: only bytes the reader never read, the last ones before a pulled
        # cable (the emulator waits 150 ms for the reader to drain the pty before closing it;
        # a reader starved longer loses what was left unread).
        missing = sorted(set(range(e["blocks_sent"])) - corrupted - set(idx))
        lost_bytes = e["bytes_sent"] - stats["bytes"]
        assert lost_bytes >= 0
        if lost_bytes == 0:
            assert not missing, f"port {port}: {len(missing)} blocks lost with every byte read"
        else:
            assert len(missing) <= lost_bytes // 50 + len(pulls[port]), (port, len(missing), lost_bytes)
            for i in missing:
                pull = min((4 * f for f in pulls[port] if 4 * f > i), default=None)  # the first block after the pull
                assert pull is not None and set(range(i, pull)) - corrupted <= set(missing), \
                    f"port {port}: block {i} lost, not in the tail before a pull"
    assert summary["blocks_recorded"] == sum(len(ms) for ms in ports.values())
    assert sum(summary["per_sensor"].values()) == summary["blocks_recorded"]


def endless_recording(tmp_path, rate, seed):
    """An emulator that outlives the test, and a recorder on it (no duration)."""
    link = tmp_path / "pax0"
    em_p = start_emulator(link, 100000, rate, seed=seed)
    wait_link(link)
    out = tmp_path / "rec.mcap"
    return em_p, start_record(hand_file(tmp_path), [link], out), out


def test_sigint_gives_complete_file(tmp_path):
    em_p, rec, out = endless_recording(tmp_path, 200, 5)
    time.sleep(1.5)
    rec.send_signal(signal.SIGINT)
    summary = finish(rec)
    em_p.kill()
    em_p.wait()
    assert summary["stopped_by"] == "signal"
    assert summary["blocks_recorded"] > 200
    with open(out, "rb") as f:
        reader = mcap_reader.make_reader(f)
        s = reader.get_summary()
        assert s is not None and s.statistics is not None, "finished file has a summary"
        n = sum(1 for _ in reader.iter_messages(topics=[f"/tactile/{x}" for x in PORT_SENSORS[0]]))
        names = [m.name for m in reader.iter_metadata()]
    assert n == summary["blocks_recorded"]
    assert "tacdex.stats" in names and "tacdex.recording" in names


def test_sigkill_then_recover_keeps_all_but_last_second(tmp_path):
    em_p, rec, out = endless_recording(tmp_path, 300, 6)
    time.sleep(2.5)
    kill_ns = time.time_ns()
    rec.send_signal(signal.SIGKILL)
    rec.wait()
    em_p.kill()
    em_p.wait()
    # killed: no summary, the PyPI reader can't index it
    fixed = tmp_path / "fixed.mcap"
    r = subprocess.run([*tacdex_log(), "recover", str(out), str(fixed)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    rs = json.loads(r.stdout)
    assert rs["truncated"] is True
    times = {}
    with open(fixed, "rb") as f:
        reader = mcap_reader.make_reader(f)
        assert reader.get_summary() is not None
        for _s, ch, msg in reader.iter_messages():
            if ch.topic.startswith("/tactile/"):
                d = json.loads(msg.data)
                times.setdefault(ch.topic, []).append((msg.log_time, d["seq"]))
    assert set(times) == {f"/tactile/{x}" for x in PORT_SENSORS[0]}
    # the port's per-block sequence must be gap-free up to the last recovered block, and
    # that block must be less than one second older than the kill
    seqs = sorted(s for v in times.values() for _, s in v)
    assert seqs == list(range(len(seqs)))
    last = max(t for v in times.values() for t, _ in v)
    assert kill_ns - last < 1_000_000_000, (kill_ns - last) / 1e9
    assert rs["messages"] >= len(seqs)


def test_missing_port_is_a_clear_error(tmp_path):
    hand = hand_file(tmp_path)
    r = subprocess.run([*tacdex_log(), "record", "--hand", str(hand), "--port", str(tmp_path / "nope"),
                        "--out", str(tmp_path / "x.mcap"), "--duration", "1"], capture_output=True, text=True, timeout=60)
    assert r.returncode != 0
    assert str(tmp_path / "nope") in r.stderr
    assert "plugged" in r.stderr or "exist" in r.stderr


def test_port_reader_keeps_every_block_in_order(tmp_path):
    # latency is a speed figure: benches/driver.py measures it (p50/p99 beside the target); a
    # bound here failed on a quiet 2-core machine 1 run in 4 (p99 39 ms against 20)
    import numpy as np
    import tacdex_core

    link = tmp_path / "pax0"
    em_p = start_emulator(link, 300, 200, seed=7)
    wait_link(link)
    arrivals = []
    with tacdex_core.PortReader(str(link)) as pr:
        t0 = time.time()
        while len(arrivals) < 1200 and time.time() - t0 < 20:
            arrivals.extend(pr.read(0.5))
        ev = pr.events()
        stats = pr.stats()
    em = finish(em_p)
    assert len(arrivals) == em["blocks_sent"] == 1200
    assert [b.seq for b in arrivals] == list(range(1200))
    assert arrivals[0].counts.shape == (15, 3) and arrivals[0].counts.dtype == np.int16
    assert ev[0][0] == "open"
    assert isinstance(stats, tacdex_core.PortStats) and stats.path == str(link) and stats.blocks == 1200
    assert stats.gen2.blocks_ok == 1200 and stats.gen3 == tacdex_core.Gen3Parser(15).stats()


@pytest.mark.slow
def test_ten_minutes_two_ports_1khz_zero_loss(tmp_path):
    hand = hand_file(tmp_path)
    links = [tmp_path / "pax0", tmp_path / "pax1"]
    frames = 600_000
    ems = [start_emulator(links[0], frames, 1000, seed=21), start_emulator(links[1], frames, 1000, seed=22)]
    for link in links:
        wait_link(link)
    out = tmp_path / "long.mcap"
    rec = start_record(hand, links, out)
    em = [finish(e, timeout=900) for e in ems]
    time.sleep(0.5)
    rec.send_signal(signal.SIGINT)
    summary = finish(rec, timeout=120)
    assert summary["blocks_recorded"] == sum(e["blocks_sent"] for e in em) == 2 * 4 * frames
    # The emulators close their ptys when done while the recorder is still reading, which
    # counts as read errors; every block had arrived by then (asserted above). Nothing
    # may have been dropped by the decoder.
    decode_errors = {k: v for k, v in summary["errors"].items() if k != "read_errors"}
    assert all(v == 0 for v in decode_errors.values()), summary["errors"]
    assert summary["errors"].get("read_errors", 0) <= len(links), summary["errors"]


def test_gen3_request_response_recording(tmp_path):
    hand = tmp_path / "g3.toml"
    # a complete description (tactile_core's parser checks all of it; tacdex-log opens no URDF)
    hand.write_text('name = "g3"\nurdf = "g3.urdf"\nbase_link = "palm"\njoint_order = []\n'
                    '[[sensors]]\nname = "thumb_tip"\ntype = "pad"\nlink = "palm"\norigin = [0, 0, 0]\n'
                    '[sensor_types.pad]\ntaxels = [[0, 0, 0]]\nforce_axes = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\n'
                    'force_divisor = 50.0\ngrid = [[0, 0]]\n'
                    '[driver]\nprofile = "gen3"\ngen3 = [ { address = 1, taxels = 15 } ]\n')
    link = tmp_path / "g3"
    em_p = subprocess.Popen([*tacdex_log(), "emulate", "--profile", "gen3", "--link", str(link), "--frames", "100"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out = tmp_path / "g3.mcap"
    (em,), summary = record_until_emulators_done(hand, [em_p], [link], out)
    assert em["blocks_sent"] == 100
    assert summary["per_sensor"] == {"thumb_tip": 100}
    got = tactile_messages(out)
    assert len(got["thumb_tip"]) == 100 and all(len(m["counts"]) == 45 for m in got["thumb_tip"])
