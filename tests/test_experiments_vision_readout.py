"""The camera read-out probe's targets: the coming wrist motion and the reorient turn."""
import numpy as np
import pytest

from tacdex.experiments.vision_readout import future_motion, reorient_turn, wrist_yaw


def _quat_yaw(yaw):
    return np.stack([np.cos(yaw / 2), np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2)], axis=1)


def test_wrist_yaw_reads_a_turn_about_the_vertical():
    yaw = np.array([0.0, 0.5, -2.0, 3.0])
    assert np.allclose(wrist_yaw(np.concatenate([np.zeros((4, 3)), _quat_yaw(yaw)], 1)), yaw)


def test_future_motion_is_the_displacement_and_turn_ahead_held_at_the_episode_end():
    # two episodes of 10 and 6 frames: x moves 1 cm a step, the wrist turns 0.4 rad a step
    # (across the +-pi seam, which the target must not see as a jump)
    n = [10, 6]
    pose = []
    for k in n:
        t = np.arange(k, dtype=float)
        yaw = (2.9 + 0.4 * t + np.pi) % (2 * np.pi) - np.pi
        pose.append(np.concatenate([np.stack([0.01 * t, 0 * t, 0 * t], 1), _quat_yaw(yaw)], 1))
    y = future_motion(np.concatenate(pose), np.cumsum(n), horizons=(2,))
    assert y.shape == (16, 8)
    first = y[:10]
    # 2 steps ahead: +2 cm and +0.8 rad, until the episode's end holds it
    assert np.allclose(first[:8, 0], 0.02, atol=1e-6) and np.allclose(first[:8, 3], 0.8, atol=1e-5)
    assert np.allclose(first[8:, 0], [0.01, 0.0], atol=1e-6)
    # to the episode's end: (9 - t) steps
    assert np.allclose(first[:, 4], 0.01 * (9 - np.arange(10)), atol=1e-6)
    assert np.allclose(first[:, 7], 0.4 * (9 - np.arange(10)), atol=1e-4)
    # the second episode does not see the first
    assert np.allclose(y[10:, 4], 0.01 * (5 - np.arange(6)), atol=1e-6)


def test_reorient_turn_is_target_minus_bottle_yaw_wrapped():
    bottle, target = np.array([3.0, -3.0, 0.2]), np.array([-3.0, 3.0, -0.3])
    priv = np.stack([np.zeros(3), np.zeros(3), np.zeros(3), np.cos(bottle), np.sin(bottle), np.cos(target), np.sin(target)], 1)
    turn = reorient_turn(priv)
    assert np.allclose(turn, [2 * np.pi - 6.0, 6.0 - 2 * np.pi, -0.5], atol=1e-9)


def _red_dot_images(rng: np.random.Generator, n: int, size: int) -> tuple[np.ndarray, np.ndarray]:
    """A red dot at a random place (its (n, 2) centres) on one fixed random texture."""
    xy = rng.uniform(5, size - 5, (n, 2))
    yy, xx = np.mgrid[:size, :size]
    images = np.repeat(np.random.default_rng(1).integers(40, 200, (1, size, size, 3)).astype(np.uint8), n, 0)
    images[((xx[None] - xy[:, 0, None, None]) ** 2 + (yy[None] - xy[:, 1, None, None]) ** 2) < 5] = (230, 20, 20)
    return xy, images


@pytest.mark.parametrize("downsample", [1, 2])
def test_the_keypoint_autoencoder_makes_the_features_follow_a_moving_mark_without_labels(downsample):
    """A red dot at a random place on a fixed random texture: after label-free reconstruction
    (at full size or half) the features read the dot's position linearly on held-out images,
    better than before."""
    import torch

    from tacdex.experiments.vision_readout import Readout, _autoencoder_steps, _features, _ridge_fit_predict
    from tacdex.policy.config import VisionConfig

    rng = np.random.default_rng(0)
    n, size = 400, 24
    xy, images = _red_dot_images(rng, n, size)
    cfg = VisionConfig(image_size=(size, size), crop_size=(20, 20), widths=(8, 16), pool="spatial_softmax", keypoints=4,
                       feature_dim=8)
    torch.manual_seed(0)
    model = Readout(cfg, 1)
    tr, te = np.arange(300), np.arange(300, n)

    def r2() -> float:
        model.eval()
        pred = _ridge_fit_predict(_features(model.vision, images, tr), xy[tr], _features(model.vision, images, te))
        return float(np.mean(1 - ((pred - xy[te]) ** 2).mean(0) / xy[te].var(0)))

    before = r2()
    model.train()
    _autoencoder_steps(model, images, tr, steps=120, batch=16, lr=3e-3, rng=rng, progress=False, decoder_width=8,
                       downsample=downsample)
    after = r2()
    assert after > 0.9 and after > before + 0.1, (before, after)


