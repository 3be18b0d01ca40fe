"""`Policy`: the trained diffusion policy at control rate.

    policy = Policy.load("runs/ours/policy")               # or ablation="spatial" / "force"
    policy.reset()
    while running:
        action = policy.act({"image": img, "joints": q, "raw_force": f, "arm_pose": pose})

`act` keeps the last `n_obs_steps` observations (the first one repeated at the start of an
episode) and the current action chunk; it runs the DDIM sampler only when the chunk is used
up (every `n_action_steps` calls), otherwise it returns the next action of the chunk.
Sampling noise comes from a generator seeded at `reset(seed)`, so a policy and its reloaded
checkpoint give identical actions for the same seed.

Observation keys `act` reads, for the policy's hand (`cfg.hand`, a `tacdex_core.Hand` with
J = `num_joints` joints and T = `num_taxels` taxels; LEAP: 16 and 120): `joints` (J,) rad in
driver order and `arm_pose` (7,) wrist position + wxyz quaternion, always; `image` (H, W, 3)
uint8 when the policy has vision; `raw_force` (T, 3) raw counts when it has a tactile encoder; `privileged` (P,) for the
privileged baseline only. With the net-force input (`tactile.net_force_frames` = K) every
call adds its frame's net force and torque to a window of the last K, so `act` must be
called at every control step (as the data were recorded), not only when a chunk is due.

Range monitor: every frame's normalised proprioception (and privileged state, and the
net-force input) is checked
against the training range [-1, 1]; `range_report()` says how many frames left it and by
how much, per dim, and the first frame of an episode beyond 3 warns with the dims' names.
A policy extrapolating in closed loop is the usual cause of a policy that fits its
demonstrations and fails on the robot.

Latency: each frame's observation features (vision, tactile, proprio) are computed once and
kept with the frame; the call just before a sampling call computes the features of its frame
(which the sampling call will read as history), so the sampling call encodes only the newest
frame. The sampling call runs with `num_threads` torch threads (default 1: at batch 1 the
U-Net is a chain of small operations, and one thread is the robust choice on a shared CPU,
where a second thread waiting at every operation's barrier for a busy core costs far more
than it gains; None keeps torch's setting). With `jit` (default) the DDIM loop runs as one
compiled graph on ONNX Runtime (`compiled.CompiledSampling`), exported at construction (a few
seconds, once per policy), the same actions to float32 rounding; where it cannot be compiled
the policy warns with the reason and samples eagerly.

The policy works on its own copy of the model it is given (eval mode, on `device`): the
caller's model is left exactly as it was, free to go on training or to serve other policies
with other settings.
"""
from __future__ import annotations

import collections
import copy
import os
from pathlib import Path
from typing import Mapping, Optional

import numpy as np
import torch

from .. import runstate
from ..config_overrides import RetiredOptionError
from ..errors import InputError, MissingInputError
from . import clock_input, net_force_input
from .config import ARM_POSE_NAMES, PolicyConfig
from .compiled import CompiledSampling
from .methods import EVAL_ABLATIONS
from .normalizer import RangeMonitor
from .obs_encoder import TactileFeaturizer, freeze_pose


