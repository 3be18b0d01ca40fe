"""The diffusion policy network: observation encoder + conditional U-Net + normaliser, with
diffusers' DDPM scheduler for training and DDIM for inference."""
from __future__ import annotations

from typing import Mapping, Optional

import torch
from torch import nn
import torch.nn.functional as F
from diffusers import DDIMScheduler, DDPMScheduler

from .arm_hand import arm_hand_layout
from .config import PolicyConfig
from .inputs import policy_inputs
from .normalizer import Normalizer
from .observation import NormalizerSpec
from .obs_encoder import ObsEncoder
from .unet import ConditionalUnet1D


def ddim_coefficients(sched: DDIMScheduler) -> Optional[list]:
    """Per step of `sched.timesteps` (after `set_timesteps`): (sqrt(a_t), sqrt(1 - a_t),
    sqrt(a_prev), sqrt(1 - a_prev)) as Python floats, computed in float32 as
    `DDIMScheduler.step` does, for its update with eta = 0 (deterministic: it draws no noise).
    None where the configuration needs more than that closed form (thresholding,
    v-prediction)."""
    c = sched.config
    if c.thresholding or c.prediction_type not in ("epsilon", "sample"):
        return None
    out = []
    step = c.num_train_timesteps // sched.num_inference_steps
    for t in sched.timesteps.tolist():
        a = sched.alphas_cumprod[t]
        prev = t - step
        a_prev = sched.alphas_cumprod[prev] if prev >= 0 else sched.final_alpha_cumprod
        a_prev = torch.as_tensor(a_prev, dtype=a.dtype)
        out.append((float(a ** 0.5), float((1 - a) ** 0.5), float(a_prev ** 0.5), float((1 - a_prev) ** 0.5)))
    return out


def normalizer_specs(cfg: PolicyConfig) -> dict:
    """The normaliser's keys: the actions (constant dims held), then each input of `cfg` that
    declares a spec (proprioception, the privileged state, the net force, the clock, ...)."""
    names, kinds = arm_hand_layout(cfg.action_dim)
    specs = {"action": NormalizerSpec(kinds, names, hold_constant=True)}
    for i in policy_inputs(cfg):
        spec = i.normalizer_spec()
        if spec is not None:
            specs[i.name] = spec
    return specs