def test_the_autoencoder_beside_a_motion_target_trains_the_head_through_the_projection():
    """autoencoder+motion: the same keypoints feed the decoder and, through the resnet's
    projection, the head regressing a per-frame target (here the dot's position standing for
    the coming motion): the head's prediction follows it on held-out images."""
    import torch

    from tacdex.experiments.vision_readout import Readout, _autoencoder_steps, _images
    from tacdex.policy.config import VisionConfig

    rng = np.random.default_rng(0)
    n, size = 400, 24
    xy, images = _red_dot_images(rng, n, size)
    cfg = VisionConfig(image_size=(size, size), crop_size=(size, size), widths=(8, 16), pool="spatial_softmax", keypoints=4,
                       feature_dim=8)
    torch.manual_seed(0)
    model = Readout(cfg, 2)
    motion = ((xy - xy.mean(0)) / xy.std(0)).astype(np.float32)
    proj_before = model.vision[-1].proj.weight.detach().clone()
    _autoencoder_steps(model, images, np.arange(300), steps=150, batch=16, lr=3e-3, rng=rng, progress=False, decoder_width=8,
                       motion=motion, motion_weight=1.0)
    model.eval()
    with torch.no_grad():
        pred = model(_images(images, np.arange(300, n))).numpy()
    r2 = 1 - ((pred - motion[300:]) ** 2).mean(0) / motion[300:].var(0)
    assert r2.min() > 0.8, r2
    assert not torch.allclose(model.vision[-1].proj.weight, proj_before)


def test_the_autoencoder_refuses_a_downsampling_below_one():
    from tacdex.experiments.vision_readout import Readout, _autoencoder_steps
    from tacdex.policy.config import VisionConfig

    cfg = VisionConfig(image_size=(24, 24), crop_size=(20, 20), widths=(8,), pool="spatial_softmax", keypoints=4)
    with pytest.raises(ValueError, match="downsampling must be a whole factor of at least 1, got 0"):
        _autoencoder_steps(Readout(cfg, 1), np.zeros((4, 24, 24, 3), np.uint8), np.arange(4), steps=1, batch=2, lr=1e-3,
                           rng=np.random.default_rng(0), progress=False, downsample=0)


def test_whitening_the_keypoint_projection_gives_uncorrelated_features_no_larger_than_unit_variance():
    import torch

    from tacdex.experiments.vision_readout import WHITEN_SHRINK, Readout, _features, whiten_keypoint_projection
    from tacdex.policy.config import VisionConfig

    rng = np.random.default_rng(0)
    images = rng.integers(0, 255, (300, 24, 24, 3)).astype(np.uint8)
    cfg = VisionConfig(image_size=(24, 24), crop_size=(20, 20), widths=(8, 16), pool="spatial_softmax", keypoints=4,
                       feature_dim=12)
    torch.manual_seed(0)
    model = Readout(cfg, 1).train()
    rows = np.arange(300)
    whiten_keypoint_projection(model.vision, images, rows)
    assert model.vision.training  # the mode is put back
    model.eval()
    f = _features(model.vision, images, rows)
    cov = np.cov(f.T)
    assert np.allclose(f[:, 8:], 0.0)  # 8 keypoint coordinates, 12 outputs: the rest are zero
    var = np.diag(cov)[:8]
    # component i has variance l_i / (l_i + shrink * mean l): below 1, and the strongest (l >= mean l) near it
    assert np.all(var < 1.0) and var.max() > 1.0 / (1.0 + WHITEN_SHRINK) - 1e-6
    off = cov[:8, :8] - np.diag(var)
    assert np.abs(off).max() < 1e-6
