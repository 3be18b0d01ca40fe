"""Damaged logs through the tools a user reaches for (issue 35): a seeded set of damaged
copies of a recording, each given to `tacdex-log info` and `tacdex-log recover` as
subprocesses and to `tacdex.io.read_episode` in this process. No tool may die of a signal
or print a traceback; a command either succeeds or ends in one line that names the file;
read_episode returns, warns, or raises one of the project's typed errors, and never returns
fewer frames than the file holds without a warning. The Rust test
`seeded_mutants_keep_every_intact_chunk` (crates/tacdex_log/tests/mcap_corruption.rs)
checks what `recover` keeps, over many more mutants."""
from __future__ import annotations

import json
import os
import random
import struct
import subprocess
import threading
import traceback
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

import tacdex_core
from tacdex import io
from tacdex.errors import TacdexError
from test_driver_pty import tacdex_log

SEED = 35
MUTANTS = 60
SENSORS = list(io.DEFAULT_SENSORS)
T0 = 1_700_000_000_000_000_000
MS = 1_000_000
# Far longer than any of these calls takes: past it, the call is taken as a hang.
DEADLINE_S = 60
TRACEBACK = "Traceback (most recent call last)"


def _record(path: Path) -> Path:
    """Sixteen chunks of ten frames: joints, an action, the hand's tactile blocks, and a
    camera frame every other one."""
    with tacdex_core.Recorder(str(path), sensor_names=SENSORS, metadata={"task": "mutants"}) as r:
        for k in range(16):
            for i in range(10 * k, 10 * k + 10):
                t = T0 + i * 20 * MS
                r.write_joints([f"j{j}" for j in range(16)], [i + j / 100 for j in range(16)], t_ns=t)
                r.write_action([float(i), -float(i)], t_ns=t)
                r.write_tactile(None, np.full((120, 3), i % 100, np.int16), t_ns=t - MS)  # touch read first
                if i % 2 == 0:
                    r.write_image("wrist", np.full((6, 8, 3), i % 256, np.uint8), t_ns=t)
            r.flush()  # closes the chunk
    return path


def _records(data: bytes) -> list[tuple[int, int, int]]:
    """(opcode, start, end) of each top-level record of an intact file."""
    out, pos = [], 8
    while pos + 9 <= len(data) - 8:
        n = struct.unpack_from("<Q", data, pos + 1)[0]
        out.append((data[pos], pos, pos + 9 + n))
        pos += 9 + n
    return out


def _mutate(data: bytes, records, rng: random.Random) -> tuple[str, bytes]:
    """One damaged copy of `data` (the kinds of the Rust test's `mutate`), and what was done."""
    n = len(data)
    m = bytearray(data)
    op, start, end = rng.choice(records)
    chunk = rng.choice([(s, e) for o, s, e in records if o == 0x06])
    boundary = rng.choice(records)[1]
    at, bit, length = rng.randrange(n), rng.randrange(8), 1 + min(rng.randrange(4096), rng.randrange(4096))
    kind = rng.randrange(11)
    if kind == 0:
        m[at] ^= 1 << bit
        return f"bit {bit} of byte {at}", bytes(m)
    if kind == 1:
        b = start + 1 + rng.randrange(8)
        m[b] ^= 1 << bit
        return f"bit {bit} of the length of record {op:#04x} at {start}", bytes(m)
    if kind == 2:
        m[start] ^= 1 << bit
        return f"bit {bit} of the opcode {op:#04x} at {start}", bytes(m)
    if kind == 3:
        cut = rng.randrange(1, n) if rng.random() < 0.5 else min(max(boundary + rng.randrange(-8, 8), 1), n - 1)
        return f"cut to {cut} bytes", bytes(m[:cut])
    if kind == 4:
        m[at:at + length] = bytes(len(m[at:at + length]))
        return f"bytes {at}..{at + length} zeroed", bytes(m)
    if kind == 5:
        frm = rng.randrange(n)
        stale = rng.choice([rng.randbytes(length), data[chunk[0]:chunk[0] + min(length, chunk[1] - chunk[0] - 1)],
                            data[frm:frm + length]])
        where = rng.choice([at, boundary])
        return f"{len(stale)} stale bytes inserted at {where}", bytes(m[:where] + stale + m[where:])
    if kind == 6:
        return f"the chunk at {chunk[0]} again at {boundary}", bytes(m[:boundary] + data[chunk[0]:chunk[1]] + m[boundary:])
    if kind == 7:
        return f"the chunk at {chunk[0]} removed", bytes(m[:chunk[0]] + m[chunk[1]:])
    if kind == 8:
        index = [(s, e) for o, s, e in records if o == 0x08]
        first = rng.randrange(len(index))
        whole = rng.random() < 0.5
        for s, e in index[first:first + 1 + rng.randrange(4)]:
            s = s if whole else s + 9
            m[s:e] = bytes(e - s)
        return f"chunk index entries from {first} zeroed ({'whole records' if whole else 'bodies'})", bytes(m)
    if kind == 9:
        k = 1 + rng.randrange(64)
        m[:k] = bytes(k)
        return f"bytes 0..{k} zeroed", bytes(m)
    for _ in range(2 + rng.randrange(7)):
        m[min(at + rng.randrange(64), n - 1)] ^= 1 << rng.randrange(8)
    return f"a burst of flips in bytes {at}..{at + 64}", bytes(m)


