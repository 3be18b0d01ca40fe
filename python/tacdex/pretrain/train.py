"""The pretraining loop: Adam + cosine decay, periodic evaluation (local- and net-force
RMSE in raw sensor units on held-out episodes, beside the trivial predictors), the best
checkpoint by net-force error, resume after a kill, DistributedDataParallel under torchrun.

Output directory:

* ``config.json``: the run's config;
* ``last.pt``: full state (model, optimiser, schedule, RNG, step, history), for resuming;
* ``best.pt``: the best evaluation so far (by net-force RMSE; by local-force RMSE for the
  "lf" ablation); ``encoder/``: its encoder as `tacdex train --pretrained` reads it
  (model.safetensors beside config.json: no pickle, so a shared encoder runs nothing);
  ``best_encoder_official.pt``: its encoder in the published layout;
* ``metrics.json``: evaluations, training-loss history, baselines, throughput;
* ``loss_curve.png``.

Every file is written to a temporary name and renamed, so a kill never leaves a torn file.
"""
from __future__ import annotations

import itertools
import math
import os
import time
import warnings
from pathlib import Path
from typing import Optional

import numpy as np
import torch
import torch.distributed as dist

from .. import runstate, runtime
from ..errors import InputError
from ..models import ENCODER_DIR, save_encoder
from ..models.official import ours_to_official
from ..runstate import atomic_save as save_atomic, atomic_write_json
from .augment import random_rotations, rotate_features
from .config import PretrainConfig
from .data import PlayCache, Split, batch_indices, open_play_data, steps_per_epoch
from ..tactile import as_hand
from .model import ForcePretrainer

CKPT_FORMAT = "tacdex-pretrain-v1"
# settings a resumed run may change: they decide how the run executes and reports, not what
# it computes (evaluation uses its own generator, so its frequency leaves training alone)
RESUME_IGNORED = ("run.num_threads", "run.progress", "run.log_every", "run.eval_every", "run.save_every",
                  "data.cache_dir", "run.device")


def load_batch(cache: PlayCache, idx: np.ndarray, feature: str) -> tuple[torch.Tensor, torch.Tensor]:
    """Node features and net forces of frames `idx`, on the CPU (augmentation draws on the CPU
    generator; the loop moves the batch to its device after)."""
    x = torch.from_numpy(cache.node_features(idx, feature))
    nf = torch.from_numpy(np.asarray(cache.array("net_force")[idx]))
    return x, nf


