"""`CompiledSampling`: the DDIM loop of `DiffusionPolicyModel.sample` as one ONNX Runtime graph.

At batch 1 the sampler is about 25,000 small ATen calls (16 U-Net steps of a few hundred
calls each) for under 1 GFLOP, so eager PyTorch spends its time in per-call overhead, not
arithmetic. Here the whole loop (every denoising step, the DDIM updates, the clipping) is
exported once as one ONNX graph and run by ONNX Runtime's CPU executor: one call per sample,
no Python between operations, constants folded and each convolution one `Conv` node.

The U-Net's short sequences are exported in their time-major form (`unet.conv1d_tm`): each
convolution is a Gather of whole time rows and one Gemm over a prepacked weight, which ran a
sample 1.2x faster on ONNX Runtime than one Conv node per convolution
(benches/sampler_graph.py; at batch 1 a convolution is a matrix times a few columns, and
Gemm vectorises over the output channels where MLAS's Conv vectorises over those columns).

`Policy` holds one `CompiledSampling` and passes it to `model.sample` (its `sampler`
argument). The graph holds the weights as constants: it is exported again when any U-Net
weight changes, and kept per input shape and schedule. A loop that cannot be compiled
(no onnxruntime, a device other than the CPU, an export error) warns once with the reason
and runs eagerly from then on: slower, the same actions.
"""
from __future__ import annotations

import io
import warnings
from typing import Optional

import numpy as np
import torch


class CompiledSampling:
    """ONNX Runtime sessions of `model.sample`'s DDIM loop, each run with `num_threads`
    intra-op threads (None: torch's current setting)."""

    def __init__(self, num_threads: Optional[int] = 1, max_graphs: int = 4):
        self.num_threads = num_threads
        self.max_graphs = max_graphs
        self.cache: dict = {}
        self.failed: Optional[str] = None  # why compiling is impossible, once it has failed

    def denoiser(self, loop: torch.nn.Module, x: torch.Tensor, cond: torch.Tensor):
        """The compiled graph of `loop` for the shapes of `x` and `cond` (exported now if missing
        or stale), or `loop` itself once compiling has failed."""
        if self.failed is not None:
            return loop
        key = (tuple(x.shape), tuple(cond.shape), x.dtype, x.device, loop.signature)
        # (identity, in-place version) of every weight: a new or updated weight makes the graph stale
        weights = [(id(p), p._version) for p in loop.unet.parameters()]
        hit = self.cache.get(key)
        if hit is not None and hit[0] == weights:
            return hit[1]
        try:
            graph = _OnnxLoop(loop, x, cond, self.num_threads)
        except Exception as err:  # noqa: BLE001 - compiling costs speed only: the eager loop gives the same actions
            self.failed = f"{type(err).__name__}: {err}"
            warnings.warn(f"tacdex.policy: sampling with the eager DDIM loop (about 2x slower at batch 1), "
                          f"because it could not be compiled: {self.failed}", stacklevel=3)
            return loop
        if len(self.cache) >= self.max_graphs:
            self.cache.clear()
        self.cache[key] = (weights, graph)
        return graph


def export_onnx(loop: torch.nn.Module, x: torch.Tensor, cond: torch.Tensor) -> bytes:
    """The DDIM loop `loop` as an ONNX graph (inputs x, cond; output x0) at the shapes of `x` and
    `cond`."""
    buf = io.BytesIO()
    with torch.inference_mode(False), torch.no_grad(), warnings.catch_warnings():
        # (the exporter's tracer warns that shape-dependent branches are fixed at these
        # shapes: they are, and the cache key holds the shapes)
        warnings.simplefilter("ignore")
        example = (torch.zeros(x.shape, dtype=x.dtype), cond.detach().clone())
        # (the exporter runs the loop in eval mode and restores the U-Net's mode after)
        torch.onnx.export(loop, example, buf, dynamo=False, opset_version=18,
                          input_names=["x", "cond"], output_names=["x0"])
    return buf.getvalue()


class _OnnxLoop:
    """One DDIM loop exported to ONNX and loaded in an ONNX Runtime session: called as the loop
    is, (x, cond) -> x_0."""

    def __init__(self, loop: torch.nn.Module, x: torch.Tensor, cond: torch.Tensor, num_threads: Optional[int]):
        if x.device.type != "cpu":
            raise RuntimeError(f"the compiled sampler runs on the CPU only, and this policy is on {x.device}")
        import onnxruntime as ort  # the train extra's dependency; a missing one is a reason to fall back

        graph = export_onnx(loop, x, cond)
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = num_threads or torch.get_num_threads()
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        # idle threads sleep instead of spinning: on a shared CPU a spinning thread takes a core from others
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        self.session = ort.InferenceSession(graph, opts, providers=["CPUExecutionProvider"])

    def __call__(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        feed = {"x": np.ascontiguousarray(x.numpy()), "cond": np.ascontiguousarray(cond.numpy())}
        return torch.from_numpy(self.session.run(None, feed)[0])
