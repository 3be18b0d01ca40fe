"""The policy's inputs: the camera, the tactile encoder, proprioception, the privileged
state, then the hand-computed ones (the net force, `net_force_input.py`; the episode clock,
`clock_input.py`), each an `ObservationInput` (`observation.py` says what one declares).

    input_names(cfg)          # the names a PolicyConfig lists (`PolicyConfig.inputs`), checked
    policy_inputs(cfg)        # those inputs, in the order of their features
    register(MyInput)         # a new input: read by the configs that list it

`PolicyConfig.inputs` lists a policy's inputs by name, in the order of their features. Left
unset (None, as in every config saved before it), it is those the settings turn on, in the
order of `INPUTS`; training writes that list into the run's config.json. A listed built-in
input must be one its setting turns on, and one its setting turns on must be listed, so a
list never disagrees with the settings it sits beside. A new input is a subclass of
`observation.ObservationInput` in a file of its own, registered here (`INPUTS`) or by
`register` from the file that defines it, and read by the configs that list it
(tests/test_policy_inputs.py).
"""
from __future__ import annotations

import collections
from typing import Optional

import numpy as np
import torch

from .clock_input import ClockInput
from .arm_hand import arm_hand_layout
from .frozen_cache import frozen_head_inputs
from .net_force_input import NetForceInput
from .observation import FrameObservation, InputReader, NormalizerSpec, ObservationInput
from .obs_encoder import freeze_pose


class CameraInput(ObservationInput):
    """The camera image through the vision backbone (`vision.py`): (3, H, W) uint8 per frame."""

    name, label = "image", "camera"
    setting = "vision.backbone"
    observation_keys = buffer_keys = ("image",)
    missing = "this policy has a vision backbone: the observation needs an 'image'"

    @classmethod
    def enabled(cls, cfg) -> bool:
        return cfg.vision.backbone != "none"

    def built(self, encoder) -> bool:
        return encoder.vision is not None

    def width(self, encoder) -> int:
        return int(encoder.vision.out_dim)

    def features(self, encoder, value):
        return encoder.camera_features(value)

    def reader(self, policy) -> InputReader:
        return _ImageReader()


class _ImageReader(InputReader):
    def read(self, frame: FrameObservation):
        img = np.asarray(frame["image"])
        if img.ndim != 3:
            raise ValueError(f"image must be (H, W, 3) uint8, got shape {img.shape}")
        if img.shape[0] == 3 and img.shape[-1] != 3:
            img = img.transpose(1, 2, 0)
        return np.ascontiguousarray(img.transpose(2, 0, 1))


class TactileInput(ObservationInput):
    """The tactile encoder (`tactile.encoder`) over the Rust core's featurised arrays of the
    raw counts; with `tactile.freeze` and `tactile.window` > 1 the frozen part's output
    averaged over the last frames (`ObsEncoder.tactile_block` says what a value may be)."""

    name, label = "tactile", "tactile encoder"
    setting = "tactile.encoder"
    observation_keys = ("joints", "raw_force")
    buffer_keys = ("joints", "raw_force")
    missing = "this policy has a tactile encoder: the observation needs tactile input"

    @classmethod
    def enabled(cls, cfg) -> bool:
        return cfg.tactile.encoder is not None

    def built(self, encoder) -> bool:
        return encoder.tactile is not None

    def width(self, encoder) -> int:
        return int(encoder.tactile.out_dim)

    def features(self, encoder, value):
        return encoder.tactile_block(value)

    def frozen_array(self, obs_encoder, featurizer, arrays, episode_ends, device, fit, seed):
        """With `tactile.freeze`: what the tactile head reads at every frame (`frozen_cache.py`)."""
        if not self.cfg.tactile.freeze:
            return None
        return frozen_head_inputs(obs_encoder, featurizer, arrays, episode_ends, device, fit=fit, seed=seed)

    def batch_value(self, window, featurizer):
        """The cached head input (`frozen_array`), or the featurised joints and raw forces."""
        if self.name in window:
            return window[self.name].float()
        B, To = window["joints"].shape[:2]
        raw = window["raw_force"]
        feats = featurizer(window["joints"].reshape(B * To, -1).numpy(), raw.reshape(B * To, *raw.shape[2:]).numpy())
        return {k: torch.from_numpy(np.ascontiguousarray(v)).float().reshape(B, To, *v.shape[1:])
                for k, v in feats.items() if k in featurizer.keys}

    def reader(self, policy) -> InputReader:
        return _TactileReader(policy)