class Evaluator:
    """Local-force and net-force RMSE in raw units on the validation frames, with the trivial
    predictors on the same masked nodes: each taxel's training-mean force, and the
    training-mean net force."""

    def __init__(self, cache: PlayCache, split: Split, cfg: PretrainConfig):
        self.cache, self.cfg = cache, cfg
        self.frames = split.val_frames if len(split.val_frames) else split.train_frames
        tr = split.train_frames
        sample = tr if len(tr) <= 50000 else np.sort(np.random.default_rng(0).choice(tr, 50000, replace=False))
        feat = cache.node_features(sample, cfg.model.feature)
        self.taxel_mean = torch.from_numpy(feat[..., -3:].mean(0))  # (T, 3) feature units
        self.nf_mean = torch.from_numpy(np.asarray(cache.array("net_force")[sample]).mean(0))

    @torch.no_grad()
    def __call__(self, model: ForcePretrainer) -> dict:
        was_training = model.training
        model.eval()
        dev = next(model.parameters()).device
        scale = self.cache.force_divisor
        tscale = torch.from_numpy(self.cache.taxel_force_divisor).float().unsqueeze(-1).to(dev)  # (T, 1)
        taxel_mean, nf_mean = self.taxel_mean.to(dev), self.nf_mean.to(dev)
        g = torch.Generator().manual_seed(self.cfg.run.seed + 7919)
        bs = min(self.cfg.optim.batch_size, 512)
        acc = dict(lf=0.0, lf_base=0.0, lf_n=0, lf_nz=0.0, lf_nz_n=0, nf=0.0, nf_base=0.0, nf_n=0)
        nbatches = 0
        for s in range(0, len(self.frames), bs):
            if self.cfg.run.eval_batches and nbatches >= self.cfg.run.eval_batches:
                break
            idx = self.frames[s:s + bs]
            x, nf = (runtime.to_device(t, dev) for t in load_batch(self.cache, idx, self.cfg.model.feature))
            out = model(x, nf, generator=g)
            if out.lf_pred is not None and out.lf_pred.numel():
                node = out.mask_index % model.num_nodes
                err = (out.lf_pred.float() - out.lf_true) * tscale[node]
                base = (taxel_mean[node] - out.lf_true) * tscale[node]
                acc["lf"] += float(err.square().sum())
                acc["lf_base"] += float(base.square().sum())
                acc["lf_n"] += err.numel()
                nz = out.lf_true.abs().sum(-1) > 0
                acc["lf_nz"] += float(err[nz].square().sum())
                acc["lf_nz_n"] += int(nz.sum()) * 3
            if out.nf_pred is not None:
                err = (out.nf_pred.float() - nf) * scale
                acc["nf"] += float(err.square().sum())
                acc["nf_base"] += float(((nf_mean - nf) * scale).square().sum())
                acc["nf_n"] += err.numel()
            nbatches += 1
        model.train(was_training)
        res = {"frames": int(min(len(self.frames), nbatches * bs))}
        if acc["lf_n"]:
            res.update(lf_rmse_raw=math.sqrt(acc["lf"] / acc["lf_n"]),
                       lf_rmse_raw_taxel_mean=math.sqrt(acc["lf_base"] / acc["lf_n"]),
                       masked_nodes=acc["lf_n"] // 3)
            if acc["lf_nz_n"]:
                res["lf_rmse_raw_nonzero"] = math.sqrt(acc["lf_nz"] / acc["lf_nz_n"])
        if acc["nf_n"]:
            res.update(nf_rmse_raw=math.sqrt(acc["nf"] / acc["nf_n"]),
                       nf_rmse_raw_train_mean=math.sqrt(acc["nf_base"] / acc["nf_n"]))
        return res


def plot_curves(history: dict, path: Path) -> None:
    """The training losses and the validation errors of a pretraining run, side by side."""
    def curves(rows, keys):
        return [runtime.Curve(label, [(h["step"], h.get(key)) for h in rows], style, marker)
                for key, label, style, marker in keys]

    runtime.plot_curves(path, [
        runtime.Panel("training loss (feature units)", curves(history.get("train", []), (
            ("loss", "loss", "-", None), ("lf_loss", "local force (MSE)", "-", None), ("nf_loss", "net force (MSE)", "-", None)))),
        runtime.Panel("validation RMSE (raw counts)", curves(history.get("eval", []), (
            ("lf_rmse_raw", "local force", "-", "."), ("lf_rmse_raw_taxel_mean", "local: taxel mean", ":", "."),
            ("nf_rmse_raw", "net force", "-", "."), ("nf_rmse_raw_train_mean", "net: train mean", ":", ".")))),
    ])


def pretrain(cfg: PretrainConfig, data: str | os.PathLike | PlayCache, out_dir: str | os.PathLike, *,
             hand=None, resume: Optional[bool] = None, max_steps: Optional[int] = None) -> dict:
    """Run (or resume) force-based pretraining. ``resume`` follows `tacdex.runstate`'s rule:
    False refuses a directory holding a run, True requires one, None continues one if there.
    ``max_steps`` stops early at that step (the schedule still spans ``cfg.optim.steps``),
    e.g. to simulate a kill in tests. Returns the metrics dict (also written to ``metrics.json``)."""
    cfg.validate()
    rank, world = runtime.dist_info()
    device = runtime.resolve_device(cfg.run.device)
    if device.type == "cuda":
        torch.cuda.set_device(device)
    out = Path(out_dir)
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
    last = out / "last.pt"
    # before the data are read (featurising them can take minutes): a refusal comes at once
    ck = runstate.find_run(out, last.name, resume, fmt=CKPT_FORMAT, clean=rank == 0)
    if cfg.run.num_threads > 0:
        torch.set_num_threads(cfg.run.num_threads)
    hand = as_hand(hand)
    if isinstance(data, PlayCache):
        cache = data
    else:
        if rank == 0:
            cache = open_play_data(data, cfg.data.cache_dir, hand=hand, out_dir=out, progress=cfg.run.progress)
        if world > 1:
            dist.barrier()
        if rank != 0:
            cache = open_play_data(data, cfg.data.cache_dir, hand=hand, out_dir=out, progress=False)
    split = cache.split(cfg.data.val_fraction, cfg.data.split_seed)
    if len(split.train_frames) == 0:
        raise InputError(f"{cache.path}: no training frames after the episode split ({cache.num_episodes} episodes, "
                         f"data.val_fraction={cfg.data.val_fraction})")
    inputs = {"frames": len(cache), "episodes": cache.num_episodes, "world_size": world}
    if ck is not None:
        runstate.check_settings(ck, last, PretrainConfig.from_dict(ck.get("config")).to_dict(), cfg.to_dict(),
                                RESUME_IGNORED, inputs)

    torch.manual_seed(cfg.run.seed)
    edge_index = torch.as_tensor(np.asarray(hand.edge_index(kind="four", self_loops=True)), dtype=torch.long)
    model = ForcePretrainer(cfg.model, cfg.objective, edge_index=edge_index, hand=hand).to(device)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.optim.lr, weight_decay=cfg.optim.weight_decay,
                           fused=cfg.optim.fused_adam or None)
    sched = runtime.lr_schedule(opt, cfg.optim.lr_schedule, cfg.optim.steps,
                                floor=cfg.optim.lr_min / cfg.optim.lr if cfg.optim.lr > 0 else 0.0)
    gen = torch.Generator().manual_seed(cfg.run.seed * 1000 + rank)
    state = {"step": 0, "history": {"train": [], "eval": []}, "best": None}
    agg = {"loss": 0.0, "lf_loss": 0.0, "nf_loss": 0.0, "n": 0}  # losses since the last history record

    if ck is not None:
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        sched.load_state_dict(ck["scheduler"])
        gens = ck["rng"]
        gen.set_state(gens[rank] if rank < len(gens) else gens[0])
        state = {"step": ck["step"], "history": ck["history"], "best": ck.get("best")}
        agg = dict(ck.get("loss_since_log") or agg)
        if rank == 0:
            runstate.announce_resume(ck, cfg.optim.steps)
        del ck

    ddp_model = model
    if world > 1:
        from torch.nn.parallel import DistributedDataParallel as DDP
        ddp_model = DDP(model, device_ids=[device.index] if device.type == "cuda" else None)
    if rank == 0:
        cfg.save(out / "config.json")

    bs_rank = max(1, cfg.optim.batch_size // world)
    spe = steps_per_epoch(len(split.train_frames), bs_rank, world)
    evaluator = Evaluator(cache, split, cfg) if rank == 0 else None
    feature = cfg.model.feature
    stop = min(cfg.optim.steps, max_steps if max_steps is not None else cfg.optim.steps)
    amp = cfg.optim.precision == "bf16"
    if amp and rank == 0 and device.type == "cpu" and not runtime.cpu_bf16_native():
        warnings.warn("optim.precision=bf16 on a CPU without native bfloat16 (no AVX512-BF16 or AMX): its matrix "
                      "products are emulated, about 20x slower than fp32 on such a CPU; use fp32", RuntimeWarning,
                      stacklevel=2)

    def checkpoint_dict() -> dict:
        rng = [gen.get_state()]
        if world > 1:
            gathered = [None] * world
            dist.all_gather_object(gathered, gen.get_state())
            rng = gathered
        return {"format": CKPT_FORMAT, "step": state["step"], "config": cfg.to_dict(), "model": model.state_dict(),
                "optimizer": opt.state_dict(), "scheduler": sched.state_dict(), "rng": rng,
                "history": state["history"], "best": state["best"], "encoder": model.encoder.state_dict(),
                "feature": feature, "edge_index": edge_index.clone(), "world_size": world, "inputs": inputs,
                "loss_since_log": dict(agg)}

    def write_metrics(extra: Optional[dict] = None) -> dict:
        m = {"step": state["step"], "steps_total": cfg.optim.steps, "best": state["best"],
             "last_eval": state["history"]["eval"][-1] if state["history"]["eval"] else None,
             "data": {"frames": len(cache), "episodes": cache.num_episodes,
                      "train_episodes": int(len(split.train_episodes)), "val_episodes": int(len(split.val_episodes)),
                      "train_frames": int(len(split.train_frames)), "val_frames": int(len(split.val_frames))},
             "world_size": world, "config": cfg.to_dict(), "history": state["history"]}
        if extra:
            m.update(extra)
        atomic_write_json(m, out / "metrics.json")
        return m

    def evaluate_and_save(final: bool = False) -> None:
        if rank == 0:
            res = evaluator(model)
            res["step"] = state["step"]
            state["history"]["eval"].append(res)
            key = "nf_rmse_raw" if model.use_nf else "lf_rmse_raw"
            if key in res and (state["best"] is None or res[key] < state["best"][key]):
                state["best"] = dict(res)
                save_atomic(checkpoint_dict() if world == 1 else _rank0_ckpt(), out / "best.pt")
                save_encoder(model.encoder, out / ENCODER_DIR, feature, state["step"], cfg.to_dict())
                save_atomic(ours_to_official(model.encoder), out / "best_encoder_official.pt")
        ck = checkpoint_dict()
        if rank == 0:
            save_atomic(ck, last)
            plot_curves(state["history"], out / "loss_curve.png")

    def _rank0_ckpt() -> dict:  # best.pt under DDP: rank 0's RNG only (best.pt is not for resuming)
        return {"format": CKPT_FORMAT, "step": state["step"], "config": cfg.to_dict(), "model": model.state_dict(),
                "encoder": model.encoder.state_dict(), "feature": feature, "edge_index": edge_index.clone(),
                "best": state["best"]}

    from tqdm import tqdm
    bar = tqdm(total=stop, initial=state["step"], desc="pretrain", unit="step",
               disable=not cfg.run.progress or rank != 0, dynamic_ncols=True)
    cost = runtime.CostProbe("pretrain", stop, state["step"], cfg.run.progress and rank == 0)
    model.train()
    t_start, steps_timed = time.perf_counter(), 0
    while state["step"] < stop:
        step = state["step"]
        epoch, pos = divmod(step, spe)
        it = itertools.islice(batch_indices(split.train_frames, bs_rank, epoch, cfg.data.split_seed + cfg.run.seed,
                                            rank, world), pos, None)
        for idx in it:
            if state["step"] >= stop:
                break
            x, nf = load_batch(cache, idx, feature)
            if cfg.augment.rotation:
                rot = random_rotations(x.shape[0], generator=gen)
                x, nf = rotate_features(x, rot, nf, taxel_positions=(feature == "no_cr"))
            x, nf = runtime.to_device(x, device), runtime.to_device(nf, device)
            opt.zero_grad(set_to_none=True)
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=amp):
                o = ddp_model(x, nf, generator=gen)
            o.loss.backward()
            opt.step()
            sched.step()
            state["step"] += 1
            steps_timed += 1
            agg["loss"] += float(o.loss.detach())
            agg["lf_loss"] += float(o.lf_loss.detach()) if o.lf_loss is not None else 0.0
            agg["nf_loss"] += float(o.nf_loss.detach()) if o.nf_loss is not None else 0.0
            agg["n"] += 1
            bar.update(1)
            cost.step(state["step"])
            s = state["step"]
            if s % cfg.run.log_every == 0 or s == stop:
                n = agg["n"]
                rec = {"step": s, "loss": agg["loss"] / n, "lr": sched.get_last_lr()[0],
                       "lf_loss": agg["lf_loss"] / n if model.use_lf else None,
                       "nf_loss": agg["nf_loss"] / n if model.use_nf else None}
                state["history"]["train"].append(rec)
                bar.set_postfix(loss=f"{rec['loss']:.4g}")
                agg = {"loss": 0.0, "lf_loss": 0.0, "nf_loss": 0.0, "n": 0}
            if s % cfg.run.eval_every == 0 or s % cfg.run.save_every == 0 or s == stop:
                evaluate_and_save()
                if rank == 0:
                    write_metrics()
    bar.close()
    elapsed = time.perf_counter() - t_start
    extra = {"device": str(device), "train_seconds_this_run": elapsed,
             "graphs_per_s_this_run": steps_timed * bs_rank * world / elapsed if steps_timed else None}
    if world > 1:
        # the replicas must hold identical parameters after every synchronised step
        check = torch.stack([p.detach().double().sum() for p in model.parameters()])
        gathered = [torch.zeros_like(check) for _ in range(world)]
        dist.all_gather(gathered, check)
        extra["ddp_params_in_sync"] = all(torch.equal(gathered[0], g) for g in gathered[1:])
    metrics = write_metrics(extra) if rank == 0 else {}
    if world > 1:
        dist.barrier()
    return metrics
