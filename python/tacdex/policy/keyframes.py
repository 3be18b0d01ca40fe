"""Keyframe weighting: train more often on the windows where the demonstrations decide.

Why. Behaviour cloning from proprioception plus a hidden cue learns a shortcut first: after a
decision, the hand's own motion tells where it is going, and before it the actions do not
depend on the cue. Only the few windows that straddle the decision need the cue, so the
loss is nearly at its minimum without it ("copycat" policies; Wen et al., "Keyframe-Focused
Visual Imitation Learning", ICML 2021, weight training samples by how badly a copycat
predictor does on them). On the sort task about a tenth of the windows straddle the
weighing, and a diffusion policy *given* the hidden flag went to the wrong zone as often as
a blind replay (results/small-sort).

How. The copycat predictor here is nearest-neighbour regression from the window's
proprioception (the `n_obs_steps` frames, normalised) to its action chunk (normalised), with
the neighbours taken from *other* episodes. Its squared error on a window is large where
episodes in the same proprioceptive state went on differently: decisions (and the expert's
random variation). The error above the median window's is the excess; windows are drawn
with probability proportional to `1 + boost * excess / mean(excess)`, with replacement, one
epoch's worth per epoch, so the boosted windows get `boost / (1 + boost)` of the draws. No task
labels are used, so it is the same for every task and method.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..runstate import save_figure
from .replay_buffer import window_index


@dataclass
class KeyframeWeights:
    """Per-window sampling weights (mean 1) and what they came from."""

    weights: np.ndarray  # (N,) float64, mean 1
    error: np.ndarray  # (N,) the copycat predictor's squared error per window
    step_in_episode: np.ndarray  # (N,) the window's current step (for pictures and reports)

    def summary(self, top: int = 5) -> dict:
        order = np.argsort(-self.error)
        by_step = mean_by_step(self.step_in_episode, self.weights)
        return {"windows": int(len(self.weights)), "max_weight": round(float(self.weights.max()), 3),
                "share_above_2": round(float((self.weights > 2).mean()), 4),
                "top_steps": [int(self.step_in_episode[i]) for i in order[:top]],
                "heaviest_step": int(np.argmax(by_step))}


def mean_by_step(step: np.ndarray, values: np.ndarray) -> np.ndarray:
    counts = np.bincount(step)
    return np.bincount(step, weights=values) / np.maximum(counts, 1)


def copycat_error(obs: np.ndarray, chunks: np.ndarray, episode: np.ndarray, k: int = 5, block: int = 1024) -> np.ndarray:
    """Squared error of k-nearest-neighbour regression obs -> chunk, neighbours from other
    episodes only. obs (N, D), chunks (N, C), episode (N,) ints. Returns (N,)."""
    n = len(obs)
    if len(np.unique(episode)) < 2:
        raise ValueError("keyframe weighting needs at least two training episodes (neighbours come from other episodes)")
    x = torch.from_numpy(np.ascontiguousarray(obs, dtype=np.float32))
    y = torch.from_numpy(np.ascontiguousarray(chunks, dtype=np.float32))
    ep = torch.from_numpy(np.asarray(episode))
    k = min(k, int((ep != ep[0]).sum()))  # at most the windows outside the first episode
    err = np.empty(n, dtype=np.float64)
    for s in range(0, n, block):
        d = torch.cdist(x[s : s + block], x)
        d[ep[s : s + block, None] == ep[None, :]] = float("inf")
        idx = d.topk(k, dim=1, largest=False).indices
        pred = y[idx].mean(dim=1)
        err[s : s + block] = ((pred - y[s : s + block]) ** 2).mean(dim=1).double().numpy()
    return err


def keyframe_weights(dataset, normalizer, boost: float, k: int = 5) -> KeyframeWeights:
    """Sampling weights for `dataset` (a PolicyDataset) from its windows' proprioception and
    actions, normalised by the fitted `normalizer`."""
    if boost < 0:
        raise ValueError(f"train.keyframe_boost must be >= 0, got {boost}")
    a = dataset.arrays
    proprio = np.concatenate([a["arm_pose"], a["joints"]], axis=-1).astype(np.float32)
    action = a["action"].astype(np.float32)
    dev = next(iter(normalizer.buffers()), torch.empty(0)).device
    with torch.no_grad():
        proprio_n = normalizer.normalize("proprio", torch.from_numpy(proprio).to(dev)).cpu().numpy()
        action_n = normalizer.normalize("action", torch.from_numpy(action).to(dev)).cpu().numpy()
    rows = dataset.indices
    idx = np.stack([window_index(r, dataset.horizon) for r in rows])  # (N, horizon) buffer indices
    obs = proprio_n[idx[:, : dataset.n_obs]].reshape(len(rows), -1)
    chunks = action_n[idx].reshape(len(rows), -1)
    ends = np.asarray(dataset.episode_ends)
    cur = idx[:, dataset.n_obs - 1]  # the window's current frame
    episode = np.searchsorted(ends, cur, side="right")
    starts = np.concatenate([[0], ends[:-1]])
    err = copycat_error(obs, chunks, episode, k=k)
    # only the error above the typical (median) window counts: the typical error is the
    # demonstrations' noise and variation, which no observation explains
    excess = np.maximum(err / max(float(np.median(err)), 1e-12) - 1.0, 0.0)
    w = 1.0 + boost * excess / max(float(excess.mean()), 1e-12)
    return KeyframeWeights(weights=w / w.mean(), error=err, step_in_episode=(cur - starts[episode]).astype(np.int64))


def plot_weights(kw: KeyframeWeights, path, title: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by_step = mean_by_step(kw.step_in_episode, kw.weights)
    fig, ax = plt.subplots(figsize=(7, 3))
    ax.plot(np.arange(len(by_step)), by_step, color="tab:red")
    ax.axhline(1.0, color="0.6", lw=0.8, ls="--")
    ax.set_xlabel("step in episode (the window's current frame)")
    ax.set_ylabel("mean sampling weight")
    ax.set_title(title or "keyframe weights: how often each step is trained on, relative to uniform", fontsize=9)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


__all__ = ["KeyframeWeights", "copycat_error", "keyframe_weights", "plot_weights"]
