"""The compiled DDIM loop's ONNX graph in two layouts, timed side by side.

`Policy` exports its DDIM loop once as an ONNX graph (tacdex/policy/compiled.py). The U-Net's
short sequences (length <= unet.TIME_MAJOR_MAX_LEN) are exported in time-major form: each
convolution is a Gather of whole time rows and one Gemm over a prepacked weight. The other
layout is one Conv node per convolution (what the export gives with the time-major form off).
At batch 1 a convolution is a weight matrix times 4-16 columns: MLAS's Conv runs that with the
weight as the streamed operand and the few columns as the vectorised one, while Gemm with the
columns as rows vectorises over the output channels.

For each method this prints both graphs' node counts after ONNX Runtime's optimisation, their
sampling times (process CPU time and wall time, interleaved call by call, one intra-op thread),
their ratio and their largest difference from the eager loop. With --profile, the time per op
type of the time-major graph (ONNX Runtime's profiler, which inflates small nodes).

    .venv/bin/python benches/sampler_graph.py --methods dp,ours --iters 40
"""
from __future__ import annotations

import argparse
import collections
import json
import os
import tempfile
import time

import numpy as np
import torch

from tacdex.policy import build_model, method_config
from tacdex.policy import unet as unet_mod
from tacdex.policy.compiled import export_onnx
from tacdex.policy.model import _DDIMLoop, ddim_coefficients


def ddim_loop(method: str):
    cfg = method_config(method, ["tactile.require_pretrained=false"])
    model = build_model(cfg).eval()
    sched = model.inference_scheduler
    sched.set_timesteps(cfg.diffusion.num_inference_steps)
    loop = _DDIMLoop(model.unet, sched.timesteps, ddim_coefficients(sched), sched.config.prediction_type == "epsilon",
                     float(sched.config.clip_sample_range) if sched.config.clip_sample else None)
    g = torch.Generator().manual_seed(0)
    x = torch.randn(1, cfg.diffusion.horizon, cfg.action_dim, generator=g)
    cond = torch.randn(1, model.unet.global_cond_dim, generator=g)
    return loop, x, cond


def export(loop, x, cond, time_major: bool) -> bytes:
    saved = unet_mod.TIME_MAJOR_MAX_LEN
    unet_mod.TIME_MAJOR_MAX_LEN = saved if time_major else 0  # 0: every convolution a Conv node
    try:
        return export_onnx(loop, (x, cond))
    finally:
        unet_mod.TIME_MAJOR_MAX_LEN = saved


def session(graph: bytes, profile_prefix=None, optimized_path=None):
    import onnxruntime as ort
    o = ort.SessionOptions()
    o.intra_op_num_threads, o.inter_op_num_threads = 1, 1
    o.add_session_config_entry("session.intra_op.allow_spinning", "0")
    if profile_prefix:
        o.enable_profiling, o.profile_file_prefix = True, profile_prefix
    if optimized_path:
        o.optimized_model_filepath = optimized_path
        o.log_severity_level = 3  # (it warns that a saved optimised graph is specific to this CPU: it is only counted)
    return ort.InferenceSession(graph, o, providers=["CPUExecutionProvider"])


def optimized_node_count(graph: bytes) -> int:
    import onnx
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "opt.onnx")
        session(graph, optimized_path=path)
        return len(onnx.load(path).graph.node)


def weight_mb(unet: torch.nn.Module) -> float:
    """MB of the convolution weights one U-Net step reads (the step embedding and the FiLM
    linears run once a sample, before the loop)."""
    return sum(m.weight.numel() * m.weight.element_size() for m in unet.modules()
               if isinstance(m, (torch.nn.Conv1d, torch.nn.ConvTranspose1d))) / 1e6


def op_profile(graph: bytes, feed: dict, runs: int = 10) -> list:
    with tempfile.TemporaryDirectory() as d:
        s = session(graph, profile_prefix=os.path.join(d, "prof"))
        for _ in range(runs):
            s.run(None, feed)
        with open(s.end_profiling()) as f:
            events = json.load(f)
    agg = collections.defaultdict(lambda: [0, 0.0])
    for e in events:
        if e.get("cat") == "Node" and e["name"].endswith("_kernel_time"):
            a = agg[e["args"]["op_name"]]
            a[0] += 1
            a[1] += e["dur"]
    return sorted(((op, n // runs, us / runs / 1e3) for op, (n, us) in agg.items()), key=lambda r: -r[2])


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--methods", default="dp,ours")
    ap.add_argument("--iters", type=int, default=40)
    ap.add_argument("--profile", action="store_true", help="time per op type of the time-major graph")
    args = ap.parse_args()
    torch.set_num_threads(1)
    print(f"torch {torch.__version__}, 1 intra-op thread; load average before: {os.getloadavg()}")
    print(f"{'method':8s} {'layout':11s} {'nodes':>6s} {'CPU p50':>8s} {'wall p50':>9s} {'wall p99':>9s} {'max |diff|':>10s}")
    for method in args.methods.split(","):
        loop, x, cond = ddim_loop(method)
        with torch.no_grad():
            ref = loop(x, cond).numpy()
        feed = {"in0": x.numpy(), "in1": cond.numpy()}
        graphs = {name: export(loop, x, cond, name == "time-major") for name in ("conv nodes", "time-major")}
        sessions = {name: session(g) for name, g in graphs.items()}
        cpu, wall = collections.defaultdict(list), collections.defaultdict(list)
        for i in range(args.iters + 5):
            for name, s in sessions.items():
                c0, t0 = time.process_time(), time.perf_counter()
                s.run(None, feed)
                if i >= 5:
                    cpu[name].append(time.process_time() - c0)
                    wall[name].append(time.perf_counter() - t0)
        for name, s in sessions.items():
            err = float(np.abs(s.run(None, feed)[0] - ref).max())
            print(f"{method:8s} {name:11s} {optimized_node_count(graphs[name]):6d} {np.median(cpu[name]) * 1e3:8.1f} "
                  f"{np.median(wall[name]) * 1e3:9.1f} {np.percentile(wall[name], 99) * 1e3:9.1f} {err:10.2e}")
        r = np.median(wall["conv nodes"]) / np.median(wall["time-major"])
        print(f"{method:8s} conv nodes / time-major (wall p50): {r:.2f}x")
        if args.profile:
            prof = op_profile(graphs["time-major"], feed)
            for op, n, ms in prof[:12]:
                print(f"    {op:24s} {n:5d} nodes/run {ms:7.2f} ms/run")
            products = sum(ms for op, _, ms in prof if op in ("Gemm", "MatMul"))
            mb = weight_mb(loop.unet) * len(loop.timesteps)
            print(f"    the matrix products alone (Gemm, MatMul): {products:.1f} ms/run, reading {mb:.0f} MB of U-Net "
                  f"weights a run ({mb / products:.1f} GB/s): the loop's floor with this engine, whatever the other "
                  f"{sum(n for op, n, _ in prof if op not in ('Gemm', 'MatMul'))} nodes cost")
    print(f"ms throughout (one DDIM loop of 16 U-Net steps at batch 1); load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
