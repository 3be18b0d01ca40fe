"""A float32 Linear whose three products may run on numpy's OpenBLAS instead of torch's BLAS.

The pretraining step's largest products are the net-force head's first Linear (512 x 15360 x
960, forward and both gradients: 45 of the step's 65 GFLOP). torch's CPU wheels do them in
MKL, which on AMD CPUs runs well below OpenBLAS: on the AVX2 EPYC of session 16 the three
ran at 126-151 GFLOPS in MKL against 176-187 in numpy's OpenBLAS (2 threads), 67-77
against 93-95 at 1 thread. (The GAT policies' projection, 15360 -> 512 at 128 rows, stays an
nn.Linear: OpenBLAS made no measurable difference to their 1-thread training step, 939
against 926 ms.)

Only single-threaded runs use OpenBLAS (torch at 1 thread, as the bench's pretraining jobs
run): there a step ran 1.08-1.13x faster (benches/pretrain.py and interleaved pairs). With more threads
torch's BLAS stays. OpenBLAS's own threads spin for a while after each call, and torch's next
parallel operation then waits for the cores they hold (torch's next GEMM ran 60x slower);
splitting the rows over Python threads, one single-threaded OpenBLAS call each, avoided that
but was slower in the step at 2 threads on a loaded machine (0.867 against 0.817 s).

Which BLAS a product uses is a rule, not a timing, so that a run gives the same numbers
whenever it is run or resumed on one machine (a resumed pretraining run must match an
uninterrupted one bit for bit): OpenBLAS where torch runs on one thread, the CPU is AMD's
(where MKL was measured slower; on Intel CPUs MKL stays) and the product is at least
`OPENBLAS_MIN_GFLOP` (the gain was measured on the head's 15 GFLOP products; small ones stay
in torch's BLAS). Only 2-D float32 CPU inputs outside autocast take this path; everything
else is `nn.Linear`'s.
"""
from __future__ import annotations

from functools import lru_cache
from typing import Optional

import numpy as np
import torch
import torch.nn as nn

BACKENDS = ("auto", "torch", "openblas")
OPENBLAS_MIN_GFLOP = 1.0
_backend = "auto"


def set_backend(name: str) -> None:
    """"auto" (the rule above, the default), or always "torch" / "openblas" (for
    side-by-side benchmarks and tests)."""
    global _backend
    if name not in BACKENDS:
        raise ValueError(f"BLAS backend must be one of {', '.join(BACKENDS)}, got {name!r}")
    _backend = name


_UNSET = object()
_controller = _UNSET


def _openblas():
    """numpy's OpenBLAS as a threadpoolctl controller (None where numpy has no OpenBLAS)."""
    global _controller
    if _controller is _UNSET:
        from threadpoolctl import ThreadpoolController
        ctl = ThreadpoolController().select(internal_api="openblas")
        _controller = ctl if ctl.lib_controllers else None
    return _controller


def _openblas_mm(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """a (M, K) @ b (K, N) in OpenBLAS on the calling thread (its own threads held at one)."""
    out = torch.empty(a.shape[0], b.shape[1], dtype=torch.float32)
    with _openblas().limit(limits=1):
        np.matmul(a.detach().numpy(), b.detach().numpy(), out=out.numpy())
    return out


@lru_cache(maxsize=1)
def amd_cpu() -> bool:
    """Whether this is an AMD CPU (from /proc/cpuinfo; False where it cannot be read)."""
    try:
        with open("/proc/cpuinfo") as f:
            return any(line.startswith("vendor_id") and "AuthenticAMD" in line for line in f)
    except OSError:
        return False


def backend_for(m: int, k: int, n: int) -> str:
    """The BLAS an (m, k) @ (k, n) product runs on now: "openblas" or "torch"."""
    if _backend != "auto":
        return _backend if _backend == "torch" or _openblas() is not None else "torch"
    if (torch.get_num_threads() == 1 and 2 * m * k * n >= OPENBLAS_MIN_GFLOP * 1e9 and amd_cpu()
            and _openblas() is not None):
        return "openblas"
    return "torch"


def mm(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """a @ b for 2-D float32 CPU tensors, on the BLAS `backend_for` names."""
    if backend_for(a.shape[0], a.shape[1], b.shape[1]) == "openblas":
        return _openblas_mm(a, b)
    return torch.mm(a.detach(), b.detach())


class _LinearFunction(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, weight, bias):
        ctx.save_for_backward(x, weight)
        ctx.has_bias = bias is not None
        y = mm(x, weight.t())
        return y.add_(bias) if bias is not None else y

    @staticmethod
    def backward(ctx, g):
        x, weight = ctx.saved_tensors
        g = g.contiguous()
        gx = mm(g, weight) if ctx.needs_input_grad[0] else None
        gw = mm(g.t(), x) if ctx.needs_input_grad[1] else None
        gb = g.sum(0) if ctx.has_bias and ctx.needs_input_grad[2] else None
        return gx, gw, gb


class BlasLinear(nn.Linear):
    """`nn.Linear` (same parameters and state dict) whose products run on OpenBLAS where
    `backend_for` names it (2-D float32 CPU inputs outside autocast); everything else takes
    `nn.Linear`'s own path. The forward and both gradients have the same FLOP count, so the
    forward's choice is the layer's."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if _takes_blas_path(x, self.weight) and backend_of(self, x.shape[0]) == "openblas":
            return _LinearFunction.apply(x, self.weight, self.bias)
        return super().forward(x)


def _takes_blas_path(x: torch.Tensor, weight: torch.Tensor) -> bool:
    # (an ONNX export or a trace records nn.Linear's product: a tracer cannot see into numpy)
    return (x.dim() == 2 and x.device.type == "cpu" and x.dtype == torch.float32 and weight.dtype == torch.float32
            and not torch.is_autocast_enabled("cpu") and not torch.onnx.is_in_onnx_export()
            and not torch.jit.is_tracing())


def backend_of(layer: nn.Linear, batch: int) -> str:
    """The BLAS the forward product of `layer` runs on at `batch` rows, now."""
    return backend_for(batch, layer.in_features, layer.out_features)
