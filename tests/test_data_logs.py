"""Demonstrations from logs: the mapping of read_episode's arrays, the MCAP directory loader,
open_data on zarr buffers."""
import sys
import types

import numpy as np
import pytest

from tacdex.data.logs import episode_from_log, load_mcap_dir, open_data
from tacdex.data.replay_buffer import ReplayBuffer
from tacdex.data.synthetic import synthetic_episodes


def _log_episode(n=6, seed=0):
    ep = synthetic_episodes(1, n, image_size=(16, 16), seed=seed)[0]
    return {"timestamps": np.arange(n) * 0.2, "joints": ep["joints"].astype(np.float64),
            "raw_force": ep["raw_force"].astype(np.int64), "images": list(ep["image"]), "actions": ep["action"]}, ep


def test_episode_from_log_maps_and_drops_missing_rows():
    log, ep = _log_episode(6)
    log["joints"][2] = np.nan  # a joint sample missing at step 2
    log["images"][4] = None  # no camera frame near step 4
    log["force_valid"] = np.ones((6, 8), bool)
    log["force_valid"][5, 3] = False  # one sensor missing at step 5
    out = episode_from_log(log)
    keep = [0, 1, 3]
    np.testing.assert_array_equal(out["joints"], ep["joints"][keep])
    np.testing.assert_array_equal(out["image"], ep["image"][keep])
    np.testing.assert_array_equal(out["action"], ep["action"][keep])
    assert out["raw_force"].dtype == np.float32 and out["raw_force"].shape == (3, 120, 3)
    # no arm pose in the log: the previously commanded arm pose stands in
    np.testing.assert_array_equal(out["arm_pose"][1:], ep["action"][keep][:-1, :7])
    with pytest.raises(ValueError, match="lacks"):
        episode_from_log({k: v for k, v in log.items() if k != "actions"})


def test_load_mcap_dir_through_read_episode(tmp_path, monkeypatch):
    """The loader reads every .mcap with tacdex.io.read_episode (stubbed here with arrays, so
    this runs before the driver's reader exists; the stub is what read_episode returns)."""
    logs = {}
    for i in range(3):
        (tmp_path / f"ep{i}.mcap").write_bytes(b"")
        logs[str(tmp_path / f"ep{i}.mcap")] = _log_episode(5 + i, seed=i)
    fake = types.ModuleType("tacdex.io")
    fake.read_episode = lambda path, hand=None: logs[path][0]
    monkeypatch.setitem(sys.modules, "tacdex.io", fake)
    import tacdex

    monkeypatch.setattr(tacdex, "io", fake, raising=False)
    rb = load_mcap_dir(tmp_path, progress=False)
    np.testing.assert_array_equal(rb.episode_ends, [5, 11, 18])
    for i in range(3):
        np.testing.assert_array_equal(rb.get_episode(i)["image"], logs[str(tmp_path / f"ep{i}.mcap")][1]["image"])
    rb2 = open_data(tmp_path, progress=False)
    assert rb2.n_episodes == 3
    with pytest.raises(FileNotFoundError):
        load_mcap_dir(tmp_path / "empty_nonexistent")


def test_open_data_zarr(tmp_path):
    rb = ReplayBuffer.from_episodes(synthetic_episodes(2, 7, image_size=(16, 16)), tmp_path / "d.zarr")
    mem = open_data(tmp_path / "d.zarr")
    np.testing.assert_array_equal(mem.episode_ends, rb.episode_ends)
    np.testing.assert_array_equal(mem["action"][:], rb["action"][:])
    with pytest.raises(FileNotFoundError):
        open_data(tmp_path / "missing")