def _tacdex_log(*args: str) -> subprocess.CompletedProcess:
    """The command's ending; returncode None: it gave no answer within the deadline."""
    try:
        return subprocess.run([*tacdex_log(), *args], capture_output=True, text=True, timeout=DEADLINE_S,
                              env={**os.environ, "RUST_BACKTRACE": "0"})
    except subprocess.TimeoutExpired as e:
        return subprocess.CompletedProcess(e.cmd, None, "", "")


def _command_problems(name: str, p: subprocess.CompletedProcess, path: Path) -> list[str]:
    """What is wrong with how a command ended, as a user sees it."""
    err = p.stderr.strip()
    if p.returncode is None:
        return [f"{name}: no answer within {DEADLINE_S} s (a hang)"]
    if p.returncode < 0:
        return [f"{name}: killed by signal {-p.returncode}"]
    if TRACEBACK in err or "panicked" in err:
        return [f"{name}: {err[-2000:]}"]
    if p.returncode == 0:
        try:
            json.loads(p.stdout)
        except ValueError:
            return [f"{name}: exit 0 without its JSON summary: {p.stdout[-500:]!r}"]
        return []
    lines = err.splitlines()
    if len(lines) != 1 or not lines[0].startswith("tacdex-log: error: ") or str(path) not in lines[0]:
        return [f"{name}: exit {p.returncode} without a one-line error naming the file: {err[-1000:]!r}"]
    return []


def _run_tools(mutant: Path) -> tuple[subprocess.CompletedProcess, subprocess.CompletedProcess]:
    return _tacdex_log("info", str(mutant)), _tacdex_log("recover", str(mutant), str(mutant.with_suffix(".fixed.mcap")))


def _read(path: Path):
    """read_episode(path) under a deadline: the episode or None, the exception or None, the
    warnings' messages, and the exception's traceback."""
    out: dict = {}

    def call():
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                out["episode"] = io.read_episode(path)
            except BaseException as e:  # judged by the caller, with its traceback
                out["error"] = e
                out["trace"] = traceback.format_exc()
        out["warnings"] = [str(w.message) for w in caught]

    # A daemon thread: one that hangs fails the test, and does not keep pytest from exiting.
    t = threading.Thread(target=call, daemon=True)
    t.start()
    t.join(DEADLINE_S)
    if t.is_alive():
        raise AssertionError(f"read_episode({path}): no answer within {DEADLINE_S} s (a hang)")
    return out.get("episode"), out.get("error"), out.get("warnings", []), out.get("trace", "")


def _episode_problems(name: str, path: Path, whole) -> list[str]:
    ep, error, caught, trace = _read(path)
    if error is not None:
        return [] if isinstance(error, TacdexError) else [f"{name}: an untyped {type(error).__name__}: {trace[-2000:]}"]
    if caught:
        return []
    # Silent: then it read the whole episode, as recorded.
    if len(ep) != len(whole):
        return [f"{name}: {len(ep)} of {len(whole)} frames, without a warning"]
    if not (np.array_equal(ep.joints, whole.joints) and np.array_equal(ep.forces, whole.forces)):
        return [f"{name}: frames that differ from the recording's, without a warning"]
    return []


def test_damaged_logs_end_in_a_result_or_one_line(tmp_path):
    original = _record(tmp_path / "orig.mcap")
    data = original.read_bytes()
    records = _records(data)
    assert sum(op == 0x06 for op, _, _ in records) >= 15
    whole = io.read_episode(original)
    assert len(whole) == 160
    rng = random.Random(SEED)
    mutants = []
    for i in range(MUTANTS):
        what, bytes_ = _mutate(data, records, rng)
        p = tmp_path / f"mutant{i}.mcap"
        p.write_bytes(bytes_)
        mutants.append((i, what, p))
    # The commands are other processes: a few at a time.
    with ThreadPoolExecutor(4) as pool:
        ran = list(pool.map(lambda m: _run_tools(m[2]), mutants))
    failures, recovered = [], 0
    for (i, what, p), (info, rec) in zip(mutants, ran):
        name = f"mutant {i} ({what})"
        found = _command_problems(f"{name}: tacdex-log info", info, p)
        found += _command_problems(f"{name}: tacdex-log recover", rec, p)
        found += _episode_problems(f"{name}: read_episode", p, whole)
        if not found and (info.returncode == 0) != (rec.returncode == 0):
            found.append(f"{name}: info exits {info.returncode}, recover {rec.returncode}")
        if not found and rec.returncode == 0:
            recovered += 1
            counted = json.loads(info.stdout)["messages"]
            if json.loads(rec.stdout)["messages"] != counted:
                found.append(f"{name}: info counts {counted} messages, recover keeps {json.loads(rec.stdout)['messages']}")
            # What recover writes is a clean file: it reads without a word.
            ep, error, caught, trace = _read(p.with_suffix(".fixed.mcap"))
            if caught or (error is not None and not isinstance(error, TacdexError)):
                found.append(f"{name}: the recovered file reads with {caught or trace[-2000:]}")
        failures += found
    assert not failures, f"seed {SEED}: {len(failures)} problems over {MUTANTS} mutants:\n" + "\n".join(failures)
    assert recovered >= MUTANTS // 2, f"only {recovered} of {MUTANTS} mutants recovered"
