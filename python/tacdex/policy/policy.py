"""`Policy`: the trained diffusion policy at control rate.

    policy = Policy.load("runs/ours/policy")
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
privileged baseline only. Each of the policy's inputs (`inputs.py`) reads its keys and keeps
its own history: with the net-force input (`tactile.net_force_frames` = K) every call adds
its frame's net force and torque to a window of the last K, so `act` must be called at every
control step (as the data were recorded), not only when a chunk is due. Table III's
evaluation-time ablations are observation transforms applied before `act`
(`tacdex.bench.ablations`), not options of the policy.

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
from .arm_hand import ARM_POSE_NAMES
from .config import PolicyConfig
from .compiled import CompiledSampling
from .normalizer import RangeMonitor
from .obs_encoder import TactileFeaturizer
from .observation import FrameObservation


class Policy:
    def __init__(self, model, device: str | torch.device = "cpu", seed: int = 0,
                 num_inference_steps: Optional[int] = None, hand=None, normalize_quat: bool = True,
                 num_threads: Optional[int] = 1, jit: bool = True):
        # the policy's own copy: its eval mode, device, weight caches and compiled sampler never
        # reach the caller's model, which may go on training or serve other policies
        model = self.model = copy.deepcopy(model).to(device).eval()
        self.cfg: PolicyConfig = model.cfg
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
        # the hand that lays out the raw forces (the net-force input reads them without a tactile encoder)
        self._hand_source = self.featurizer if self.featurizer is not None else TactileFeaturizer((), hand)
        self.inputs = enc.inputs
        # each input's reader keeps its history (windows, the clock) across an episode's steps
        self.readers = {i.name: i.reader(self) for i in self.inputs}
        self.use_image = any("image" in i.observation_keys for i in self.inputs)
        norms = model.normalizer.norms
        self._monitored = [i.name for i in self.inputs if i.monitored]
        self.monitor = RangeMonitor([f"{k}.{n}" for k in self._monitored for n in norms[k].names])
        # the DDIM loop compiled once, here, so that no act() call pays for it
        self.compiled = CompiledSampling(num_threads) if jit else None
        if self.compiled is not None:
            with torch.inference_mode(), self._threads():
                model.prepare_sampling(self.compiled, 1, self.num_inference_steps)
        self.reset(seed)

    # -- loading --------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | os.PathLike, device: str | torch.device = "cpu", seed: int = 0, num_inference_steps: Optional[int] = None, hand=None, **kw) -> "Policy":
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
        return cls(model, device=device, seed=seed, num_inference_steps=num_inference_steps, hand=hand, **kw)

    # -- episode state --------------------------------------------------------------------
    def reset(self, seed: Optional[int] = None) -> None:
        """Start an episode: clears the observation history (the inputs' too) and the action
        chunk, and reseeds the sampling noise."""
        if seed is not None:
            self.seed = seed
        self.generator = torch.Generator(device=self.device).manual_seed(int(self.seed))
        self.history: collections.deque = collections.deque(maxlen=self.cfg.diffusion.n_obs_steps)
        self.actions: collections.deque = collections.deque()
        self.step = 0  # frames observed since reset: the episode clock's reading
        for reader in self.readers.values():
            reader.reset()
        self.n_inferences = 0
        self.monitor.reset()

    def range_report(self) -> dict:
        """Since `reset`: frames seen, frames with a normalised observation dim beyond
        [-1.1, 1.1], the largest |value| and the worst dims by name."""
        return self.monitor.summary()

    # -- observation -> per-frame tensors -------------------------------------------------
    @property
    def reads_force(self) -> bool:
        return "raw_force" in self.observation_keys

    @property
    def observation_keys(self) -> tuple:
        """The keys `act` reads from an observation (see `act` for their shapes): the inputs',
        proprioception's first."""
        ordered = sorted(self.inputs, key=lambda i: i.name != "proprio")
        return tuple(dict.fromkeys(k for i in ordered for k in i.observation_keys))

    def _frame(self, obs: Mapping[str, np.ndarray]) -> dict:
        need = self.observation_keys
        for k in need:
            if k not in obs:
                raise KeyError(f"observation lacks {k!r} (this policy reads {', '.join(need)})")
        view = FrameObservation(obs, self.n_joints, self._hand_source)
        frame = {}
        for i in self.inputs:
            v = self.readers[i.name].read(view)
            frame[i.name] = torch.from_numpy(v) if isinstance(v, np.ndarray) else v
        self.step += 1
        with torch.inference_mode():
            self.monitor.update(torch.cat([self.model.normalizer.normalize(k, frame[k]) for k in self._monitored]).numpy())
        return frame

    def _encode(self, frames: list) -> None:
        """Observation features of the frames that lack them, in one batch, kept with each frame
        (eval mode: a frame's features do not depend on its batch)."""
        todo = list({id(f): f for f in frames if "features" not in f}.values())  # the first frame is repeated
        if not todo:
            return
        inputs = {}
        for i in self.inputs:
            values = [f[i.name] for f in todo]
            inputs[i.name] = ({k: torch.stack([v[k] for v in values]).to(self.device) for k in values[0]}
                              if isinstance(values[0], Mapping) else torch.stack(values).to(self.device))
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
