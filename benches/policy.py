"""Policy benchmarks (printed): training step time per method, and `act` latency (p50/p99)
per method at DDIM 16 steps, at the default U-Net sizes and at diffusion_policy's
(down_dims 256, 512, 1024).

    .venv/bin/python benches/policy.py [--threads 2] [--act-threads 1] [--batch 64] [--iters 30]
                                       [--methods ours,dp] [--preset default|cpu] [--reference] [--no-train]

Each method gets two `act` rows measured side by side, call by call on the same weights: the
compiled DDIM loop (`Policy(model)`, one ONNX Runtime graph) and the eager loop
(`Policy(model, jit=False)`), with the ratio of their sampling p50s, the compiled policy's
construction time (the one-off export), and the load average when the row was measured.
`--preset cpu` adds the bench's CPU policy settings (`tacdex.bench.config.CPU_POLICY`).

`--reference` adds a row "(ref)" per method: `act` through the reference path (the history
encoded in the sampling call, diffusers' DDIMScheduler.step, the U-Net's plain forward, the
process's thread count), interleaved call by call with the fast path on the same weights.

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

from tacdex.policy import Policy, build_model, method_config, method_names
from tacdex.data.synthetic import synthetic_buffer
from tacdex.policy.train import make_batch, normalizer_data, param_groups, policy_dataset
from tacdex.policy.obs_encoder import TactileFeaturizer
from tacdex.bench.config import CPU_POLICY

TABLE_I = method_names("policy", optional=False)
DP_SIZES = ["unet.down_dims=(256,512,1024)"]


def pct(x, q):
    return float(np.percentile(np.asarray(x) * 1e3, q))


def build(method, extra):
    cfg = method_config(method, extra + ["tactile.require_pretrained=false"])
    model = build_model(cfg)
    return cfg, model


def trainer(method, extra, buf, batch, seed=0):
    """One training step of `method` (a closure timing itself, seconds) and its parameter count."""
    torch.manual_seed(seed)
    cfg, model = build(method, extra + [f"train.batch_size={batch}"])
    ds = policy_dataset(cfg, buf)
    model.normalizer.fit(normalizer_data(model, ds))
    feat = TactileFeaturizer(model.obs_encoder.tactile_keys) if model.obs_encoder.tactile is not None else None
    opt = torch.optim.AdamW(param_groups(model, cfg), lr=1e-4, fused=True)
    model.train()
    rng = np.random.default_rng(seed)

    def step() -> float:
        idx = rng.choice(len(ds), batch, replace=len(ds) < batch)
        t0 = time.perf_counter()
        raw = torch.utils.data.default_collate([ds[int(j)] for j in idx])
        loss = model(make_batch(raw, model.obs_encoder.inputs, feat, torch.device("cpu")))
        opt.zero_grad()
        loss.backward()
        opt.step()
        return time.perf_counter() - t0
    return step, sum(p.numel() for p in model.parameters())


def bench_train(method, extra, buf, batch, iters):
    step, nparam = trainer(method, extra, buf, batch)
    step()  # the first step warms up
    return [step() for _ in range(iters)], nparam


def bench_train_precision(method, extra, buf, batch, iters):
    """The training step in float32 and with `train.camera_precision=bf16`, the same weights
    and batches, alternated step by step so that the machine's load hits both alike:
    (fp32 times, bf16 times)."""
    steps = [trainer(method, extra + [f"train.camera_precision={p}"], buf, batch)[0] for p in ("fp32", "bf16")]
    for st in steps:
        st()
    times = ([], [])
    for _ in range(iters):
        for st, out in zip(steps, times):
            out.append(st())
    return times


class ReferencePolicy(Policy):
    """`act` as before the fast path: the whole history encoded in the sampling call, diffusers'
    DDIMScheduler.step and the U-Net's plain forward per step, torch's thread setting."""

    def __init__(self, model, **kw):
        super().__init__(model, num_threads=None, jit=False, **kw)

    def _obs_batch(self) -> dict:
        """The history as the model's batched observation (1, To, ...), to be encoded whole."""
        frames = list(self.history)
        obs = {k: torch.stack([f[k] for f in frames])[None] for k in frames[0] if k not in ("tactile", "features")}
        if "tactile" in frames[0]:
            obs["tactile"] = {k: torch.stack([f["tactile"][k] for f in frames])[None] for k in frames[0]["tactile"]}
        return obs

    @torch.no_grad()
    def predict_chunk(self):
        m, d = self.model, self.cfg.diffusion
        pred = m.sample_reference(m.global_cond(self._obs_batch()), self.generator, self.num_inference_steps)
        self.n_inferences += 1
        a = pred[0, d.n_obs_steps - 1 : d.n_obs_steps - 1 + d.n_action_steps].numpy().astype(np.float64)
        a[:, 3:7] /= np.maximum(np.linalg.norm(a[:, 3:7], axis=1, keepdims=True), 1e-9)
        return a

    def act(self, obs):
        frame = self._frame(obs)
        if not self.history:
            self.history.extend([frame] * self.cfg.diffusion.n_obs_steps)
        else:
            self.history.append(frame)
        if not self.actions:
            self.actions.extend(self.predict_chunk())
        return self.actions.popleft()


