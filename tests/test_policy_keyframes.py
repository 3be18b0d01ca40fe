"""Keyframe weighting (policy/keyframes.py): the windows where episodes in the same state go
on differently are drawn more often, and training with it runs and resumes."""
import numpy as np
import pytest
import torch

from tacdex.policy.keyframes import copycat_error, keyframe_weights
from tacdex.policy.normalizer import Normalizer, NormalizerSpec
from tacdex.policy.config import arm_hand_layout
from tacdex.policy.replay_buffer import PolicyDataset, ReplayBuffer
from tacdex.policy.train import epoch_batches

FORK = 20
LENGTH = 40


def fork_episode(rng, left: bool) -> dict:
    """Every episode goes the same way to step FORK, then left or right (a hidden bit)."""
    t = np.arange(LENGTH + 1, dtype=np.float32)
    y = np.where(t < FORK, 0.0, (t - FORK) * 0.01 * (-1 if left else 1)).astype(np.float32)
    x = 0.005 * t
    state = np.zeros((LENGTH + 1, 23), np.float32)
    state[:, 0], state[:, 1], state[:, 3] = x, y, 1.0
    state[:, 7:] = 0.5 + rng.normal(0, 1e-3, (LENGTH + 1, 16))
    return {"image": np.zeros((LENGTH, 8, 8, 3), np.uint8), "joints": state[:LENGTH, 7:].copy(),
            "raw_force": np.zeros((LENGTH, 120, 3), np.float32), "arm_pose": state[:LENGTH, :7].copy(),
            "action": state[1:].copy()}


@pytest.fixture
def fork_dataset():
    rng = np.random.default_rng(0)
    buf = ReplayBuffer.from_episodes([fork_episode(rng, i % 2 == 0) for i in range(8)])
    ds = PolicyDataset(buf, horizon=8, n_obs_steps=2, n_action_steps=4, use_image=False)
    names, kinds = arm_hand_layout(23)
    norm = Normalizer({"action": NormalizerSpec(kinds, names), "proprio": NormalizerSpec(kinds, names)})
    norm.fit(ds.normalizer_data())
    return ds, norm


def test_weights_peak_at_the_fork(fork_dataset):
    ds, norm = fork_dataset
    kw = keyframe_weights(ds, norm, boost=4.0)
    assert kw.weights.shape == (len(ds),)
    assert np.isclose(kw.weights.mean(), 1.0)
    by_step = np.bincount(kw.step_in_episode, kw.weights) / np.bincount(kw.step_in_episode)
    # the windows whose chunk (8 steps) crosses the fork, and whose state does not yet show the
    # side, are the ones a proprio-only predictor gets wrong
    fork_steps = by_step[FORK - 8 : FORK + 1]
    far = np.concatenate([by_step[: FORK - 10], by_step[FORK + 6 :]])
    assert fork_steps.max() > 3 * far.max(), (fork_steps, far)
    assert FORK - 8 <= kw.summary()["heaviest_step"] <= FORK


def test_neighbours_come_from_other_episodes():
    # two identical episodes: each is the other's perfect neighbour, so the error is 0; a
    # neighbour from the same episode (itself) would hide any difference
    obs = np.array([[0.0], [1.0], [0.0], [1.0]])
    chunks = np.array([[0.0], [1.0], [0.0], [3.0]])
    err = copycat_error(obs, chunks, np.array([0, 0, 1, 1]), k=1)
    assert np.allclose(err, [0.0, 4.0, 0.0, 4.0])
    with pytest.raises(ValueError, match="two training episodes"):
        copycat_error(obs, chunks, np.zeros(4, int), k=1)


def test_weighted_batches_follow_the_weights():
    w = np.ones(100)
    w[:10] = 10.0
    drawn = np.concatenate([np.concatenate(epoch_batches(100, 10, e, 0, 0, 1, w)) for e in range(50)])
    share = np.isin(drawn, np.arange(10)).mean()
    assert 0.45 < share < 0.6  # 100 / 190 of the mass
    assert epoch_batches(100, 10, 3, 0, 0, 1, w) == epoch_batches(100, 10, 3, 0, 0, 1, w)  # a resume draws the same


def test_train_with_keyframes_writes_picture(tmp_path):
    from tacdex.policy import method_config
    from tacdex.policy.train import train

    rng = np.random.default_rng(1)
    buf = ReplayBuffer.from_episodes([fork_episode(rng, i % 2 == 0) for i in range(4)])
    cfg = method_config("dp-proprio", ["diffusion.horizon=8", "diffusion.n_action_steps=4", "unet.down_dims=(16,32)",
                                       "train.num_steps=4", "train.batch_size=8", "train.lr_warmup_steps=1",
                                       "train.keyframe_boost=3.0", "train.threads=1", "train.checkpoint_every=4"])
    torch.manual_seed(0)
    r = train(cfg, buf, tmp_path / "run", progress=False)
    assert r["step"] == 4
    assert (tmp_path / "run" / "keyframe_weights.png").stat().st_size > 1000
    assert (tmp_path / "run" / "keyframes.json").exists()