class Policy:
    def __init__(self, model, ablation: Optional[str] = None, device: str | torch.device = "cpu", seed: int = 0,
                 num_inference_steps: Optional[int] = None, hand=None, normalize_quat: bool = True,
                 num_threads: Optional[int] = 1, jit: bool = True):
        if ablation is not None and ablation not in EVAL_ABLATIONS:
            raise ValueError(f"unknown evaluation-time ablation {ablation!r}; choose from {EVAL_ABLATIONS} or None")
        # the policy's own copy: its eval mode, device, weight caches and compiled sampler never
        # reach the caller's model, which may go on training or serve other policies
        model = self.model = copy.deepcopy(model).to(device).eval()
        self.cfg: PolicyConfig = model.cfg
        if ablation is not None and model.obs_encoder.tactile is None:
            raise ValueError(f"ablation {ablation!r} needs a policy with tactile input (method {self.cfg.method!r} has none)")
        self.ablation = ablation
        self.device = torch.device(device)
        self.seed = seed
        self.num_inference_steps = num_inference_steps or self.cfg.diffusion.num_inference_steps
        self.normalize_quat = normalize_quat
        self.num_threads = num_threads
        enc = model.obs_encoder
        # the hand the policy was trained for, unless the caller passes it (e.g. with its own URDF)
        hand = self.cfg.hand if hand is None else hand
        self.n_joints = self.cfg.proprio_dim - len(ARM_POSE_NAMES)
        self.featurizer = TactileFeaturizer(enc.tactile_keys, hand) if enc.tactile is not None else None
        self.use_image = enc.vision is not None
        self.use_privileged = self.cfg.privileged_dim > 0
        k = self.cfg.tactile.net_force_frames
        self.net_force = net_force_input.NetForceHistory(k) if k else None
        # tactile.window > 1: the frozen part's output is averaged over the last frames, as in training
        self.tactile_window = self.cfg.tactile.window if self.featurizer is not None else 1
        # the net-force input reads the forces even without a tactile encoder
        self._hand_source = self.featurizer if self.featurizer is not None else TactileFeaturizer((), hand)
        norms = model.normalizer.norms
        self._monitored = (["proprio"] + (["privileged"] if self.use_privileged else [])
                           + (["net_force"] if self.net_force is not None else []))
        self.monitor = RangeMonitor([f"{k}.{n}" for k in self._monitored for n in norms[k].names])
        # the DDIM loop compiled once, here, so that no act() call pays for it
        self.compiled = CompiledSampling(num_threads) if jit else None
        if self.compiled is not None:
            with torch.inference_mode(), self._threads():
                model.prepare_sampling(self.compiled, 1, self.num_inference_steps)
        self.reset(seed)

    # -- loading --------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | os.PathLike, device: str | torch.device = "cpu", ablation: Optional[str] = None,
             seed: int = 0, num_inference_steps: Optional[int] = None, hand=None, **kw) -> "Policy":
        """From a policy directory (`tacdex train`'s OUT/policy: model.safetensors beside
        config.json), its model.safetensors, or the run directory OUT; or, from earlier runs, a
        `policy.pt` or a training checkpoint `latest.pt` (its EMA weights when present). Nothing
        in the file runs: safetensors hold only tensors, and a .pt file is read with
        weights_only=True (anything but tensors and plain values is refused with an InputError)."""
        from .methods import build_model
        from .train import CHECKPOINT_FORMAT, POLICY_FORMAT

        p = _policy_path(path)
        if p.is_dir():
            config, _ = runstate.read_model_dir(p, POLICY_FORMAT)
            model = build_model(_policy_config(config, p / runstate.CONFIG_FILE), load_pretrained=False)
            runstate.load_model_weights(model, p)
        else:
            ck = runstate.load_torch_file(p, "policy")
            fmt = ck.get("format") if isinstance(ck, dict) else None
            if fmt == POLICY_FORMAT:
                state = ck["state_dict"]
            elif fmt == CHECKPOINT_FORMAT:
                state = ck["ema"] if ck.get("ema") is not None else ck["model"]
            else:
                raise InputError(f"{p} is not a tacdex policy (format {fmt!r})")
            model = build_model(_policy_config(ck.get("config"), p), load_pretrained=False)
            model.load_state_dict(state)
        return cls(model, ablation=ablation, device=device, seed=seed, num_inference_steps=num_inference_steps, hand=hand, **kw)

    # -- episode state --------------------------------------------------------------------
    def reset(self, seed: Optional[int] = None) -> None:
        """Start an episode: clears the observation history and the action chunk, reseeds the
        sampling noise, and forgets the spatial ablation's reference frame."""
        if seed is not None:
            self.seed = seed
        self.generator = torch.Generator(device=self.device).manual_seed(int(self.seed))
        self.history: collections.deque = collections.deque(maxlen=self.cfg.diffusion.n_obs_steps)
        self.actions: collections.deque = collections.deque()
        self._pose_ref = None
        self._joints_ref = None
        self.step = 0  # frames observed since reset: the episode clock's reading
        if self.net_force is not None:
            self.net_force.reset()
        self._frozen_tactile: collections.deque = collections.deque(maxlen=self.tactile_window)
        self.n_inferences = 0
        self.monitor.reset()

    def range_report(self) -> dict:
        """Since `reset`: frames seen, frames with a normalised observation dim beyond
        [-1.1, 1.1], the largest |value| and the worst dims by name."""
        return self.monitor.summary()

    # -- observation -> per-frame tensors -------------------------------------------------
    @property
    def reads_force(self) -> bool:
        return self.featurizer is not None or self.net_force is not None

    @property
    def observation_keys(self) -> tuple:
        """The keys `act` reads from an observation (see `act` for their shapes)."""
        return (("joints", "arm_pose") + (("image",) if self.use_image else ()) + (("raw_force",) if self.reads_force else ())
                + (("privileged",) if self.use_privileged else ()))

    def _frame(self, obs: Mapping[str, np.ndarray]) -> dict:
        reads_force = self.reads_force
        need = self.observation_keys
        for k in need:
            if k not in obs:
                raise KeyError(f"observation lacks {k!r} (this policy reads {', '.join(need)})")
        joints = _shaped(obs, "joints", (self.n_joints,))
        arm = _shaped(obs, "arm_pose", (len(ARM_POSE_NAMES),))
        frame = {"proprio": torch.from_numpy(np.concatenate([arm, joints]))}
        if self.use_privileged:
            frame["privileged"] = torch.from_numpy(np.asarray(obs["privileged"], dtype=np.float32).reshape(self.cfg.privileged_dim))
        raw = None
        if reads_force:
            raw = _shaped(obs, "raw_force", (int(self._hand_source.hand.num_taxels), 3))[None]
            if self.ablation == "force":
                raw = np.zeros_like(raw)
        if self.net_force is not None:
            if self._joints_ref is None:
                self._joints_ref = (joints.copy(), arm.copy())
            # the spatial ablation freezes the sensor poses: the net force rotates with the first frame's
            nf_joints, nf_arm = self._joints_ref if self.ablation == "spatial" else (joints, arm)
            value = net_force_input.frame_values(self._hand_source.hand, nf_joints[None], raw, nf_arm[None])[0]
            frame["net_force"] = torch.from_numpy(self.net_force.push(value))
        if self.cfg.clock_steps:
            frame[clock_input.KEY] = torch.from_numpy(clock_input.value(self.step, self.cfg.clock_steps))
        self.step += 1
        with torch.inference_mode():
            self.monitor.update(torch.cat([self.model.normalizer.normalize(k, frame[k]) for k in self._monitored]).numpy())
        if self.use_image:
            img = np.asarray(obs["image"])
            if img.ndim != 3:
                raise ValueError(f"image must be (H, W, 3) uint8, got shape {img.shape}")
            if img.shape[0] == 3 and img.shape[-1] != 3:
                img = img.transpose(1, 2, 0)
            frame["image"] = torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1)))
        if self.featurizer is not None:
            feats = self.featurizer(joints[None], raw)
            if self.ablation == "spatial":
                if self._pose_ref is None:
                    self._pose_ref = {k: np.array(v, copy=True) for k, v in feats.items()}
                feats = freeze_pose(feats, self._pose_ref, self.featurizer.layout)
            frame["tactile"] = {k: torch.from_numpy(np.ascontiguousarray(feats[k])).float()[0] for k in self.featurizer.keys}
            if self.tactile_window > 1:
                frame["tactile"] = self._windowed_frozen(frame["tactile"])
        return frame

    def _windowed_frozen(self, tactile: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """This frame's frozen tactile features (F,), averaged with those of the frames before
        it in the episode (`tactile.window` in all, fewer at its start); with
        `window_input='frame+mean'` the frame's own beside them (2F,); as the tactile head
        reads them (`ObsEncoder.frozen_input`: standardised, whitened)."""
        obs_encoder = self.model.obs_encoder
        with torch.inference_mode(), self._threads():
            z = obs_encoder.tactile.frozen_features({k: v[None].to(self.device) for k, v in tactile.items()})[0].float()
            self._frozen_tactile.append(z)
            mean = torch.stack(tuple(self._frozen_tactile)).mean(0)
            return obs_encoder.frozen_input((torch.cat([z, mean]) if obs_encoder.frame_and_mean else mean)[None])[0]

    def _encode(self, frames: list) -> None:
        """Observation features of the frames that lack them, in one batch, kept with each frame
        (eval mode: a frame's features do not depend on its batch)."""
        todo = list({id(f): f for f in frames if "features" not in f}.values())  # the first frame is repeated
        if not todo:
            return
        image = torch.stack([f["image"] for f in todo]).to(self.device) if self.use_image else None
        tac = None
        if self.tactile_window > 1:  # the frozen part's output, averaged (_windowed_frozen)
            tac = torch.stack([f["tactile"] for f in todo]).to(self.device)
        elif self.featurizer is not None:
            tac = {k: torch.stack([f["tactile"][k] for f in todo]).to(self.device) for k in self.featurizer.keys}
        proprio = torch.stack([f["proprio"] for f in todo]).to(self.device)
        priv = torch.stack([f["privileged"] for f in todo]).to(self.device) if self.use_privileged else None
        nf = torch.stack([f["net_force"] for f in todo]).to(self.device) if self.net_force is not None else None
        clock = torch.stack([f[clock_input.KEY] for f in todo]).to(self.device) if self.cfg.clock_steps else None
        inputs = dict(image=image, tactile=tac, proprio=proprio, privileged=priv, net_force=nf, clock=clock)
        if self.compiled is None:
            feats = self.model.frame_features(**inputs)
        else:
            feats = self.compiled.frame_encoder(self.model, inputs)(inputs)
        for f, x in zip(todo, feats):
            f["features"] = x

    def _threads(self):
        return _Threads(self.num_threads)

    # -- acting ---------------------------------------------------------------------------
    @torch.inference_mode()
    def predict_chunk(self) -> np.ndarray:
        """Sample a new action chunk (n_action_steps, action_dim) from the current history."""
        with self._threads():
            frames = list(self.history)
            self._encode(frames)
            cond = torch.cat([f["features"] for f in frames])[None]
            pred = self.model.sample(cond, self.generator, self.num_inference_steps, self.compiled)
        d = self.cfg.diffusion
        start = d.n_obs_steps - 1
        self.n_inferences += 1
        a = pred[0, start : start + d.n_action_steps].cpu().numpy().astype(np.float64)
        if self.normalize_quat:
            q = a[:, 3:7]
            a[:, 3:7] = q / np.maximum(np.linalg.norm(q, axis=1, keepdims=True), 1e-9)
        return a

    def act(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        """One control step: returns the action (action_dim,) [arm pos 3 | quat 4 | hand joints].

        `obs` holds the keys in `observation_keys`, each one frame:
        - "joints" (J,) measured joint angles, driver order (rad);
        - "arm_pose" (7,) measured wrist position (m) and wxyz quaternion;
        - "image" (H, W, 3) uint8 camera frame, for policies with vision;
        - "raw_force" (taxels, 3) raw counts in the hand description's sensor order, for
          policies that read touch (the tactile encoder or the net-force input);
        - "privileged" (P,) the simulator state, for the privileged baseline only.
        Call `reset()` at the start of every episode (the history and the clock restart)."""
        frame = self._frame(obs)
        if not self.history:
            for _ in range(self.cfg.diffusion.n_obs_steps):
                self.history.append(frame)
        else:
            self.history.append(frame)
        if not self.actions:
            self.actions.extend(self.predict_chunk())
        a = self.actions.popleft()
        if not self.actions and self.cfg.diffusion.n_obs_steps > 1:
            # the next call samples and reads this frame as history: encode it now
            with torch.inference_mode(), self._threads():
                self._encode([frame])
        return a


class _Threads:
    """torch's intra-op thread count set for a block and restored after it (None: unchanged)."""

    def __init__(self, n: Optional[int]):
        self.n = n

    def __enter__(self):
        self.prev = torch.get_num_threads()
        if self.n is not None and self.n != self.prev:
            torch.set_num_threads(self.n)

    def __exit__(self, *exc):
        if self.n is not None and self.n != self.prev:
            torch.set_num_threads(self.prev)


def _policy_path(path: str | os.PathLike) -> Path:
    """The policy directory or .pt file that `path` names (see `Policy.load`)."""
    from .train import POLICY_DIR

    p = Path(path)
    if p.name == runstate.MODEL_FILE and p.is_file():
        return p.parent
    if not p.exists():
        raise MissingInputError(f"no policy file {p}")
    if not p.is_dir() or (p / runstate.MODEL_FILE).exists():
        return p
    for inner in (p / POLICY_DIR, p / "policy.pt"):  # a run directory; policy.pt: one of an earlier tacdex
        if inner.exists():
            return inner
    raise MissingInputError(f"{p}: no policy in it (a policy directory holds {runstate.MODEL_FILE} and "
                            f"{runstate.CONFIG_FILE}; a run directory holds {POLICY_DIR}/)")


def _policy_config(d, source: Path) -> PolicyConfig:
    try:
        return PolicyConfig.from_dict(d)
    except RetiredOptionError as err:  # a PolicyConfig of an earlier version
        raise RetiredOptionError(f"{source}: {err}") from None
    except (ValueError, TypeError, AttributeError, KeyError) as err:  # not a PolicyConfig's layout
        raise InputError(f"{source}: not a policy config ({err})") from err


def _shaped(obs: Mapping[str, np.ndarray], key: str, shape: tuple) -> np.ndarray:
    """obs[key] as float32 of `shape` (the hand's sizes), or a ValueError naming both."""
    value = np.asarray(obs[key], dtype=np.float32)
    if value.size != int(np.prod(shape)):
        raise ValueError(f"observation {key!r} has shape {value.shape}; this policy's hand needs {shape}")
    return value.reshape(shape)
