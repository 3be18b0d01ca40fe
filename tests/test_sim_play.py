"""tacdex.sim play data: deterministic for a seed, logs in the driver's format (issue 4)."""
from __future__ import annotations

import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

from tacdex.sim.model import load_layout
from tacdex.sim.play import PlayConfig, run_episode, write_episode

CFG = PlayConfig(steps=40)


@pytest.fixture(scope="module")
def episodes():
    return run_episode(7, CFG, 0), run_episode(7, CFG, 0), run_episode(8, CFG, 0)


def test_play_is_deterministic_for_a_seed(episodes):
    a, b, c = episodes
    np.testing.assert_array_equal(a.tactile, b.tactile)
    np.testing.assert_array_equal(a.joints, b.joints)
    np.testing.assert_array_equal(a.t_ns, b.t_ns)
    assert a.metadata == b.metadata
    assert not np.array_equal(a.joints, c.joints)
    assert a.tactile.shape == (40, 120, 3) and a.tactile.dtype == np.int16 and a.joints.shape == (40, 16)


def _read_raw(path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        r = make_reader(f)
        msgs = [(ch.topic, sc.name, ch.message_encoding, sc.encoding, m.log_time, json.loads(m.data)) for sc, ch, m in r.iter_messages()]
        meta = {m.name: dict(m.metadata) for m in r.iter_metadata()}
    return msgs, meta


def test_play_log_format_and_read_back(episodes, tmp_path):
    ep = episodes[0]
    lay = load_layout()
    path = write_episode(tmp_path / "ep.mcap", ep, lay.joint_names, lay.names)
    msgs, meta = _read_raw(path)
    assert meta["episode"]["seed"] == "7"
    joints = [m for m in msgs if m[0] == "/joint_states"]
    assert len(joints) == 40 and all(m[1] == "tacdex.JointState" and m[2] == "json" and m[3] == "jsonschema" for m in joints)
    assert joints[0][5]["name"] == lay.joint_names
    np.testing.assert_array_equal(np.array([m[5]["position"] for m in joints]), ep.joints)
    for s, sensor in enumerate(lay.names):
        blocks = [m for m in msgs if m[0] == f"/tactile/{sensor}"]
        assert len(blocks) == 40 and blocks[0][1] == "tacdex.TactileBlock"
        counts = np.array([m[5]["counts"] for m in blocks]).reshape(40, 15, 3)
        np.testing.assert_array_equal(counts, ep.tactile[:, 15 * s : 15 * (s + 1)])
        assert [m[5]["seq"] for m in blocks] == list(range(40))
        assert all(m[4] == m[5]["wall_ns"] == m[5]["timestamp"]["sec"] * 10**9 + m[5]["timestamp"]["nsec"] for m in blocks)


def test_play_log_reads_back_with_read_episode(episodes, tmp_path):
    from tacdex.io import read_episode

    ep = episodes[0]
    lay = load_layout()
    path = write_episode(tmp_path / "ep.mcap", ep, lay.joint_names, lay.names)
    back = read_episode(path)
    np.testing.assert_array_equal(back.forces, ep.tactile)
    np.testing.assert_allclose(back.joints, ep.joints)


def test_cli_play(tmp_path):
    from tacdex.cli import main

    assert main(["sim", "play", "--episodes", "2", "--steps", "10", "--out", str(tmp_path), "--no-progress"]) == 0
    assert sorted(p.name for p in tmp_path.glob("*.mcap")) == ["episode_0000.mcap", "episode_0001.mcap"]
    assert json.loads((tmp_path / "play_config.json").read_text())["play"]["steps"] == 10