class DiffusionPolicyModel(nn.Module):
    def __init__(self, cfg: PolicyConfig, tactile_encoder: Optional[nn.Module] = None):
        super().__init__()
        cfg.validate()
        if cfg.privileged_dim < 0:
            raise ValueError("privileged_dim=-1 (from the data) must be resolved before the model is built "
                             "(tacdex.policy.train does it from the replay buffer)")
        if cfg.clock_steps < 0:
            raise ValueError("clock_steps=-1 (the longest demonstration) must be resolved before the model is built "
                             "(tacdex.policy.train does it from the replay buffer)")
        self.cfg = cfg
        d = cfg.diffusion
        self.normalizer = Normalizer(normalizer_specs(cfg))
        self.obs_encoder = ObsEncoder(cfg, tactile_encoder, policy_inputs(cfg))
        self.unet = ConditionalUnet1D(
            cfg.action_dim,
            global_cond_dim=self.obs_encoder.feature_dim * d.n_obs_steps,
            down_dims=tuple(cfg.unet.down_dims),
            kernel_size=cfg.unet.kernel_size,
            n_groups=cfg.unet.n_groups,
            diffusion_step_embed_dim=cfg.unet.diffusion_step_embed_dim,
            cond_predict_scale=cfg.unet.cond_predict_scale,
        )
        # (built only when used, so that the default policy's weights are the published model's)
        self.action_head = (nn.Sequential(nn.Linear(self.obs_encoder.feature_dim * d.n_obs_steps, 256), nn.Mish(),
                                          nn.Linear(256, d.horizon * cfg.action_dim))
                            if cfg.train.action_regression > 0 else None)
        self.noise_scheduler = DDPMScheduler(
            num_train_timesteps=d.num_train_timesteps,
            beta_schedule=d.beta_schedule,
            clip_sample=d.clip_sample,
            prediction_type=d.prediction_type,
        )
        self.inference_scheduler = DDIMScheduler.from_config(self.noise_scheduler.config)

    # -- observations ---------------------------------------------------------------------
    def frame_features(self, **values) -> torch.Tensor:
        """Frames flattened: {input name: (N, ...)} un-normalised (image (N,3,H,W) uint8/float,
        tactile {k: (N,...)} or the frozen encoder's cached features, proprio (N,P_dim),
        privileged (N,P), net_force (N,7), clock (N,1), ...; keys of no input of this policy,
        and None, are ignored). Each input the normaliser has a key for is normalised. Returns
        (N, F)."""
        normalised = {}
        for i in self.obs_encoder.inputs:
            v = values.get(i.name)
            if v is not None and self.obs_encoder.widths[i.name]:
                normalised[i.name] = self.normalizer.normalize(i.name, v) if i.name in self.normalizer else v
        return self.obs_encoder(normalised)

    def global_cond(self, obs: Mapping[str, object]) -> torch.Tensor:
        """obs: {input name: (B, To, ...)} (tactile {k: (B,To,...)} or the frozen encoder's
        cached features (B,To,F)) -> (B, To*F)."""
        B, To = obs["proprio"].shape[:2]
        flat = lambda x: x.reshape(B * To, *x.shape[2:])  # noqa: E731
        f = self.frame_features(**{k: ({j: flat(u) for j, u in v.items()} if isinstance(v, Mapping) else flat(v))
                                   for k, v in obs.items() if v is not None})
        return f.reshape(B, To * f.shape[-1])

    # -- training -------------------------------------------------------------------------
    def compute_loss(self, batch: Mapping[str, object]) -> torch.Tensor:
        cond = self.global_cond(batch["obs"])
        action = self.normalizer.normalize("action", batch["action"])
        noise = torch.randn_like(action)
        B = action.shape[0]
        t = torch.randint(0, self.noise_scheduler.config.num_train_timesteps, (B,), device=action.device)
        noisy = self.noise_scheduler.add_noise(action, noise, t)
        pred = self.unet(noisy, t, cond)
        if self.cfg.diffusion.prediction_type == "epsilon":
            target = noise
        elif self.cfg.diffusion.prediction_type == "sample":
            target = action
        else:
            raise ValueError(f"unsupported prediction_type {self.cfg.diffusion.prediction_type!r}")
        loss = F.mse_loss(pred, target)
        if self.action_head is not None:
            loss = loss + self.cfg.train.action_regression * F.mse_loss(self.action_head(cond).view_as(action), action)
        return loss

    def forward(self, batch):  # DistributedDataParallel calls forward: the training loss
        return self.compute_loss(batch)

    # -- inference ------------------------------------------------------------------------
    @torch.no_grad()
    def sample(self, cond: torch.Tensor, generator: Optional[torch.Generator] = None, num_inference_steps: Optional[int] = None,
               sampler=None) -> torch.Tensor:
        """DDIM from Gaussian noise drawn with `generator`; returns un-normalised (B, horizon, A).

        The schedule is known before the first step, so the FiLM terms of every step (step
        embedding + observation part) are computed up front in batched products, and the DDIM
        update (eta 0) runs from precomputed coefficients (`ddim_coefficients`, diffusers'
        DDIMScheduler.step to float rounding; `sample_reference` is the diffusers path). Given
        `sampler` (the caller's `tacdex.policy.compiled.CompiledSampling`), that loop runs as
        the graph it keeps; the model itself holds no sampling state."""
        B = cond.shape[0]
        d = self.cfg.diffusion
        x = torch.randn((B, d.horizon, self.cfg.action_dim), generator=generator, device=cond.device, dtype=cond.dtype)
        sched = self.inference_scheduler
        sched.set_timesteps(num_inference_steps or d.num_inference_steps, device=cond.device)
        coeffs = ddim_coefficients(sched)
        if coeffs is None:  # a scheduler configuration the closed form does not cover
            return self.sample_reference(cond, generator, num_inference_steps, x=x)
        clip = float(sched.config.clip_sample_range) if sched.config.clip_sample else None
        loop = _DDIMLoop(self.unet, sched.timesteps, coeffs, sched.config.prediction_type == "epsilon", clip)
        denoiser = loop if sampler is None else sampler.denoiser(loop, x, cond)
        return self.normalizer.unnormalize("action", denoiser(x, cond))

    def prepare_sampling(self, sampler, batch: int = 1, num_inference_steps: Optional[int] = None) -> None:
        """Build `sampler`'s graph for `batch` now, so that the first `sample` call at that
        batch does not pay for it."""
        d = self.cfg.diffusion
        p = next(self.unet.parameters())
        cond = torch.zeros(batch, self.unet.global_cond_dim, dtype=p.dtype, device=p.device)
        self.sample(cond, torch.Generator(device=p.device).manual_seed(0), num_inference_steps or d.num_inference_steps, sampler)

    @torch.no_grad()
    def sample_reference(self, cond: torch.Tensor, generator: Optional[torch.Generator] = None,
                         num_inference_steps: Optional[int] = None, x: Optional[torch.Tensor] = None) -> torch.Tensor:
        """`sample` through diffusers' DDIMScheduler.step and the plain U-Net forward (slower;
        the reference the fast path is tested against)."""
        B = cond.shape[0]
        d = self.cfg.diffusion
        if x is None:
            x = torch.randn((B, d.horizon, self.cfg.action_dim), generator=generator, device=cond.device, dtype=cond.dtype)
        sched = self.inference_scheduler
        sched.set_timesteps(num_inference_steps or d.num_inference_steps, device=cond.device)
        cache = self.unet.prepare_cond(cond)
        for t in sched.timesteps:
            eps = self.unet(x, t, cond_cache=cache)
            x = sched.step(eps, t, x, generator=generator).prev_sample
        return self.normalizer.unnormalize("action", x)

    @torch.no_grad()
    def predict_action(self, obs, generator=None, num_inference_steps=None) -> dict:
        cond = self.global_cond(obs)
        pred = self.sample(cond, generator, num_inference_steps)
        d = self.cfg.diffusion
        start = d.n_obs_steps - 1
        return {"action_pred": pred, "action": pred[:, start : start + d.n_action_steps]}


class _DDIMLoop(nn.Module):
    """The deterministic DDIM loop (eta 0) of `sample` for one schedule: noise x (B, T, A) and
    the condition (B, G) in, normalised actions out. A module so that it can be exported."""

    def __init__(self, unet: ConditionalUnet1D, timesteps: torch.Tensor, coeffs: list, eps_pred: bool,
                 clip: Optional[float]):
        super().__init__()
        self.unet = unet
        self.register_buffer("timesteps", timesteps.clone(), persistent=False)
        self.coeffs, self.eps_pred, self.clip = list(coeffs), eps_pred, clip
        self.signature = (tuple(timesteps.tolist()), tuple(self.coeffs), eps_pred, clip)

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        films = self.unet.prepare_steps(cond, self.timesteps, x.shape[0])
        for film, (sa, sb, sa_prev, sb_prev) in zip(films, self.coeffs):
            out = self.unet.forward_steps(x, film)
            if self.eps_pred:
                eps, x0 = out, (x - sb * out) / sa
            else:
                x0, eps = out, (x - sa * out) / sb
            if self.clip is not None:
                x0 = x0.clamp(-self.clip, self.clip)
            x = sa_prev * x0 + sb_prev * eps
        return x

