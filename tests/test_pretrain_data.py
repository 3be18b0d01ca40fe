"""Play data: featurised once by tacdex_core, cached memory-mapped, split by episode."""
from __future__ import annotations

import numpy as np
import pytest

import tacdex
import tacdex_core
from tacdex.io import read_episode
from tacdex.pretrain.data import PlayCache, batch_indices, build_cache, open_play_data, steps_per_epoch
from tacdex.pretrain.synthetic import synthetic_episodes, synthetic_raw_force

HAND = tacdex.load_hand()


def test_synthetic_forces_are_plausible_counts():
    f = synthetic_raw_force(300, np.random.default_rng(0))
    assert f.shape == (300, 120, 3)
    assert np.all(f == np.rint(f))
    assert f[..., 2].min() >= 0 and f[..., 2].max() <= 255 and np.abs(f[..., :2]).max() <= 128
    active = (f[..., 2] > 5).reshape(300, 8, 15).any(-1)  # sensors in contact per frame
    assert 0.05 < active.mean() < 0.8
    # smooth in time: frame-to-frame change is small against the signal
    assert np.abs(np.diff(f[..., 2], axis=0)).mean() < 0.25 * f[..., 2].std()


def test_cache_equals_featurize_and_is_memory_mapped(tmp_path):
    eps = synthetic_episodes(3, 50, seed=1, hand=HAND)
    cache = build_cache(eps, tmp_path / "c", hand=HAND, progress=False)
    assert len(cache) == 150 and cache.num_episodes == 3
    can = cache.array("canonical")
    assert isinstance(can, np.memmap) and can.dtype == np.float32 and can.shape == (150, 120, 12)
    ref = HAND.featurize(eps[1]["joints"], eps[1]["raw_force"])
    for key in ("canonical", "raw9", "taxel_xyz", "net_force"):
        np.testing.assert_array_equal(cache.array(key)[50:100], ref[key])
    np.testing.assert_array_equal(cache.array("raw_force")[100:], eps[2]["raw_force"].astype(np.int16))
    np.testing.assert_array_equal(cache.array("episode"), np.repeat([0, 1, 2], 50))
    nocr = cache.node_features(np.arange(5), "no_cr")
    np.testing.assert_array_equal(nocr[..., 6:9], ref_taxel := cache.array("taxel_xyz")[:5])
    np.testing.assert_array_equal(nocr[..., 9:], cache.array("canonical")[:5, :, 9:])
    assert ref_taxel.shape == (5, 120, 3)
    np.testing.assert_allclose(cache.taxel_force_divisor, 50.0)
    assert not list(tmp_path.glob(".c.tmp*"))  # built in a temporary directory, renamed into place


def test_split_is_by_episode_and_deterministic(tmp_path):
    cache = build_cache(synthetic_episodes(10, 20, seed=2, hand=HAND), tmp_path / "c", hand=HAND, progress=False)
    s = cache.split(0.2, seed=0)
    assert len(s.val_episodes) == 2 and len(s.train_episodes) == 8
    assert not set(s.val_episodes) & set(s.train_episodes)
    ep = cache.array("episode")
    assert set(ep[s.val_frames]) == set(s.val_episodes) and set(ep[s.train_frames]) == set(s.train_episodes)
    assert len(s.val_frames) + len(s.train_frames) == len(cache)
    s2 = cache.split(0.2, seed=0)
    assert np.array_equal(s.val_episodes, s2.val_episodes)


def test_batches_cover_epoch_and_shard_over_ranks():
    frames = np.arange(1000)
    one = list(batch_indices(frames, 100, epoch=0, seed=0))
    assert len(one) == steps_per_epoch(1000, 100) == 10
    assert np.array_equal(np.sort(np.concatenate(one)), frames)
    assert not np.array_equal(np.concatenate(one), np.concatenate(list(batch_indices(frames, 100, epoch=1, seed=0))))
    r0 = list(batch_indices(frames, 100, 0, 0, rank=0, world=2))
    r1 = list(batch_indices(frames, 100, 0, 0, rank=1, world=2))
    assert len(r0) == len(r1) == steps_per_epoch(1000, 100, 2) == 5
    assert not set(np.concatenate(r0)) & set(np.concatenate(r1))


def test_directory_of_npz_episodes_is_cached_once(tmp_path):
    d = tmp_path / "play"
    d.mkdir()
    for i, ep in enumerate(synthetic_episodes(3, 30, seed=3, hand=HAND)):
        np.savez(d / f"ep{i}.npz", joints=ep["joints"], raw_force=ep["raw_force"])
    c1 = open_play_data(d, progress=False)
    assert len(c1) == 90 and c1.path == d / ".tacdex_cache" / "all"
    mtime = (c1.path / "canonical.npy").stat().st_mtime_ns
    c2 = open_play_data(d, progress=False)  # same sources: reused, not rebuilt
    assert (c2.path / "canonical.npy").stat().st_mtime_ns == mtime
    ep = synthetic_episodes(1, 10, seed=4, hand=HAND)[0]
    np.savez(d / "ep3.npz", joints=ep["joints"], raw_force=ep["raw_force"])
    c3 = open_play_data(d, progress=False)  # a new episode: rebuilt
    assert len(c3) == 100 and c3.num_episodes == 4
    assert isinstance(open_play_data(c3.path), PlayCache)  # a cache directory is accepted as data


def test_mcap_episodes_through_tacdex_io(tmp_path):
    ep = synthetic_episodes(1, 20, seed=5, hand=HAND)[0]
    rec = tacdex_core.Recorder(str(tmp_path / "ep.mcap"))
    t0 = 1_700_000_000_000_000_000
    for i in range(20):
        t = t0 + i * 10_000_000
        rec.write_joints(list(HAND.joint_names), [float(v) for v in ep["joints"][i]], t_ns=t)
        for s, name in enumerate(HAND.sensor_names):
            rec.write_tactile(name, ep["raw_force"][i, 15 * s:15 * (s + 1)].astype(np.int16), t_ns=t)
    rec.close()
    read = read_episode(str(tmp_path / "ep.mcap"))
    np.testing.assert_array_equal(read.forces, ep["raw_force"])
    cache = open_play_data(tmp_path / "ep.mcap", cache_dir=tmp_path / "cache", progress=False)
    assert cache.num_episodes == 1 and len(cache) == len(read.joints) == 20


def test_bad_episode_names_the_problem(tmp_path):
    with pytest.raises(ValueError, match="needs joints .* and raw_force"):
        build_cache([{"joints": np.zeros((3, 16))}], tmp_path / "c", hand=HAND, progress=False)
    with pytest.raises(OSError, match="no episode files"):
        open_play_data(tmp_path)
