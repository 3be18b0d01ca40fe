"""A frozen tactile encoder's features, computed once for every training frame.

With `tactile.freeze` a training step would compute the same features again at every draw of
a frame; for the GAT that is about a fifth of ours' CPU step (results/sort-budget). So training
caches, per frame, what the policy's tactile head reads: the frozen part's output (averaged over
`tactile.window` frames, beside the frame's own with `window_input='frame+mean'`), standardised
and whitened by statistics of the training frames (`tactile.feature_norm`), which are kept in
the policy's weights so that a rollout computes the same (`ObsEncoder.frozen_input`).

The cache holds the head's input, not the raw features: whitened, a frame is 256 float32
values instead of 2 x 15360 float16 ones (ridge's 137600 frames: 0.13 GiB instead of 8 GiB).
The statistics are needed before any row can be projected, so a standardised cache takes two
passes of the encoder: one over a sample of whole episodes for the statistics, one over every
frame for the rows.
"""
from __future__ import annotations

from typing import Iterator, Mapping, Sequence

import numpy as np
import torch

from . import net_force_input
from .obs_encoder import ablated_arrays, freeze_pose


@torch.no_grad()
def frozen_tactile_features(encoder, featurizer, arrays: Mapping[str, np.ndarray], device: torch.device,
                            chunk: int = 256, dtype=np.float16) -> np.ndarray:
    """`encoder.frozen_features` of every frame of `arrays` (joints, raw_force, and optionally
    `sensor_joints`, where the pose-dependent features are computed instead), (N, F).
    float16 by default: it rounds the features by about 1e-3 of their size."""
    was_training = encoder.training
    encoder.eval()
    n = len(arrays["joints"])
    out = None
    for s in range(0, n, chunk):
        raw = arrays["raw_force"][s : s + chunk]
        feats = featurizer(arrays["joints"][s : s + chunk], raw)
        if "sensor_joints" in arrays:  # the spatial ablation: the poses at other joints
            feats = freeze_pose(feats, featurizer(arrays["sensor_joints"][s : s + chunk], raw), featurizer.layout)
        tac = {k: torch.from_numpy(np.ascontiguousarray(v)).float().to(device) for k, v in feats.items() if k in featurizer.keys}
        z = encoder.frozen_features(tac).cpu().numpy()
        if out is None:
            out = np.empty((n, z.shape[1]), dtype=dtype)
        out[s : s + len(z)] = z
    encoder.train(was_training)
    return out


def episode_chunks(episode_ends: Sequence[int], max_frames: int) -> list[tuple[int, int]]:
    """Runs of whole episodes, [start, end) frames, each at most `max_frames` long unless one
    episode alone is longer: a window never crosses a chunk's start."""
    chunks, start, prev = [], 0, 0
    for end in np.asarray(episode_ends, dtype=np.int64):
        end = int(end)
        if end - start > max_frames and prev > start:
            chunks.append((start, prev))
            start = prev
        prev = end
    if prev > start:
        chunks.append((start, prev))
    return chunks


def frozen_rows(obs_encoder, featurizer, arrays: Mapping[str, np.ndarray], episode_ends: Sequence[int], device: torch.device,
                max_frames: int = 2048) -> Iterator[tuple[int, np.ndarray]]:
    """(first frame, rows (n, W) float32) over the data in whole episodes: what the frozen part
    hands on per frame before it is standardised, its output or its window's mean, or both
    side by side (W = 2F); with the encoder's `tactile.ablation` applied to each chunk."""
    window = obs_encoder.window
    for a, b in episode_chunks(episode_ends, max_frames):
        local_ends = [int(e) - a for e in episode_ends if a < int(e) <= b]
        chunk = ablated_arrays({k: arrays[k][a:b] for k in ("joints", "raw_force")}, local_ends, obs_encoder.ablation)
        z = frozen_tactile_features(obs_encoder.tactile, featurizer, chunk, device, dtype=np.float32)
        if window > 1:
            mean = net_force_input.episode_windowed_mean(z, local_ends, window)
            z = np.concatenate([z, mean], axis=1) if obs_encoder.frame_and_mean else mean
        yield a, z