def bench_act(method, extra, buf, iters, threads=1, reference=False):
    """act latencies of the compiled and the eager policy (and, with `reference`, of
    ReferencePolicy) on the same model, interleaved call by call so that the machine's load
    hits each alike; the compiled policy's construction time (s); the model's parameter count."""
    cfg, model = build(method, extra)
    d = cfg.diffusion
    model.normalizer.fit(normalizer_data(model, policy_dataset(cfg, buf)))
    t0 = time.perf_counter()
    pols = {"compiled": Policy(model, seed=0, num_threads=threads)}
    build_s = time.perf_counter() - t0
    pols["eager"] = Policy(model, seed=0, jit=False, num_threads=threads)
    if reference:
        pols["reference"] = ReferencePolicy(model, seed=0)
    ep = buf.get_episode(0)
    n = ep["joints"].shape[0]
    out = {k: ([], [], []) for k in pols}
    for i in range(iters * d.n_action_steps + d.n_action_steps):
        obs = {k: ep[k][i % n] for k in ("image", "joints", "raw_force", "arm_pose")}
        for name, pol in pols.items():
            stream, sampling, cpu = out[name]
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
    return out, build_s, sum(p.numel() for p in model.parameters())


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--train-iters", type=int, default=3)
    ap.add_argument("--iters", type=int, default=20, help="sampling calls per method for act latency")
    ap.add_argument("--act-threads", type=int, default=1, help="torch/ONNX Runtime threads of the sampling call")
    ap.add_argument("--methods", default=",".join(TABLE_I), help=f"any of {', '.join(method_names(trained=True))}")
    ap.add_argument("--preset", choices=("default", "cpu"), default="default",
                    help="cpu: add the bench's CPU policy settings (tacdex.bench.config.CPU_POLICY)")
    ap.add_argument("--dp-sizes-methods", default="ours,dp")
    ap.add_argument("--reference", action="store_true",
                    help="also time the reference act path (diffusers step, plain forward, torch threads), interleaved")
    ap.add_argument("--no-train", action="store_true", help="act latency only")
    ap.add_argument("--train-precision", action="store_true",
                    help="only the training step per method, float32 against the camera in bf16 (train.camera_precision), interleaved")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    methods = args.methods.split(",")
    if args.train_precision:
        return train_precision_table(methods, args)
    print(f"torch {torch.__version__}, {args.threads} threads, {os.cpu_count()} CPUs; load average before: {os.getloadavg()}")
    buf = synthetic_buffer(4, 40, image_size=(96, 96))
    print(f"defaults: U-Net down_dims {method_config('dp').unet.down_dims}, image 96x96 crop 84, horizon 16, "
          f"To=2, Ta=8, DDIM 16 steps; batch {args.batch} for training")
    preset = list(CPU_POLICY) if args.preset == "cpu" else []
    print(f"act: {args.act_threads} thread(s), {args.iters} sampling calls per row, preset {args.preset}")
    print()
    print(f"{'method':20s} {'sizes':16s} {'params':>7s} {'train ms':>9s} {'build s':>8s} {'act p50':>8s} {'act p99':>8s} "
          f"{'sample p50':>11s} {'sample p99':>11s} {'CPU p50':>8s} {'eager/compiled':>15s} {'load 1 min':>11s}")
    rows = [(m, "default", preset) for m in methods] + [(m, "dp 256-512-1024", preset + DP_SIZES)
                                                       for m in args.dp_sizes_methods.split(",") if m]
    for m, label, extra in rows:
        tt = bench_train(m, extra, buf, args.batch, args.train_iters)[0] if not args.no_train else [float("nan")]
        out, build_s, nparam = bench_act(m, extra, buf, args.iters, args.act_threads, args.reference)
        load = os.getloadavg()[0]
        ratio = np.median(out["eager"][1]) / np.median(out["compiled"][1])
        for path, (stream, samp, cpu) in out.items():
            name = m if path == "compiled" else f"{m} ({path})"
            extra_cols = (f"{build_s:8.1f}" if path == "compiled" else f"{'':8s}",
                          f"{ratio:14.2f}x" if path == "compiled" else f"{'':15s}")
            print(f"{name:20s} {label:16s} {nparam / 1e6:6.1f}M {np.median(tt) * 1e3:9.0f} {extra_cols[0]} {pct(stream, 50):8.1f} "
                  f"{pct(stream, 99):8.1f} {pct(samp, 50):11.1f} {pct(samp, 99):11.1f} {pct(cpu, 50):8.1f} {extra_cols[1]} "
                  f"{load:11.2f}", flush=True)
    print()
    print("ms throughout. act p50/p99: over every call (7 of 8 return the held chunk); sample p50/p99: the calls")
    print("that run the DDIM sampler (the worst case; issue 16's targets: p99 <= 20 ms at 1 thread on a quiet")
    print("machine, <= 50 ms at load 4); CPU p50: the process CPU time of those calls, which excludes waiting for a")
    print("core on a shared machine; eager/compiled: the ratio of the two sampling p50s of the row pair; build s:")
    print("the compiled policy's construction (the one-off export); load 1 min: the load average after the row.")
    print(f"load average after: {os.getloadavg()}")

def train_precision_table(methods, args):
    from featurize import cpu_features  # benches/: the model, L3 and SIMD extensions
    buf = synthetic_buffer(4, 40, image_size=(96, 96))
    preset = list(CPU_POLICY) if args.preset == "cpu" else []
    print(f"torch {torch.__version__}, {args.threads} threads, batch {args.batch}, preset {args.preset}, "
          f"{args.train_iters} steps a row alternated; load before: {os.getloadavg()}")
    print(f"machine: {cpu_features()}")
    print(f"{'method':14s} {'fp32 ms':>8s} {'bf16 camera ms':>15s} {'speed-up':>9s} {'load 1 min':>11s}")
    for m in methods:
        fp32, bf16 = bench_train_precision(m, preset, buf, args.batch, args.train_iters)
        print(f"{m:14s} {np.median(fp32) * 1e3:8.0f} {np.median(bf16) * 1e3:15.0f} {np.median(fp32) / np.median(bf16):8.2f}x "
              f"{os.getloadavg()[0]:11.2f}", flush=True)
    print("medians; the camera encoder's forward and backward under bf16 autocast, the rest float32")


if __name__ == "__main__":
    main()
