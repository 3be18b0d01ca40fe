"""Pretraining throughput and one-frame encoder latency, side by side.

    .venv/bin/python benches/pretrain.py            # published size, batch 512
    .venv/bin/python benches/pretrain.py --quick    # fewer steps
    python benches/pretrain.py --quick --device cuda  # every row on a GPU (benches/device_check.sh)

Rows (the same architecture, losses and optimiser in every row: 3 GAT layers 4 x 32,
decoder GAT, net-force MLP 15360-960-3, MSE LF + NF, Adam, rotation augmentation):

* ``ours``: dense block attention over the fixed hand graph + exact partial re-encoding
  (the defaults of ``tacdex pretrain``), all GAT layers in one fused autograd Function
  (chunked over blocks, hand-written backward);
* ``ours, torch's BLAS only``: the same with the net-force head's products in torch's BLAS
  whatever the CPU (``tacdex.models.blas``: by default, at 1 thread on an AMD CPU, where MKL
  is slower, the head's large products run on numpy's OpenBLAS; otherwise on torch's BLAS);
* ``ours, layer by layer``: the same without the fused Function (``encoder.fused = False``,
  the previous default), the side-by-side baseline for it;
* ``ours, full re-encode``: the dense path without the partial re-encoding;
* ``ours, bf16 autocast``: ``optim.precision=bf16``, an option, not the published setting:
  the net-force head's GEMMs (15360 -> 960, most of the step's FLOPs) in bfloat16 with
  float32 weights, gradients and Adam state; the GAT stays float32 (its cost is elementwise
  attention work, slower in bf16 on CPU). On a CPU with AMX a bf16 GEMM runs ~3x the
  float32 rate;
* ``ours + torch.compile``: ``model.compile``, the layer-by-layer dense path compiled by
  inductor (the fused Function is not compiled: inductor fails on its backward);
* ``PyG reference``: PyG GATConv message passing with a PyG ``Batch`` collated from a
  list of ``Data`` every step, full re-encoding, foreach Adam: the published code's model,
  step and data path, reimplemented here (the published code is not part of this project).
  It is the baseline every ratio and the verdict are taken against, measured in the same
  run. (Issue 16 measured the published code itself on a quiet machine at 242 graphs/s, and
  this row at 217 beside it: the ratios against this row overstate those against the
  published code by about 10 %.)

The machine is shared: the load average is printed before and after.
"""
from __future__ import annotations

import argparse
import functools
import os
import statistics
import sys
import time

import numpy as np
import torch

def loadavg() -> str:
    try:
        return open("/proc/loadavg").read().split()[0:3].__str__()
    except OSError:
        return "?"


