"""Training of the diffusion policy: deterministic epoch sampling (so a resumed run continues
exactly where it stopped), AdamW with cosine decay and warm-up, EMA of the weights, atomic
checkpoints, a loss-curve PNG, tqdm progress, and data-parallel training under `torchrun`
(gloo on CPU, nccl on GPU).

Files written to the output directory:
  config.json      the full PolicyConfig
  latest.pt        everything needed to resume (model, EMA, optimiser, schedule, RNG, losses):
                   tensors and plain values only, so it loads with torch.load(weights_only=True)
  policy/          the policy for inference, Policy.load(): model.safetensors (EMA weights,
                   normaliser) beside config.json (the PolicyConfig), LeRobot's layout; no
                   pickle, so opening a policy someone sent runs nothing
  loss_curve.png   training (and validation) loss
  metrics.json     step, losses, timings
  normalizer.json  which action dims are held constant and which ranges were floored
"""
from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path
from typing import Callable, Mapping, Optional, Sequence

import numpy as np
import torch
import torch.distributed as dist
from torch import nn

from .. import runstate, runtime
from ..errors import InputError
from ..runstate import atomic_save, atomic_write_text
from . import clock_input
from .config import PolicyConfig
from .inputs import input_names, policy_inputs
from .methods import build_model
from .obs_encoder import TactileFeaturizer
from ..data.logs import open_data
from ..data.replay_buffer import PRIVILEGED_KEY, PolicyDataset, ReplayBuffer, split_episodes

CHECKPOINT_FORMAT = "tacdex.policy.checkpoint/1"
POLICY_FORMAT = "tacdex.policy/1"  # the policy directory's model.safetensors (and policy.pt of earlier runs)
POLICY_DIR = "policy"  # OUT/policy: the policy directory a run writes
# settings a resumed run may change (see `tacdex.runstate`): how it runs and reports, not what
# it computes (validation saves and restores the RNG, so its frequency leaves training alone)
# control_hz: a record of the data (which `inputs` identify), absent from earlier runs' configs;
# preset: a record of where the settings came from, each of which is compared on its own
RESUME_IGNORED = ("train.threads", "train.num_workers", "train.log_every", "train.checkpoint_every", "train.device",
                  "control_hz", "preset")


# -- batches of an epoch ---------------------------------------------------------------------
def epoch_batches(n: int, batch_size: int, epoch: int, seed: int, rank: int, world: int) -> list[list[int]]:
    """The batches of one epoch for one rank: a permutation drawn from (seed, epoch), split
    evenly over ranks (the remainder dropped so every rank runs the same number of steps)."""
    perm = np.random.default_rng([seed, epoch]).permutation(n)
    per_rank = n // world
    shard = perm[rank * per_rank : (rank + 1) * per_rank]
    bs = min(batch_size, per_rank)
    nb = per_rank // bs
    return [shard[i * bs : (i + 1) * bs].tolist() for i in range(nb)]


# -- batches -------------------------------------------------------------------------------
def make_batch(raw: Mapping[str, torch.Tensor], inputs: Sequence, featurizer: Optional[Callable], device: torch.device) -> dict:
    """DataLoader output -> the model's batch {obs: {input name: (B, To, ...)}, action}: each of
    `inputs`' value from the windows (`ObservationInput.batch_value`: the array of its name, the
    tactile input's cached frozen features or its featurised joints and raw forces)."""
    put = lambda t: runtime.to_device(t, device)
    obs: dict = {}
    for i in inputs:
        value = i.batch_value(raw, featurizer)
        if value is not None:
            obs[i.name] = {k: put(v) for k, v in value.items()} if isinstance(value, Mapping) else put(value)
    return {"obs": obs, "action": put(raw["action"])}


def fit_encoder_normalizer(model, dataset: PolicyDataset, featurizer, max_frames: int = 4096, seed: int = 0) -> None:
    """Encoders with dataset statistics (HATO's `set_normalizer(mean, std)` over flat_force)."""
    enc = model.obs_encoder.tactile
    if enc is None or not hasattr(enc, "set_normalizer"):
        return
    keys = getattr(enc, "input_keys", ())
    if len(keys) != 1:
        return
    a = dataset.arrays
    n = a["joints"].shape[0]
    idx = np.sort(np.random.default_rng(seed).choice(n, min(n, max_frames), replace=False))
    f = featurizer(a["joints"][idx], a["raw_force"][idx])[keys[0]].reshape(len(idx), -1)
    enc.set_normalizer(torch.from_numpy(f.mean(0)), torch.from_numpy(f.std(0)))


