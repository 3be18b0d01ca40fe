"""The frozen encoder's training cache: computed in episode-aligned chunks, it equals the
features averaged, standardised and whitened over the whole data at once, and a resumed run
(its statistics restored) computes the same rows without refitting."""
import numpy as np
import pytest
import torch

from tacdex import models
from tacdex.policy import build_model, method_config
from tacdex.policy.frozen_cache import (column_mean_std, episode_chunks, fit_frozen_statistics, frozen_head_inputs,
                                        frozen_tactile_features, sample_episodes, whitening_basis)
from tacdex.data.synthetic import synthetic_buffer
from tacdex.policy.net_force_input import episode_windowed_mean
from tacdex.policy.obs_encoder import TactileFeaturizer

from test_policy_train import TINY

torch.set_num_threads(1)
CPU = torch.device("cpu")


def test_episode_chunks_keep_episodes_whole():
    assert episode_chunks([10, 20, 30], 15) == [(0, 10), (10, 20), (20, 30)]
    assert episode_chunks([10, 20, 30], 20) == [(0, 20), (20, 30)]
    assert episode_chunks([100], 15) == [(0, 100)]  # one long episode is one chunk
    assert episode_chunks([5, 40, 45], 10) == [(0, 5), (5, 40), (40, 45)]
    assert episode_chunks([], 10) == []


def test_sample_episodes_draws_whole_episodes_until_enough_frames():
    lengths = np.array([10, 30, 5, 20, 15])
    ends = np.cumsum(lengths)
    order = np.random.default_rng(1).permutation(5)
    first_enough = int(np.argmax(np.cumsum(lengths[order]) >= 40))
    assert list(sample_episodes(ends, 40, seed=1)) == sorted(order[:first_enough + 1])
    assert list(sample_episodes(ends, 1000, seed=1)) == [0, 1, 2, 3, 4]  # fewer frames than asked: every episode
    assert len({tuple(sample_episodes(ends, 40, s)) for s in range(8)}) > 1


@pytest.fixture(scope="module")
def setting(tmp_path_factory):
    torch.manual_seed(7)
    p = tmp_path_factory.mktemp("pre") / "enc.pt"
    torch.save(models.build_tactile_encoder("ours").gat.state_dict(), p)
    buf = synthetic_buffer(5, 12, image_size=(32, 32), seed=3)
    return str(p), buf