def make_data(hand, n_frames: int):
    from tacdex.pretrain.synthetic import synthetic_episodes
    eps = synthetic_episodes(max(1, n_frames // 256), 256, seed=0, hand=hand)
    joints = np.concatenate([e["joints"] for e in eps])
    raw = np.concatenate([e["raw_force"] for e in eps])
    f = hand.featurize(joints, raw)
    return f["canonical"], f["net_force"]


def sync(device: torch.device) -> None:
    """Wait for the device's queued work, so that a timer reads the work done (CUDA runs
    asynchronously; the CPU needs nothing)."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def bench_train(name, model, x_all, nf_all, batch, steps, warmup, precision="fp32", collate_pyg=False, fused=True,
                blas="auto", device=torch.device("cpu")):
    from tacdex.models import blas as blas_mod
    from tacdex.pretrain.augment import random_rotations, rotate_features
    blas_mod.set_backend(blas)
    model = model.to(device)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3, fused=fused or None)
    gen = torch.Generator().manual_seed(0)
    rng = np.random.default_rng(0)
    ei = model.encoder.edge_index
    times, cpu = [], []
    for s in range(warmup + steps):
        t0, c0 = time.perf_counter(), time.process_time()
        idx = np.sort(rng.choice(len(x_all), batch, replace=False))
        x = torch.from_numpy(x_all[idx])
        nf = torch.from_numpy(nf_all[idx])
        rot = random_rotations(batch, generator=gen)
        x, nf = rotate_features(x, rot, nf)
        x, nf = x.to(device), nf.to(device)
        if collate_pyg:
            # the published pipeline builds a PyG Batch from per-graph Data objects every step
            from torch_geometric.data import Batch, Data
            b = Batch.from_data_list([Data(x=x[i], edge_index=ei) for i in range(batch)])
            x = b.x.view(batch, -1, x.shape[-1])
        opt.zero_grad(set_to_none=True)
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=precision == "bf16"):
            out = model(x, nf, generator=gen)
        out.loss.backward()
        opt.step()
        sync(device)
        if s >= warmup:
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
    blas_mod.set_backend("auto")
    med = statistics.median(times)
    return {"name": name, "s_per_step": med, "graphs_per_s": batch / med, "best_graphs_per_s": batch / min(times),
            "cpu_s_per_step": statistics.median(cpu)}


def gemm_rate(device: torch.device = torch.device("cpu"), reps: int = 3) -> dict:
    """GFLOPS of an fp32 matmul at the net-force head's forward shape, the largest and most
    efficient GEMM of the step, in torch's BLAS and (on the CPU) in OpenBLAS as
    tacdex.models.blas calls it (best of ``reps`` each): the floor is computed at the faster."""
    from tacdex.models import blas
    a, w = torch.randn(512, 15360, device=device), torch.randn(960, 15360, device=device)
    rates = {}
    for name in ("torch", "openblas") if device.type == "cpu" else ("torch",):
        blas.set_backend(name)
        mm = blas.mm if device.type == "cpu" else torch.mm
        mm(a, w.T)
        sync(device)
        best = float("inf")
        for _ in range(reps):
            t0 = time.perf_counter()
            mm(a, w.T)
            sync(device)
            best = min(best, time.perf_counter() - t0)
        rates[name] = 2 * 512 * 15360 * 960 / best / 1e9
    blas.set_backend("auto")
    return rates


def step_gflop(model, x_all, nf_all, batch, device=torch.device("cpu")) -> float:
    """Matrix-product GFLOP of one training step (forward and backward), as torch's flop
    counter sees the ATen calls (the fused GAT's hand-written backward included). The
    elementwise work is left out: this is the floor's numerator."""
    from torch.utils.flop_counter import FlopCounterMode
    from tacdex.models import blas
    x, nf = torch.from_numpy(x_all[:batch]).to(device), torch.from_numpy(nf_all[:batch]).to(device)
    model = model.to(device)
    counter = FlopCounterMode(display=False)
    blas.set_backend("torch")  # (the counter sees ATen's products only, not OpenBLAS's)
    with counter:
        model(x, nf, generator=torch.Generator().manual_seed(0)).loss.backward()
    blas.set_backend("auto")
    model.zero_grad(set_to_none=True)
    return counter.get_total_flops() / 1e9


def print_floor(rows, gflop, rate, pyg_s):
    """Each row against its own floor (its matrix products at the measured GEMM rate), and
    whether this CPU can reach 5x the reference at all."""
    print(f"\nfloor: a step's matrix products at the best GEMM rate measured in this run, {rate:.0f} GFLOPS (torch's "
          "BLAS or OpenBLAS, before or after the rows; the elementwise work and smaller, slower GEMMs on top make it a "
          "bound no path reaches)")
    for r in rows:
        if r["name"] in gflop:
            floor = gflop[r["name"]] / rate
            print(f"  {r['name']:46s} {gflop[r['name']]:6.1f} GFLOP  floor {floor:6.3f} s  at {r['s_per_step'] / floor:5.2f}x "
                  "the floor")
    ours = rows[0]
    ours_floor = gflop[ours["name"]] / rate
    print(f"  ours within 1.5x of its floor: {'MET' if ours['s_per_step'] <= 1.5 * ours_floor else 'NOT MET'} "
          f"({ours['s_per_step'] / ours_floor:.2f}x)")
    if pyg_s:
        print(f"  5x the PyG reference is {pyg_s / 5:.3f} s a step; ours' floor here is {ours_floor:.3f} s, so this CPU "
              f"allows at most {pyg_s / ours_floor:.2f}x at this GEMM rate")


def bench_infer(fn, reps=200, device=torch.device("cpu")):
    with torch.inference_mode():
        for _ in range(20):
            fn()
        sync(device)
        ts = []
        for _ in range(reps):
            t = time.perf_counter()
            fn()
            sync(device)
            ts.append(time.perf_counter() - t)
    ts.sort()
    return ts[len(ts) // 2] * 1e3, ts[0] * 1e3


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=512)
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="3 timed steps, skip the slow rows' repeats")
    ap.add_argument("--skip-pyg", action="store_true", help="skip the (slow) PyG reference row")
    ap.add_argument("--skip-bf16", action="store_true",
                    help="skip the bf16 row (20x slower than fp32 on a CPU without native bfloat16)")
    ap.add_argument("--compile", action="store_true", help="add a row with torch.compile'd GAT kernels (compiles first)")
    ap.add_argument("--device", default="cpu", help="cpu (default) or cuda[:N]: every row on that device")
    args = ap.parse_args(argv)
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        ap.error(f"--device {args.device}: torch sees no CUDA device here")
    if args.quick:
        args.steps, args.warmup = 3, 1
    torch.set_num_threads(args.threads)

    import tacdex
    from tacdex.models import GATEncoder, build_tactile_encoder
    from tacdex.pretrain.config import ModelConfig, ObjectiveConfig
    from tacdex.pretrain.model import ForcePretrainer

    hand = tacdex.load_hand()
    ei = torch.as_tensor(np.asarray(hand.edge_index(kind="four", self_loops=True)), dtype=torch.long)
    x_all, nf_all = make_data(hand, 4 * args.batch)
    where = torch.cuda.get_device_name(device) if device.type == "cuda" else f"{os.cpu_count()} CPUs"
    print(f"torch {torch.__version__}, {args.threads} threads, {where}; batch {args.batch}; "
          f"{args.steps} timed steps after {args.warmup} warm-up; load average before {loadavg()}")

    rates_before = gemm_rate(device)
    gflops_before = max(rates_before.values())
    print(f"machine state: fp32 matmul 512x15360x960 (the net-force head's) at {rates_before['torch']:.0f} GFLOPS "
          f"in torch's BLAS, {rates_before.get('openblas', float('nan')):.0f} in OpenBLAS on one thread, now "
          f"({args.threads} threads; quiet machines gave 234-298 on the Xeon of sessions 5-12 and 125-150 on the AVX2 "
          f"EPYC of sessions 13-16: lower than the CPU's quiet figure means other work holds the cores)")
    rows = []

    def pre(backend="dense", fast=True, compile=False, fused=True):
        torch.manual_seed(0)
        m = ForcePretrainer(ModelConfig(backend=backend, compile=compile), ObjectiveConfig(fast_reencode=fast),
                            edge_index=ei)
        if not fused:
            for enc in (m.encoder, m.decoder):
                enc.fused = False
        return m

    run = functools.partial(bench_train, x_all=x_all, nf_all=nf_all, batch=args.batch, device=device)
    rows.append(run("ours (dense + partial re-encode)", pre(), steps=args.steps, warmup=args.warmup))
    if device.type == "cpu":
        rows.append(run("ours, torch's BLAS only", pre(), steps=args.steps, warmup=args.warmup, blas="torch"))
    rows.append(run("ours, layer by layer (not fused)", pre(fused=False), steps=args.steps, warmup=args.warmup))
    rows.append(run("ours, full re-encode", pre(fast=False), steps=args.steps, warmup=args.warmup))
    if not args.skip_bf16:
        rows.append(run("ours, bf16 autocast (option)", pre(), steps=args.steps, warmup=args.warmup, precision="bf16"))
    if args.compile:
        t0 = time.perf_counter()
        m = pre(compile=True)
        run("compile warm-up", m, steps=1, warmup=2)
        print(f"(torch.compile warm-up took {time.perf_counter() - t0:.0f} s)")
        rows.append(run("ours + torch.compile (option)", m, steps=args.steps, warmup=1))
    if not args.skip_pyg:
        rows.append(run("PyG reference (GATConv + Batch collation)", pre("pyg", False), steps=max(2, args.steps // 2),
                        warmup=1, collate_pyg=True, fused=False))
    from tacdex.models import blas as blas_mod
    print(f"the net-force head's forward product ({args.batch} x 15360 x 960) runs on: "
          f"{blas_mod.backend_for(args.batch, 15360, 960) if device.type == 'cpu' else 'cuda'} "
          f"(tacdex.models.blas: OpenBLAS at 1 thread on an AMD CPU for products of 1 GFLOP or more)")
    ours = rows[0]["graphs_per_s"]
    pyg = next((r["graphs_per_s"] for r in rows if r["name"].startswith("PyG")), None)
    print("\npretraining step (batch %d, published model size)" % args.batch)
    print(f"{'path':46s} {'s/step':>8s} {'cpu s':>7s} {'graphs/s':>9s} {'best':>7s} {'vs PyG ref':>10s}")
    for r in rows:
        vs_pyg = f"{r['graphs_per_s'] / pyg:9.2f}x" if pyg else "      n/a"
        print(f"{r['name']:46s} {r['s_per_step']:8.3f} {r['cpu_s_per_step']:7.2f} {r['graphs_per_s']:9.0f} "
              f"{r['best_graphs_per_s']:7.0f} {vs_pyg}")
    print("(cpu s: process CPU seconds per step over all threads; wall s/step much above cpu s / threads means the "
          "process was waiting for cores other work held)")
    if pyg:
        print(f"target: ours >= 5x the PyG reference step, same run: {'MET' if ours >= 5 * pyg else 'NOT MET'} "
              f"({ours / pyg:.2f}x)")
    else:
        print("(no verdict without the PyG reference row: --skip-pyg)")
    rate = max(gflops_before, *gemm_rate(device).values())
    gflop = {rows[0]["name"]: step_gflop(pre(), x_all, nf_all, args.batch, device)}
    if pyg:
        gflop[rows[-1]["name"]] = step_gflop(pre("pyg", False), x_all, nf_all, args.batch, device)
    print_floor(rows, gflop, rate, args.batch / pyg if pyg else None)

    print("\none-frame inference (median / best of 200, ms)")
    enc = GATEncoder(edge_index=ei).eval().to(device)
    feat = build_tactile_encoder("ours", edge_index=ei).eval().to(device)
    x1 = torch.from_numpy(x_all[:1].copy()).to(device)
    tac = {"canonical": x1}
    res = []
    for threads in (1, args.threads) if device.type == "cpu" else (args.threads,):
        torch.set_num_threads(threads)
        where = f"{threads} thread(s)" if device.type == "cpu" else str(device)
        res.append((f"GAT encoder, dense, {where}", *bench_infer(lambda: enc(x1), device=device)))
        res.append((f"GAT encoder, PyG, {where}", *bench_infer(lambda: enc(x1, backend="pyg"), device=device)))
        res.append((f"'ours' feature (GAT + Linear 15360->512), {where}", *bench_infer(lambda: feat(tac), device=device)))
    for name, med, best in res:
        print(f"{name:60s} {med:7.3f} {best:7.3f}")
    print(f"\nload average after {loadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