def param_groups(model, cfg: PolicyConfig) -> list[dict]:
    """The policy's rate for everything but the tactile encoder's pretrained part, which
    trains at `tactile.lr` (default 1e-5 when pretrained, as adaptac-dex). Only what the
    checkpoint filled gets the small rate: a GAT encoder's projection to the policy is new,
    and at 1e-5 it would stay the random map it was initialised as."""
    enc = model.obs_encoder.tactile
    lr = cfg.train.lr
    t_lr = cfg.tactile.lr if cfg.tactile.lr is not None else (1e-5 if cfg.tactile.pretrained else lr)
    slow = None if enc is None else (enc.pretrained_part() if cfg.tactile.pretrained else enc)
    slow_ids = {id(p) for p in slow.parameters()} if slow is not None else set()
    rest = [p for p in model.parameters() if p.requires_grad and id(p) not in slow_ids]
    groups = [{"params": rest, "lr": lr, "name": "policy"}]
    slow_params = [p for p in slow.parameters() if p.requires_grad] if slow is not None else []
    if slow_params:
        groups.append({"params": slow_params, "lr": t_lr, "name": "tactile"})
    return groups


def save_policy(model: nn.Module, cfg: PolicyConfig, step: int, path: str | os.PathLike) -> None:
    """The policy directory `Policy.load` reads: the weights as safetensors, the config as JSON."""
    runstate.save_model_dir(path, model, POLICY_FORMAT, cfg.to_dict(), {"step": str(step)})


def resolve_privileged_dim(cfg: PolicyConfig, buffer: ReplayBuffer) -> PolicyConfig:
    """`privileged_dim=-1` (the privileged baseline) becomes the width of the data's state."""
    if cfg.privileged_dim >= 0:
        return cfg
    if PRIVILEGED_KEY not in buffer.keys():
        raise ValueError(f"method {cfg.method!r} reads privileged simulator state, but the data have no "
                         f"{PRIVILEGED_KEY!r} key (simulated demonstrations log it on /privileged)")
    return cfg.replace(privileged_dim=int(buffer[PRIVILEGED_KEY].shape[-1]))


def resolve_image_size(cfg: PolicyConfig, buffer: ReplayBuffer) -> PolicyConfig:
    """`vision.image_size` becomes the (H, W) of the data's camera frames, so that the policy
    records what it was trained on (a rig fits its camera's frames to it)."""
    if cfg.vision.backbone == "none" or "image" not in buffer.keys():
        return cfg
    shape = tuple(buffer["image"].shape[1:])
    size = shape[:2] if shape[-1] == 3 else shape[1:3]  # (H, W, 3) or (3, H, W)
    if tuple(cfg.vision.image_size) == size:
        return cfg
    return cfg.replace(vision=dataclasses.replace(cfg.vision, image_size=tuple(int(v) for v in size)))


def resolve_control_hz(cfg: PolicyConfig, buffer: ReplayBuffer) -> PolicyConfig:
    """`control_hz` 0 becomes the data's control rate, where the data record one, so that a
    rig can refuse to run the policy at another rate."""
    if cfg.control_hz > 0 or buffer.control_hz <= 0:
        return cfg
    return cfg.replace(control_hz=buffer.control_hz)


def resolve_clock_steps(cfg: PolicyConfig, buffer: ReplayBuffer) -> PolicyConfig:
    """`clock_steps=-1` becomes the last step of the data's longest episode."""
    if cfg.clock_steps >= 0:
        return cfg
    return cfg.replace(clock_steps=clock_input.longest_episode(buffer.episode_ends))


def resolve_inputs(cfg: PolicyConfig) -> PolicyConfig:
    """`inputs` None becomes the list of the inputs the settings turn on, so that the run's
    config.json lists them (the same inputs: a config saved without the list reads as before)."""
    return cfg if cfg.inputs is not None else cfg.replace(inputs=input_names(cfg))


