"""Table III's evaluation-time ablations, as observation transforms: the bench's evaluation
(`rollout.load_policy`) puts one between the simulator and a trained `ours` policy, which
sees the transformed observation and knows nothing of the ablation.

- ``force``: every raw force count zeroed (the tactile encoder's input and the net force);
- ``spatial``: the sensor poses frozen at the episode's first frame: the observation carries
  `sensor_joints` and `sensor_arm_pose` (`policy.observation.FrameObservation`) held at that
  frame's joints and wrist pose, so the pose-dependent parts of the tactile features (and the
  net force's rotation) stay where they were while the forces and the proprioception move.

The names are `EVAL_ABLATIONS` (the `evaluation` rows of `tacdex.policy.methods.METHODS`).
"""
from __future__ import annotations

from typing import Mapping, Optional

import numpy as np

from ..policy.methods import EVAL_ABLATIONS


class ZeroForces:
    """The ``force`` ablation: `raw_force` all zeros."""

    def reset(self) -> None:
        pass

    def __call__(self, obs: Mapping[str, np.ndarray]) -> dict:
        return {**obs, "raw_force": np.zeros_like(np.asarray(obs["raw_force"], dtype=np.float32))}


class FreezeSensorPoses:
    """The ``spatial`` ablation: the sensors at the joints and wrist pose of the episode's
    first observation."""

    def reset(self) -> None:
        self.first: Optional[tuple] = None

    def __call__(self, obs: Mapping[str, np.ndarray]) -> dict:
        if self.first is None:
            self.first = (np.array(obs["joints"], copy=True), np.array(obs["arm_pose"], copy=True))
        return {**obs, "sensor_joints": self.first[0], "sensor_arm_pose": self.first[1]}


#: one transform per name of EVAL_ABLATIONS (tests/test_policy_methods.py checks it)
TRANSFORMS = {"force": ZeroForces, "spatial": FreezeSensorPoses}


def ablation_transform(name: str):
    if name not in TRANSFORMS:
        raise ValueError(f"unknown evaluation-time ablation {name!r}; choose from {EVAL_ABLATIONS} or None")
    return TRANSFORMS[name]()


class AblatedPolicy:
    """A policy that acts on transformed observations: `reset` and `act` as the policy's, the
    transform reset with it at each episode."""

    def __init__(self, policy, ablation: str):
        self.transform = ablation_transform(ablation)
        if getattr(policy, "featurizer", None) is None:
            method = getattr(getattr(policy, "cfg", None), "method", "?")
            raise ValueError(f"ablation {ablation!r} needs a policy with tactile input (method {method!r} has none)")
        self.policy, self.ablation = policy, ablation
        self.transform.reset()

    def __getattr__(self, name: str):  # use_image, range_report, cfg, ...: the policy's
        return getattr(self.policy, name)

    def reset(self, seed: Optional[int] = None) -> None:
        self.transform.reset()
        self.policy.reset(seed)

    def act(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        return self.policy.act(self.transform(obs))