def column_mean_std(x: np.ndarray, chunk: int = 8192, floor: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Per-column mean and std of an (N, F) array, accumulated in float64 by chunks; the std
    floored at `floor` times its median, so that a feature that never moves (a taxel that is
    never touched) is not blown up."""
    s = np.zeros(x.shape[1]); s2 = np.zeros(x.shape[1])
    for a in range(0, len(x), chunk):
        b = x[a:a + chunk].astype(np.float64)
        s += b.sum(0)
        s2 += (b * b).sum(0)
    mean = s / len(x)
    std = np.sqrt(np.maximum(s2 / len(x) - mean * mean, 0.0))
    std = np.maximum(std, floor * max(float(np.median(std)), 1e-12))
    return mean.astype(np.float32), std.astype(np.float32)


def whitening_basis(sample: np.ndarray, mean: np.ndarray, std: np.ndarray, k: int, shrink: float = 0.0) -> torch.Tensor:
    """(F, k): the top-k principal directions of (sample - mean) / std, each divided by its
    standard deviation (shrink > 0: by sqrt(var + shrink * the k variances' mean)): what
    `tactile.feature_norm='whiten'` multiplies the standardised frozen features by."""
    if k > min(sample.shape):
        raise ValueError(f"tactile.whiten_dim={k} needs at least {k} training frames and features, got {len(sample)} frames of "
                         f"{sample.shape[1]} features")
    z = torch.from_numpy((sample.astype(np.float32) - mean) / std)
    z = z - z.mean(0)
    _, s, v = torch.svd_lowrank(z, q=min(k + 10, *z.shape), niter=4)
    sd = s[:k] / max(len(z) - 1, 1) ** 0.5
    if shrink > 0:
        sd = (sd ** 2 + shrink * float((sd ** 2).mean())).sqrt()
    return (v[:, :k] / sd.clamp_min(1e-4 * float(sd[0]))).float()


def sample_episodes(episode_ends: Sequence[int], max_frames: int, seed: int) -> np.ndarray:
    """Indices of whole episodes drawn at random until they hold at least `max_frames` frames
    (every episode if the data holds fewer), in their order in the data."""
    ends = np.asarray(episode_ends, dtype=np.int64)
    lengths = np.diff(ends, prepend=0)
    order = np.random.default_rng(seed).permutation(len(ends))
    taken = int(np.searchsorted(np.cumsum(lengths[order]), max_frames)) + 1
    return np.sort(order[:taken])


def fit_frozen_statistics(obs_encoder, featurizer, arrays: Mapping[str, np.ndarray], episode_ends: Sequence[int],
                          device: torch.device, seed: int, max_rows: int = 16384, max_frames: int = 2048) -> None:
    """The standardisation (and whitening basis) of the frozen features, written into the
    encoder's buffers, from the training frames of whole episodes drawn at random, at least
    `max_rows` frames (all of them in a smaller data set). Whole episodes, so that each
    frame's window is the one training reads; a sample, so that this pass of the encoder
    costs a fraction of the one over every frame that follows (sort's 1000 or ridge's 1600
    episodes: about an eighth)."""
    ends = np.asarray(episode_ends, dtype=np.int64)
    picked = sample_episodes(ends, max_rows, seed)
    starts = np.concatenate([[0], ends[:-1]])
    sub = {k: np.concatenate([arrays[k][starts[e]:ends[e]] for e in picked]) for k in ("joints", "raw_force")}
    sub_ends = np.cumsum(ends[picked] - starts[picked])
    sample = np.concatenate([rows for _, rows in frozen_rows(obs_encoder, featurizer, sub, sub_ends, device, max_frames)])
    mean, std = column_mean_std(sample)
    obs_encoder.frozen_mean.copy_(torch.from_numpy(mean))
    obs_encoder.frozen_std.copy_(torch.from_numpy(std))
    if obs_encoder.whiten_dim:
        obs_encoder.whiten_basis.copy_(whitening_basis(sample, mean, std, obs_encoder.whiten_dim, obs_encoder.whiten_shrink))


@torch.no_grad()
def frozen_head_inputs(obs_encoder, featurizer, arrays: Mapping[str, np.ndarray], episode_ends: Sequence[int],
                       device: torch.device, fit: bool, seed: int = 0, max_frames: int = 2048) -> np.ndarray:
    """(N, obs_encoder.head_input_dim): what the policy's tactile head reads at every frame.
    fit: first the statistics from a sample of these frames' episodes (a new run); otherwise those in the encoder's
    buffers (a resumed run restored them). Whitened rows are float32 (they are few), the others
    float16 (they can be gigabytes)."""
    if fit and obs_encoder.standardise_frozen:
        fit_frozen_statistics(obs_encoder, featurizer, arrays, episode_ends, device, seed, max_frames=max_frames)
    out = np.empty((len(arrays["joints"]), obs_encoder.head_input_dim),
                   dtype=np.float32 if obs_encoder.whiten_dim else np.float16)
    for a, rows in frozen_rows(obs_encoder, featurizer, arrays, episode_ends, device, max_frames):
        out[a:a + len(rows)] = obs_encoder.frozen_input(torch.from_numpy(rows).to(device)).cpu().numpy()
    return out