@pytest.mark.parametrize("norm,window_input", [("whiten", "frame+mean"), ("whiten", "mean"), ("data", "mean")])
def test_the_cache_in_chunks_equals_the_whole_data_at_once(norm, window_input, setting):
    pre, buf = setting
    K, k = 3, 6
    cfg = method_config("ours", TINY + ["tactile.freeze=true", f"tactile.feature_norm={norm}", f"tactile.whiten_dim={k}",
                                        f"tactile.window={K}", f"tactile.window_input={window_input}"], pretrained=pre)
    oe = build_model(cfg).obs_encoder
    fz = TactileFeaturizer(oe.tactile_keys)
    arrays = {"joints": buf["joints"][:], "raw_force": buf["raw_force"][:]}
    ends = buf.episode_ends
    cache = frozen_head_inputs(oe, fz, arrays, ends, CPU, fit=True, seed=0, max_frames=25)  # two episodes a chunk

    z = frozen_tactile_features(oe.tactile, fz, arrays, CPU, dtype=np.float32)
    mean_k = episode_windowed_mean(z, ends, K)
    rows = np.concatenate([z, mean_k], 1) if window_input == "frame+mean" else mean_k
    mean, std = column_mean_std(rows)
    torch.testing.assert_close(oe.frozen_mean, torch.from_numpy(mean), rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(oe.frozen_std, torch.from_numpy(std), rtol=1e-4, atol=1e-5)
    standardised = torch.from_numpy((rows - mean) / std)
    if norm == "whiten":
        assert cache.dtype == np.float32 and cache.shape == (len(rows), k)
        torch.testing.assert_close(torch.from_numpy(cache), standardised @ oe.whiten_basis, rtol=1e-3, atol=1e-3)
        torch.testing.assert_close(torch.cov(torch.from_numpy(cache).T), torch.eye(k), atol=0.05, rtol=0.0)
        at_once = whitening_basis(rows, mean, std, k)  # the same subspace: every principal angle ~0
        cosines = torch.linalg.svdvals(torch.linalg.qr(oe.whiten_basis)[0].T @ torch.linalg.qr(at_once)[0])
        torch.testing.assert_close(cosines, torch.ones(k), rtol=0.0, atol=1e-3)
    else:
        assert cache.dtype == np.float16 and cache.shape == rows.shape
        torch.testing.assert_close(torch.from_numpy(cache).float(), standardised, rtol=2e-3, atol=2e-3)
    # a resumed run keeps the restored statistics: the same rows, whatever the chunking
    again = frozen_head_inputs(oe, fz, arrays, ends, CPU, fit=False, max_frames=1000)
    np.testing.assert_allclose(again.astype(np.float32), cache.astype(np.float32), rtol=1e-3, atol=1e-3)
    fresh = build_model(cfg).obs_encoder  # statistics never fitted: the rows differ
    assert not np.allclose(frozen_head_inputs(fresh, fz, arrays, ends, CPU, fit=False).astype(np.float32),
                           cache.astype(np.float32), atol=1e-2)


def test_the_statistics_come_from_the_sampled_episodes_alone(setting):
    pre, buf = setting
    cfg = method_config("ours", TINY + ["tactile.freeze=true", "tactile.feature_norm=data", "tactile.window=2",
                                        "tactile.window_input=mean"], pretrained=pre)
    oe = build_model(cfg).obs_encoder
    fz = TactileFeaturizer(oe.tactile_keys)
    arrays = {"joints": buf["joints"][:], "raw_force": buf["raw_force"][:]}
    ends = np.asarray(buf.episode_ends)
    fit_frozen_statistics(oe, fz, arrays, ends, CPU, seed=4, max_rows=20)  # 12-frame episodes: two of five
    picked = sample_episodes(ends, 20, seed=4)
    assert len(picked) == 2
    starts = np.concatenate([[0], ends[:-1]])
    z = [frozen_tactile_features(oe.tactile, fz, {k: v[starts[e]:ends[e]] for k, v in arrays.items()}, CPU, dtype=np.float32)
         for e in picked]
    rows = np.concatenate([episode_windowed_mean(x, [len(x)], 2) for x in z])
    mean, std = column_mean_std(rows)
    torch.testing.assert_close(oe.frozen_mean, torch.from_numpy(mean), rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(oe.frozen_std, torch.from_numpy(std), rtol=1e-4, atol=1e-5)


def test_shrunk_whitening_keeps_the_subspace_and_damps_the_quiet_components():
    """whiten_shrink s: component i comes out with variance v_i / (v_i + s * mean(v)), so the
    loud ones stay near 1 and the near-constant ones are not blown up to 1."""
    rng = np.random.default_rng(0)
    scales = np.array([10.0, 5.0, 1.0, 0.1, 0.01])
    rows = (rng.standard_normal((4000, 5)) * scales) @ np.linalg.qr(rng.standard_normal((5, 5)))[0]
    mean, std = rows.mean(0), np.ones(5)
    full, shrunk = whitening_basis(rows, mean, std, 5), whitening_basis(rows, mean, std, 5, shrink=0.1)
    z = torch.from_numpy(rows - mean).float()
    torch.testing.assert_close(torch.cov((z @ full).T), torch.eye(5), atol=0.05, rtol=0.0)
    var = torch.diagonal(torch.cov((z @ shrunk).T))
    v = torch.tensor(scales ** 2).float()
    torch.testing.assert_close(var, v / (v + 0.1 * v.mean()), atol=0.02, rtol=0.05)
    assert var[0] > 0.95 and var[-1] < 1e-3
    cosines = torch.linalg.svdvals(torch.linalg.qr(full)[0].T @ torch.linalg.qr(shrunk)[0])
    torch.testing.assert_close(cosines, torch.ones(5), rtol=0.0, atol=1e-4)


def test_a_negative_shrink_is_refused():
    from tacdex.policy.config import PolicyConfig, TactileConfig

    with pytest.raises(ValueError, match="tactile.whiten_shrink must be >= 0"):
        PolicyConfig(tactile=TactileConfig(whiten_shrink=-0.1)).validate()