# -- the training run ------------------------------------------------------------------------
def derived_frame_arrays(cfg: PolicyConfig, buffer, hand=None) -> dict:
    """The per-frame inputs computed from the buffer rather than stored in it (each input's
    `frame_array`: the net-force input, the episode clock, ...), as training and every offline
    probe read them."""
    arrays = {i.name: i.frame_array(buffer, hand) for i in policy_inputs(cfg)}
    return {k: v for k, v in arrays.items() if v is not None}


def buffer_keys(cfg: PolicyConfig) -> tuple:
    """The replay-buffer keys the inputs of `cfg` read."""
    return tuple(dict.fromkeys(k for i in policy_inputs(cfg) for k in i.buffer_keys))


def policy_dataset(cfg: PolicyConfig, buffer, episode_mask=None, hand=None, derived: Optional[Mapping] = None,
                   keys=()) -> PolicyDataset:
    """The training windows of `cfg`'s inputs: the buffer keys they read (and `keys`) and the
    arrays they compute from it (`derived`, default `derived_frame_arrays`), every input's
    value under its name."""
    wanted = tuple(dict.fromkeys((*buffer_keys(cfg), *keys)))
    missing = [k for k in wanted if k not in buffer.keys()]
    if missing:  # before any input computes its arrays from the buffer
        raise KeyError(f"replay buffer lacks {missing} (has {buffer.keys()})")
    d = cfg.diffusion
    derived = derived_frame_arrays(cfg, buffer, hand) if derived is None else derived
    return PolicyDataset(buffer, d.horizon, d.n_obs_steps, d.n_action_steps, episode_mask, keys=wanted, frame_arrays=derived)


def normalizer_data(model, dataset: PolicyDataset) -> dict:
    """What `model`'s normaliser is fitted on: the actions and each normalised input's values."""
    return dataset.normalizer_data([k for k in model.normalizer.norms if k != "action"])