class _TactileReader(InputReader):
    """Featurises each frame (the sensors at `sensor_joints`, see `FrameObservation`) and,
    with `tactile.window` > 1, averages the frozen part's output over the window."""

    def __init__(self, policy):
        self.policy = policy
        self.featurizer = policy.featurizer
        self.window = int(policy.cfg.tactile.window)
        self.reset()

    def reset(self) -> None:
        self._frozen: collections.deque = collections.deque(maxlen=self.window)
        self._ref = self._ref_joints = self._first_joints = None

    def read(self, frame: FrameObservation):
        joints, raw = frame.joints(), frame.raw_force()
        ablation = self.policy.model.obs_encoder.ablation  # trained without it: read without it (train.py)
        if ablation == "force":
            raw = np.zeros_like(raw)
        if self._first_joints is None:
            self._first_joints = np.array(joints, copy=True)
        feats = self.featurizer(joints[None], raw)
        # the sensor poses of other joints (only the poses: the forces are this frame's): an
        # evaluation-time ablation's, or the spatial ablation's episode start
        at = frame.sensor_joints() if "sensor_joints" in frame else self._first_joints if ablation == "spatial" else None
        if at is not None:
            if self._ref is None or not np.array_equal(self._ref_joints, at):
                self._ref = ({k: np.array(v, copy=True) for k, v in feats.items()} if np.array_equal(at, joints)
                             else self.featurizer(at[None], raw))
                self._ref_joints = at.copy()
            feats = freeze_pose(feats, self._ref, self.featurizer.layout)
        tactile = {k: torch.from_numpy(np.ascontiguousarray(feats[k])).float()[0] for k in self.featurizer.keys}
        return self._windowed(tactile) if self.window > 1 else tactile

    def _windowed(self, tactile) -> torch.Tensor:
        """This frame's frozen tactile features (F,), averaged with those of the frames before
        it in the episode (`tactile.window` in all, fewer at its start); with
        `window_input='frame+mean'` the frame's own beside them (2F,); as the tactile head
        reads them (`ObsEncoder.frozen_input`: standardised, whitened)."""
        policy = self.policy
        obs_encoder = policy.model.obs_encoder
        with torch.inference_mode(), policy._threads():
            z = obs_encoder.tactile.frozen_features({k: v[None].to(policy.device) for k, v in tactile.items()})[0].float()
            self._frozen.append(z)
            mean = torch.stack(tuple(self._frozen)).mean(0)
            return obs_encoder.frozen_input((torch.cat([z, mean]) if obs_encoder.frame_and_mean else mean)[None])[0]


class ProprioInput(ObservationInput):
    """[arm pose 7 | hand joints], normalised. Always read and watched by the range monitor;
    a feature unless `use_proprio` is off."""

    name, label = "proprio", "proprio"
    observation_keys = buffer_keys = ("joints", "arm_pose")
    monitored = True

    @classmethod
    def enabled(cls, cfg) -> bool:
        return True  # always read (use_proprio=false leaves it out of the features alone)

    def width(self, encoder) -> int:
        return int(self.cfg.proprio_dim) if self.cfg.use_proprio else 0

    def normalizer_spec(self) -> Optional[NormalizerSpec]:
        names, kinds = arm_hand_layout(self.cfg.proprio_dim)
        return NormalizerSpec(kinds, names)

    def frame_array(self, buffer, hand) -> np.ndarray:
        return np.concatenate([buffer["arm_pose"][:], buffer["joints"][:]], axis=-1).astype(np.float32)

    def reader(self, policy) -> InputReader:
        return _ProprioReader()


class _ProprioReader(InputReader):
    def read(self, frame: FrameObservation):
        return np.concatenate([frame.arm_pose(), frame.joints()])


class PrivilegedInput(ObservationInput):
    """The simulator's privileged state (the task's `privileged()` vector): the privileged
    baseline's input, `privileged_dim` wide."""

    name, label = "privileged", "privileged"
    setting = "privileged_dim"
    observation_keys = buffer_keys = ("privileged",)
    monitored = True
    missing = "this policy reads privileged state: the observation needs 'privileged'"

    @classmethod
    def enabled(cls, cfg) -> bool:
        return bool(cfg.privileged_dim)

    def width(self, encoder) -> int:
        return int(self.cfg.privileged_dim)

    def normalizer_spec(self) -> Optional[NormalizerSpec]:
        n = self.cfg.privileged_dim
        return NormalizerSpec(["state"] * n, [f"privileged[{i}]" for i in range(n)])

    def reader(self, policy) -> InputReader:
        return _PrivilegedReader(int(self.cfg.privileged_dim))


class _PrivilegedReader(InputReader):
    def __init__(self, dim: int):
        self.dim = dim

    def read(self, frame: FrameObservation):
        return np.asarray(frame["privileged"], dtype=np.float32).reshape(self.dim)


#: every input; the order of the features where a config does not list its inputs
INPUTS: list[type[ObservationInput]] = [CameraInput, TactileInput, ProprioInput, PrivilegedInput, NetForceInput, ClockInput]


def register(cls: type[ObservationInput]) -> type[ObservationInput]:
    """Add an input after the others (usable as a class decorator): the configs that list it
    read it. Its name must be new."""
    if any(c.name == cls.name for c in INPUTS if c is not cls):
        raise ValueError(f"an observation input named {cls.name!r} is registered already")
    if cls not in INPUTS:
        INPUTS.append(cls)
    return cls


def unregister(cls: type[ObservationInput]) -> None:
    INPUTS.remove(cls)


def input_names(cfg) -> tuple[str, ...]:
    """The names of `cfg`'s inputs, in the order of their features: `cfg.inputs`, or where it
    is None, those its settings turn on. A ValueError names a listed input that is not
    registered, or one on which the list and the settings disagree."""
    if cfg.inputs is None:
        return tuple(cls.name for cls in INPUTS if cls.enabled(cfg))
    names = tuple(cfg.inputs)
    known = {cls.name: cls for cls in INPUTS}
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ValueError(f"inputs: no observation input is named {unknown[0]!r}; the inputs are {', '.join(known)} "
                         "(a new one is registered by tacdex.policy.inputs.register)")
    if len(set(names)) != len(names) or not names:
        raise ValueError(f"inputs must name distinct inputs, at least one, got {names}")
    for name, cls in known.items():
        on, listed = cls.enabled(cfg), name in names
        if on and not listed:
            why = f"{cls.setting} turns it on" if cls.setting else "it is always read"
            raise ValueError(f"inputs={names} leaves out {name!r}, but {why}: list it, or set inputs=none "
                             "for the inputs the settings turn on")
        if listed and not on:
            raise ValueError(f"inputs={names} lists {name!r}, but {cls.setting} leaves it off")
    return names


def policy_inputs(cfg) -> list[ObservationInput]:
    """The inputs of `cfg` (`input_names`), in feature order, each holding `cfg`."""
    known = {cls.name: cls for cls in INPUTS}
    return [known[name](cfg) for name in input_names(cfg)]
