"""Policy benchmarks (printed): training step time per method, and `act` latency (p50/p99)
per method at DDIM 16 steps, at the default U-Net sizes and at diffusion_policy's
(down_dims 256, 512, 1024).

    .venv/bin/python benches/policy.py [--threads 2] [--batch 64] [--iters 30] [--methods ours,dp]

`act` latency is reported two ways: over a stream of calls (one in n_action_steps samples a
new chunk, the others pop the held chunk), and for the calls that sample (the worst case,
which is what the 200 ms control budget at 5 Hz must hold). The machine's load average is
printed before and after: other engineers share this CPU."""
from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

from tacdex.policy import METHODS, Policy, build_model, method_config
from tacdex.policy.replay_buffer import PolicyDataset
from tacdex.policy.synthetic import synthetic_buffer
from tacdex.policy.train import make_batch, param_groups
from tacdex.policy.obs_encoder import TactileFeaturizer

DP_SIZES = ["unet.down_dims=(256,512,1024)"]


def pct(x, q):
    return float(np.percentile(np.asarray(x) * 1e3, q))


def build(method, extra):
    cfg = method_config(method, extra + ["tactile.require_pretrained=false"])
    model = build_model(cfg)
    return cfg, model


def bench_train(method, extra, buf, batch, iters):
    cfg, model = build(method, extra + [f"train.batch_size={batch}"])
    d = cfg.diffusion
    ds = PolicyDataset(buf, d.horizon, d.n_obs_steps, d.n_action_steps)
    model.normalizer.fit(ds.normalizer_data())
    feat = TactileFeaturizer(model.obs_encoder.tactile_keys) if model.obs_encoder.tactile is not None else None
    opt = torch.optim.AdamW(param_groups(model, cfg), lr=1e-4)
    model.train()
    rng = np.random.default_rng(0)
    times = []
    for i in range(iters + 1):
        idx = rng.choice(len(ds), batch, replace=len(ds) < batch)
        t0 = time.perf_counter()
        raw = torch.utils.data.default_collate([ds[int(j)] for j in idx])
        loss = model(make_batch(raw, feat, torch.device("cpu")))
        opt.zero_grad()
        loss.backward()
        opt.step()
        if i:  # the first step warms up
            times.append(time.perf_counter() - t0)
    return times, sum(p.numel() for p in model.parameters())


def bench_act(method, extra, buf, iters):
    cfg, model = build(method, extra)
    d = cfg.diffusion
    ds = PolicyDataset(buf, d.horizon, d.n_obs_steps, d.n_action_steps)
    model.normalizer.fit(ds.normalizer_data())
    pol = Policy(model, seed=0)
    ep = buf.get_episode(0)
    n = ep["joints"].shape[0]
    stream, sampling, cpu = [], [], []
    for i in range(iters * d.n_action_steps + d.n_action_steps):
        obs = {k: ep[k][i % n] for k in ("image", "joints", "raw_force", "arm_pose")}
        will_sample = not pol.actions
        c0 = time.process_time()
        t0 = time.perf_counter()
        pol.act(obs)
        dt = time.perf_counter() - t0
        dc = time.process_time() - c0
        if i >= d.n_action_steps:  # the first chunk warms up
            stream.append(dt)
            if will_sample:
                sampling.append(dt)
                cpu.append(dc)
    return stream, sampling, cpu


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--train-iters", type=int, default=3)
    ap.add_argument("--iters", type=int, default=20, help="sampling calls per method for act latency")
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--dp-sizes-methods", default="ours,dp")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    methods = args.methods.split(",")
    print(f"torch {torch.__version__}, {args.threads} threads, {os.cpu_count()} CPUs; load average before: {os.getloadavg()}")
    buf = synthetic_buffer(4, 40, image_size=(96, 96))
    print(f"defaults: U-Net down_dims {method_config('dp').unet.down_dims}, image 96x96 crop 84, horizon 16, "
          f"To=2, Ta=8, DDIM 16 steps; batch {args.batch} for training")
    print()
    print(f"{'method':14s} {'sizes':16s} {'params':>8s} {'train step ms':>14s} {'act p50 ms':>11s} {'act p99 ms':>11s} "
          f"{'sample p50':>11s} {'sample p99':>11s} {'sample CPU p50':>15s}")
    rows = [(m, "default", []) for m in methods] + [(m, "dp 256-512-1024", DP_SIZES) for m in args.dp_sizes_methods.split(",") if m]
    for m, label, extra in rows:
        tt, nparam = bench_train(m, extra, buf, args.batch, args.train_iters)
        stream, samp, cpu = bench_act(m, extra, buf, args.iters)
        print(f"{m:14s} {label:16s} {nparam / 1e6:7.1f}M {np.median(tt) * 1e3:14.0f} {pct(stream, 50):11.1f} {pct(stream, 99):11.1f} "
              f"{pct(samp, 50):11.1f} {pct(samp, 99):11.1f} {pct(cpu, 50):15.1f}", flush=True)
    print()
    print("act p50/p99: over every call (7 of 8 return the held chunk); sample p50/p99: the calls that run the")
    print("DDIM sampler (the worst case; target <= 50 ms for `ours` at the defaults); sample CPU: the process CPU")
    print("time of those calls, which excludes waiting for a core on a shared machine (with 1 thread, close to the")
    print(f"wall time on an idle core). load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
