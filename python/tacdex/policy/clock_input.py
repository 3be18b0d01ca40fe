"""The episode clock: an optional observation, the control step since the episode started,
clipped at ``PolicyConfig.clock_steps``.

Why it exists. A diffusion policy sees the last two frames. When a demonstration pauses,
those frames look the same at every step of the pause, so the policy cannot tell how long it
has paused. On the touch task (sort) the expert holds the lifted block still for 1.3 s to
weigh it. The policies left that pause about ten steps early, carrying the block sideways
before the weight could be read: traced in tacdex.experiments.trace_rollout, the policy grasped
at step 14-16 where the expert grasps at 25, and started the carry during the lift. A
privileged policy given the heavy flag only once the block had been held up for 10 steps
completed 47/50, so a late decision is not hard in itself: the flag's step from 0 to +-1
was the timing the policy lacked.

A robot always knows its own clock, so the input costs nothing on the rig. It is clipped
at the longest demonstration (``clock_steps=-1`` resolves to that when training starts), so
that an episode running past its demonstrations reads as their last step, never as a
value outside the training range.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from .observation import InputReader, NormalizerSpec, ObservationInput

KEY = "clock"
NAME = "clock.step"
KIND = "steps"


def episode_steps(episode_ends: Sequence[int]) -> np.ndarray:
    """(n_steps,) the index of each buffer row within its episode."""
    ends = np.asarray(episode_ends, dtype=np.int64)
    starts = np.concatenate([[0], ends[:-1]])
    lengths = ends - starts
    return np.arange(int(ends[-1]) if len(ends) else 0) - np.repeat(starts, lengths)


def longest_episode(episode_ends: Sequence[int]) -> int:
    """The last step index of the longest episode (what ``clock_steps=-1`` resolves to)."""
    ends = np.asarray(episode_ends, dtype=np.int64)
    if len(ends) == 0:
        raise ValueError("the data hold no episodes: the episode clock has nothing to resolve clock_steps=-1 from")
    return int(np.diff(np.concatenate([[0], ends])).max()) - 1


def buffer_input(episode_ends: Sequence[int], clip: int) -> np.ndarray:
    """(n_steps, 1) float32: each row's step within its episode, clipped at `clip`."""
    if clip < 1:
        raise ValueError(f"the episode clock needs clock_steps >= 1, got {clip}")
    return np.minimum(episode_steps(episode_ends), clip).astype(np.float32)[:, None]


def value(step: int, clip: int) -> np.ndarray:
    """The clock input (1,) at a rollout's `step` (0 at the first observation)."""
    return np.array([min(int(step), int(clip))], dtype=np.float32)


class ClockInput(ObservationInput):
    """The episode clock as the policy declares it (`observation.ObservationInput`): on with
    `clock_steps` > 0 (-1 is resolved from the data before a model is built)."""

    name, label = KEY, "clock"
    setting = "clock_steps"
    missing = "this policy reads the episode clock (clock_steps > 0): the observation needs 'clock'"

    @classmethod
    def enabled(cls, cfg) -> bool:
        return bool(cfg.clock_steps)

    def width(self, encoder) -> int:
        return 1

    def normalizer_spec(self) -> NormalizerSpec:
        return NormalizerSpec([KIND], [NAME])

    def frame_array(self, buffer, hand) -> np.ndarray:
        return buffer_input(buffer.episode_ends, self.cfg.clock_steps)

    def reader(self, policy) -> InputReader:
        return _ClockReader(policy, self.cfg.clock_steps)


class _ClockReader(InputReader):
    """The policy's count of frames observed since its `reset` (`Policy.step`: 0 at an
    episode's first observation), clipped."""

    def __init__(self, policy, clip: int):
        self.policy, self.clip = policy, clip

    def read(self, frame) -> np.ndarray:
        return value(self.policy.step, self.clip)
