"""What one input of the policy is: an `ObservationInput` declares, for one kind of
observation feature, everything the policy does with it, so that the observation encoder,
the normaliser, `Policy.act` and the training loop iterate over the inputs instead of naming
them.

An input says:

- `name`: the key of its values in a frame, a training batch, the normaliser and
  `DiffusionPolicyModel.frame_features`; `label`, its block in `ObsEncoder.feature_blocks`;
- `enabled(cfg)`: whether a `PolicyConfig`'s settings turn it on (`setting` names the
  setting; an input with none is on where `PolicyConfig.inputs` lists it); its settings are
  read from that config;
- `width(encoder)`: its features per frame (0: read and watched, not a feature);
- `normalizer_spec()`: the policy's range normaliser's spec for its values (None: not normalised);
- `buffer_keys`: the replay-buffer keys the training windows must carry for it, and
  `frame_array(buffer, hand)`: for an input computed from the buffer rather than stored in it
  (proprioception, the net force, the clock), its value at every buffer step (n_steps, ...);
- `frozen_array(...)`: its value at every training frame where the model computes it with
  fixed weights (the frozen tactile encoder's output), cached once when training starts;
- `batch_value(window, featurizer)`: its value in a training batch (B, To, ...) from the
  windows: by default the array of its name (a buffer key, its `frame_array` or its
  `frozen_array`);
- `features(encoder, value)`: its (normalised) values (N, ...) -> features (N, width);
- `reader(policy)`: its value for one observation at `act` time (`InputReader`), with the
  history it keeps across an episode's steps (a window of frames, a step count).

The inputs of a policy are `inputs.policy_inputs(cfg)`: those `PolicyConfig.inputs` lists,
in its order, which is the order of the features (unset: those the settings turn on, in the
order of `inputs.INPUTS`); a new input is a subclass in a file of its own,
`inputs.register(TheInput)`, and its name in the configs that read it.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Mapping, Optional

import numpy as np


@dataclass
class NormalizerSpec:
    """What one key of the normaliser holds: per-dim kinds and names, and whether constant
    dims are held (actions) or floored like the rest (observations)."""

    kinds: list
    names: list
    hold_constant: bool = False

    @property
    def dim(self) -> int:
        return len(self.kinds)


class InputReader:
    """One input at `act` time: `read(frame)` gives this step's value (without the batch
    dimension); `reset()` starts an episode."""

    def reset(self) -> None:
        pass

    def read(self, frame: "FrameObservation"):
        """This frame's value: a numpy array, a tensor, or a dict of tensors (`Policy` makes
        arrays tensors)."""
        raise NotImplementedError


class ObservationInput:
    name: ClassVar[str] = ""
    label: ClassVar[str] = ""
    #: the setting that turns it on (for the error where `PolicyConfig.inputs` disagrees);
    #: "" where its name in `PolicyConfig.inputs` does
    setting: ClassVar[str] = ""
    #: the observation keys `act` reads for it (`Policy.observation_keys`)
    observation_keys: ClassVar[tuple] = ()
    #: the replay-buffer keys the training windows carry for it (`PolicyDataset`)
    buffer_keys: ClassVar[tuple] = ()
    #: whether `Policy`'s range monitor watches its normalised values
    monitored: ClassVar[bool] = False
    #: the error when a batch or frame lacks it
    missing: ClassVar[str] = ""

    def __init__(self, cfg):
        self.cfg = cfg

    @classmethod
    def enabled(cls, cfg) -> bool:
        """Whether `cfg`'s settings turn it on: by default, where `cfg.inputs` lists it."""
        return cls.name in (cfg.inputs or ())

    def built(self, encoder) -> bool:
        """Whether the observation encoder `encoder` has what this input needs (a camera or
        tactile module it was built with)."""
        return True

    def width(self, encoder) -> int:
        raise NotImplementedError

    def normalizer_spec(self) -> Optional[NormalizerSpec]:
        return None

    def frame_array(self, buffer, hand) -> Optional[np.ndarray]:
        return None

    def frozen_array(self, obs_encoder, featurizer, arrays: Mapping[str, np.ndarray], episode_ends, device, fit: bool,
                     seed: int) -> Optional[np.ndarray]:
        """Its value at every frame of a training set's `arrays`, computed by the model with
        weights that training does not change, or None (computed at every step). `fit`: a new
        run, whose statistics of those values are still to be fitted."""
        return None

    def batch_value(self, window: Mapping[str, "torch.Tensor"], featurizer):
        """Its value in a training batch from the dataset's windows {key: (B, To, ...)};
        `featurizer` featurises the policy's hand for its tactile encoder (None: it has none)."""
        return window.get(self.name)

    def features(self, encoder, value):
        return value

    def reader(self, policy) -> InputReader:
        raise NotImplementedError


class FrameObservation:
    """One observation as the inputs read it: each array checked against the policy's hand
    once, however many inputs read it.

    Optional keys: `sensor_joints` (J,) and `sensor_arm_pose` (7,), the joints and wrist pose
    the tactile sensors' poses are computed from (default: `joints` and `arm_pose`). They
    let an observation transform move the sensors without moving the proprioception: Table
    III's spatial ablation (`tacdex.bench.ablations`) holds them at the episode's first frame."""

    def __init__(self, obs: Mapping[str, np.ndarray], n_joints: int, hand_source):
        self.obs, self.n_joints, self.hand_source = obs, n_joints, hand_source
        self._cache: dict = {}

    def __getitem__(self, key: str):
        return self.obs[key]

    def __contains__(self, key: str) -> bool:
        return key in self.obs

    def _get(self, key: str, shape_of) -> np.ndarray:
        if key not in self._cache:
            self._cache[key] = shaped(self.obs, key, shape_of())
        return self._cache[key]

    def joints(self) -> np.ndarray:
        return self._get("joints", lambda: (self.n_joints,))

    def arm_pose(self) -> np.ndarray:
        return self._get("arm_pose", lambda: (7,))

    def raw_force(self) -> np.ndarray:
        """(1, T, 3) float32 raw counts."""
        if "raw_force" not in self._cache:
            self._cache["raw_force"] = shaped(self.obs, "raw_force", (int(self.hand_source.hand.num_taxels), 3))[None]
        return self._cache["raw_force"]

    def sensor_joints(self) -> np.ndarray:
        return self._get("sensor_joints", lambda: (self.n_joints,)) if "sensor_joints" in self.obs else self.joints()

    def sensor_arm_pose(self) -> np.ndarray:
        return self._get("sensor_arm_pose", lambda: (7,)) if "sensor_arm_pose" in self.obs else self.arm_pose()


def shaped(obs: Mapping[str, np.ndarray], key: str, shape: tuple) -> np.ndarray:
    """obs[key] as float32 of `shape` (the hand's sizes), or a ValueError naming both."""
    value = np.asarray(obs[key], dtype=np.float32)
    if value.size != int(np.prod(shape)):
        raise ValueError(f"observation {key!r} has shape {value.shape}; this policy's hand needs {shape}")
    return value.reshape(shape)