def train(
    cfg: PolicyConfig,
    data,
    out_dir: str | os.PathLike,
    resume: Optional[bool] = None,
    progress: bool = True,
    hand=None,
    val_ratio: float = 0.0,
    max_steps: Optional[int] = None,
) -> dict:
    """Train `cfg` on `data` (a path for `open_data`, or a ReplayBuffer) into `out_dir`.

    `resume` follows `tacdex.runstate`'s rule: False refuses a directory holding a run
    (latest.pt), True requires one, None continues one if there; a run continues only with the
    settings it was started with.
    `max_steps` stops early (e.g. to simulate a kill) without changing the schedule, which
    always spans `cfg.train.num_steps`. `hand` reads and featurises the data (default
    `cfg.hand`, the hand the model is sized for; pass one to use e.g. its own URDF). Returns a
    summary dict."""
    from tqdm.auto import tqdm

    tc = cfg.train
    device = runtime.resolve_device(tc.device)  # before any process group
    rank, world, _ = runtime.setup_distributed(str(device))
    is_main = rank == 0
    torch.set_num_threads(max(1, tc.threads))
    if device.type == "cuda":
        torch.cuda.set_device(device)
    out = Path(out_dir)
    if is_main:
        out.mkdir(parents=True, exist_ok=True)
    latest = out / "latest.pt"
    # before the data are read, so that a refused directory is reported at once
    ckpt = runstate.find_run(out, latest.name, resume, fmt=CHECKPOINT_FORMAT, clean=is_main)
    # the hand the model is built for (as Policy does), not the shipped one, lays out the logs'
    # forces and featurises the data
    hand = cfg.hand if hand is None else hand
    buffer = data if isinstance(data, ReplayBuffer) else open_data(data, progress=progress and is_main, hand=hand)
    cfg = resolve_control_hz(resolve_image_size(resolve_clock_steps(resolve_privileged_dim(cfg, buffer), buffer), buffer),
                             buffer)
    cfg = resolve_inputs(cfg)
    inputs = {"episodes": buffer.n_episodes, "steps": buffer.n_steps, "val_ratio": val_ratio, "world_size": world}
    if ckpt is not None:  # a checkpoint from before `inputs` was recorded has the inputs its settings turn on
        runstate.check_settings(ckpt, latest, resolve_inputs(PolicyConfig.from_dict(ckpt["config"])).to_dict(), cfg.to_dict(),
                                RESUME_IGNORED, inputs)

    torch.manual_seed(tc.seed + rank)
    np.random.seed(tc.seed + rank)

    train_mask, val_mask = split_episodes(buffer.n_episodes, val_ratio, tc.seed)
    ds = policy_dataset(cfg, buffer, train_mask, hand)
    val_ds = policy_dataset(cfg, buffer, val_mask, derived=ds.frame_arrays) if val_mask.any() else None
    if PRIVILEGED_KEY in ds.arrays and ds.arrays["privileged"].shape[-1] != cfg.privileged_dim:
        raise ValueError(f"privileged_dim={cfg.privileged_dim} but the data's privileged state has "
                         f"{ds.arrays['privileged'].shape[-1]} dims")

    model = build_model(cfg, load_pretrained=ckpt is None)
    featurizer = (TactileFeaturizer(model.obs_encoder.tactile_keys, hand)
                  if model.obs_encoder.tactile is not None else None)
    if ckpt is None:
        model.normalizer.fit(normalizer_data(model, ds))
        if is_main:
            report = model.normalizer.report()
            atomic_write_text(json.dumps(report, indent=2), out / "normalizer.json")
            for key, r in report.items():
                if progress and (r["held"] or r["floored"]):
                    print(f"[normaliser] {key}: held constant {r['held'] or '-'}; range floored {r['floored'] or '-'}")
        if featurizer is not None and not cfg.tactile.pretrained:
            fit_encoder_normalizer(model, ds, featurizer, seed=tc.seed)
    model.to(device)
    # fused: one kernel over all parameters; the per-tensor loop was a quarter of a CPU step
    opt = torch.optim.AdamW(param_groups(model, cfg), lr=tc.lr, betas=tuple(tc.betas), eps=tc.eps, weight_decay=tc.weight_decay,
                            fused=device.type in ("cpu", "cuda"))
    sched = runtime.lr_schedule(opt, tc.lr_scheduler, tc.num_steps, tc.lr_warmup_steps)
    ema = runtime.EMA(model, tc.ema_power, tc.ema_inv_gamma, tc.ema_max_decay, tc.ema_update_after_step) if tc.ema else None
    step, history, val_history, elapsed = 0, [], [], 0.0
    running, n_running = 0.0, 0  # losses since the last history record
    if ckpt is not None:
        model.load_state_dict(ckpt["model"])
        opt.load_state_dict(ckpt["optimizer"])
        sched.load_state_dict(ckpt["lr_scheduler"])
        if ema is not None:
            ema.model.load_state_dict(ckpt["ema"])
            ema.step = ckpt["ema_step"]
        step, history, val_history = ckpt["step"], ckpt["history"], ckpt.get("val_history", [])
        elapsed = ckpt.get("elapsed_s", 0.0)
        rng = ckpt["rng"][rank] if rank < len(ckpt["rng"]) else ckpt["rng"][0]
        torch.set_rng_state(rng["torch"])
        runstate.set_numpy_rng_state(rng["numpy"])
        running, n_running = ckpt.get("loss_since_log", (0.0, 0))
        if is_main:
            runstate.announce_resume(ckpt, tc.num_steps)
    inputs_ = model.obs_encoder.inputs  # (`inputs` holds the data's size)
    cached = []
    for i in inputs_:  # after a resume too: from the restored weights
        t0 = time.perf_counter()
        cache = i.frozen_array(model.obs_encoder, featurizer, ds.arrays, ds.episode_ends, device, fit=ckpt is None, seed=tc.seed)
        if cache is None:
            continue
        for d_ in (ds, val_ds):
            if d_ is not None:
                d_.attach_frame_cache(i.name, cache)  # the batches carry it instead of what it is computed from
        cached.append(i.name)
        if progress and is_main:
            print(f"[{i.name}] {cache.shape[1]} frozen features per frame cached for {len(cache)} frames "
                  f"({cache.nbytes / 2**30:.2f} GiB, {time.perf_counter() - t0:.0f} s)")
    if is_main:
        atomic_write_text(cfg.to_json(), out / "config.json")

    ddp_model = model
    if world > 1:
        ddp_model = nn.parallel.DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)

    n_per_epoch = len(epoch_batches(len(ds), tc.batch_size, 0, tc.seed, rank, world))
    if n_per_epoch == 0:
        raise InputError(f"{data if not isinstance(data, ReplayBuffer) else 'the replay buffer'}: "
                         f"{len(ds)} training windows are too few for {world} processes")
    stop = min(tc.num_steps, max_steps) if max_steps is not None else tc.num_steps

    def save_all(final: bool = False) -> None:
        rng = {"torch": torch.get_rng_state(), "numpy": runstate.numpy_rng_state()}
        if world > 1:  # every rank takes part in gathering the RNG states
            gathered = [None] * world
            dist.all_gather_object(gathered, rng)
            if is_main:
                _save_with_rng(gathered, final)
            dist.barrier()
        else:
            _save_with_rng([rng], final)

    def _save_with_rng(rng_all, final):
        state = {
            "format": CHECKPOINT_FORMAT, "config": cfg.to_dict(), "step": step,
            "model": model.state_dict(), "optimizer": opt.state_dict(), "lr_scheduler": sched.state_dict(),
            "ema": ema.model.state_dict() if ema is not None else None, "ema_step": ema.step if ema is not None else 0,
            "history": history, "val_history": val_history, "rng": rng_all, "elapsed_s": elapsed,
            "inputs": inputs, "loss_since_log": (running, n_running),
        }
        atomic_save(state, latest)
        save_policy(ema.model if ema is not None else model, cfg, step, out / POLICY_DIR)
        runtime.plot_curves(out / "loss_curve.png", [runtime.Panel("", "diffusion loss (MSE)", [
            runtime.Curve("train", history), runtime.Curve("validation (EMA)", val_history, "o-")])], f"{cfg.method}: step {step}")
        atomic_write_text(json.dumps({
            "method": cfg.method, "preset": cfg.preset, "step": step, "num_steps": tc.num_steps, "world_size": world,
            "train_loss_last": history[-1][1] if history else None,
            "val_loss_last": val_history[-1][1] if val_history else None,
            "train_time_s": elapsed, "final": final,
        }, indent=2), out / "metrics.json")

    @torch.no_grad()
    def validate() -> Optional[float]:
        if val_ds is None:
            return None
        m = ema.model if ema is not None else model
        m.eval()
        g = torch.get_rng_state()
        torch.manual_seed(0)
        losses = []
        for i in range(0, min(len(val_ds), 8 * tc.batch_size), tc.batch_size):
            items = [val_ds[j] for j in range(i, min(i + tc.batch_size, len(val_ds)))]
            raw = torch.utils.data.default_collate(items)
            losses.append(float(m.compute_loss(make_batch(raw, inputs_, featurizer, device))))
        torch.set_rng_state(g)
        m.train()
        return float(np.mean(losses))

    bar = tqdm(total=stop, initial=step, desc=f"train {cfg.method}", disable=not (progress and is_main), dynamic_ncols=True)
    cost = runtime.CostProbe(f"train {cfg.method} ({tc.threads} thread{'s' * (tc.threads != 1)})", stop, step, progress and is_main)
    model.train()
    while step < stop:
        epoch, pos = divmod(step, n_per_epoch)
        batches = epoch_batches(len(ds), tc.batch_size, epoch, tc.seed, rank, world)[pos:]
        loader = torch.utils.data.DataLoader(ds, batch_sampler=batches, num_workers=tc.num_workers)  # make_batch pins
        for raw in loader:
            t0 = time.perf_counter()
            batch = make_batch(raw, inputs_, featurizer, device)
            loss = ddp_model(batch)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if tc.grad_clip:
                nn.utils.clip_grad_norm_(model.parameters(), tc.grad_clip)
            opt.step()
            sched.step()
            if ema is not None:
                ema.update(model)
            step += 1
            elapsed += time.perf_counter() - t0
            running += float(loss.detach())
            n_running += 1
            if step % tc.log_every == 0 or step == stop:
                history.append((step, running / n_running))
                running, n_running = 0.0, 0
            bar.update(1)
            bar.set_postfix(loss=f"{float(loss.detach()):.4f}", lr=f"{sched.get_last_lr()[0]:.2e}")
            cost.step(step)
            if step % tc.checkpoint_every == 0 or step == stop:
                v = validate()
                if v is not None:
                    val_history.append((step, v))
                save_all(final=step == tc.num_steps)
            if step >= stop:
                break
    bar.close()
    if world > 1:
        dist.barrier()
    return {"step": step, "history": history, "val_history": val_history, "out": str(out), "train_time_s": elapsed,
            "model": ema.model if ema is not None else model, "cached": tuple(cached)}
