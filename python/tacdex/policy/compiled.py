"""`CompiledSampling`: the DDIM loop of `DiffusionPolicyModel.sample`, and the frame encoder
`DiffusionPolicyModel.frame_features`, each as one ONNX Runtime graph.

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

The newest frame's encoding (camera ResNet, tactile encoder, normalisation) runs as a second
graph: on ONNX Runtime the camera's ResNet took 3.4 ms where eager PyTorch took 6.4 ms
(benches/policy.py times the whole sampling call).

`Policy` holds one `CompiledSampling`: it passes it to `model.sample` (its `sampler` argument)
and encodes frames through `frame_encoder`. A graph holds the weights as constants: it is
exported again when a weight or buffer it reads changes, and kept per input shape (and, for
the loop, schedule). A part that cannot be compiled (no onnxruntime, a device other than the
CPU, an export error) warns once with the reason and runs eagerly from then on: slower, the
same actions.
"""
from __future__ import annotations

import io
import warnings
from typing import Callable, Optional

import numpy as np
import torch


class CompiledSampling:
    """ONNX Runtime sessions of `model.sample`'s DDIM loop and of `model.frame_features`, each
    run with `num_threads` intra-op threads (None: torch's current setting)."""

    def __init__(self, num_threads: Optional[int] = 1, max_graphs: int = 4):
        self.num_threads = num_threads
        self.max_graphs = max_graphs
        self.cache: dict = {}     # DDIM loops
        self.encoders: dict = {}  # frame encoders
        self._submodules: dict = {}  # id(module) -> (module, its submodules), for _state
        self.failed: Optional[str] = None          # why the loop cannot be compiled, once it has failed
        self.encoder_failed: Optional[str] = None  # the same for the frame encoder

    def denoiser(self, loop: torch.nn.Module, x: torch.Tensor, cond: torch.Tensor):
        """The compiled graph of `loop` for the shapes of `x` and `cond` (exported now if missing
        or stale), or `loop` itself once compiling has failed."""
        if self.failed is not None:
            return loop
        key = (tuple(x.shape), tuple(cond.shape), x.dtype, x.device, loop.signature)
        graph = self._graph(self.cache, key, self._state(loop.unet), lambda: _OnnxGraph(loop, (x, cond), self.num_threads))
        if isinstance(graph, str):
            self.failed = graph
            warnings.warn(f"tacdex.policy: sampling with the eager DDIM loop (about 2x slower at batch 1), "
                          f"because it could not be compiled: {graph}", stacklevel=3)
            return loop
        return graph

    def frame_encoder(self, model: torch.nn.Module, inputs: dict) -> Callable[[dict], torch.Tensor]:
        """`model.frame_features` as a function of `inputs` (its keyword arguments; tactile a dict
        of tensors; absent or None inputs stay None), compiled for their shapes, or the eager
        call once compiling has failed."""
        eager = lambda kw: model.frame_features(**kw)  # noqa: E731
        if self.encoder_failed is not None:
            return eager
        layout = _FrameFeatures.layout(inputs)
        flat = _FrameFeatures.flatten(inputs, layout)
        key = (layout, tuple((tuple(t.shape), t.dtype, t.device) for t in flat))
        graph = self._graph(self.encoders, key, self._state(model.obs_encoder) + self._state(model.normalizer),
                            lambda: _OnnxGraph(_FrameFeatures(model, layout), flat, self.num_threads))
        if isinstance(graph, str):
            self.encoder_failed = graph
            warnings.warn(f"tacdex.policy: encoding frames eagerly, because the frame encoder could not be "
                          f"compiled: {graph}", stacklevel=3)
            return eager
        return lambda kw: graph(*_FrameFeatures.flatten(kw, layout))

    def _state(self, module: torch.nn.Module) -> list:
        """(identity, in-place version) of every weight and buffer of `module`: a new or updated
        one makes a graph holding them as constants stale. Read from each submodule's own
        dicts, the submodules listed once: `module.parameters()` walks the tree with
        generators, 3 ms a sampling call for the two graphs, more than the check is worth."""
        hit = self._submodules.get(id(module))
        if hit is None or hit[0] is not module:
            hit = self._submodules[id(module)] = (module, tuple(module.modules()))
        return [(id(t), t._version) for m in hit[1] for d in (m._parameters, m._buffers) for t in d.values()
                if t is not None]

    def _graph(self, cache: dict, key, state: list, build):
        """The cached graph at `key` if it was built from `state`, else `build()` (cached), or the
        reason (str) why building failed."""
        hit = cache.get(key)
        if hit is not None and hit[0] == state:
            return hit[1]
        try:
            graph = build()
        except Exception as err:  # noqa: BLE001 - compiling costs speed only: the eager path gives the same actions
            return f"{type(err).__name__}: {err}"
        if len(cache) >= self.max_graphs:
            cache.clear()
        cache[key] = (state, graph)
        return graph


class _FrameFeatures(torch.nn.Module):
    """`model.frame_features` over a flat tuple of tensors, so that it can be exported: the
    layout names each tensor's input (a dict-valued input's, such as the tactile arrays, by
    key), in the order of `inputs`."""

    def __init__(self, model: torch.nn.Module, layout: tuple):
        super().__init__()
        self.model, self.layout = model, layout

    @staticmethod
    def layout(inputs: dict) -> tuple:
        out = []
        for name, v in inputs.items():
            if isinstance(v, dict):
                out += [(name, k) for k in sorted(v)]
            elif v is not None:
                out.append((name, None))
        return tuple(out)

    @staticmethod
    def flatten(inputs: dict, layout: tuple) -> tuple:
        return tuple(inputs[name] if key is None else inputs[name][key] for name, key in layout)

    def forward(self, *flat: torch.Tensor) -> torch.Tensor:
        kw: dict = {}
        for (name, key), t in zip(self.layout, flat):
            if key is None:
                kw[name] = t
            else:
                kw[name] = {**kw.get(name, {}), key: t}
        return self.model.frame_features(**kw)


def export_onnx(module: torch.nn.Module, inputs: tuple) -> bytes:
    """`module` as an ONNX graph at the shapes of `inputs` (graph inputs in0, in1, ...; output
    out)."""
    buf = io.BytesIO()
    # the exporter traces in eval mode, then sets the top module's mode back recursively: a
    # wrapper built in training mode would leave the model it wraps in training mode (dropout,
    # random crops). So every submodule's own mode is put back as it was.
    modes = [(m, m.training) for m in module.modules()]
    try:
        with torch.inference_mode(False), torch.no_grad(), warnings.catch_warnings():
            # (the exporter's tracer warns that shape-dependent branches are fixed at these
            # shapes: they are, and the cache key holds the shapes)
            warnings.simplefilter("ignore")
            example = tuple(t.detach().clone() for t in inputs)
            torch.onnx.export(module, example, buf, dynamo=False, opset_version=18,
                              input_names=[f"in{i}" for i in range(len(inputs))], output_names=["out"])
    finally:
        for m, training in modes:
            m.training = training
    return buf.getvalue()


class _OnnxGraph:
    """A module exported to ONNX and loaded in an ONNX Runtime session: called as the module is,
    with tensors of the example's shapes."""

    def __init__(self, module: torch.nn.Module, inputs: tuple, num_threads: Optional[int]):
        bad = [t.device for t in inputs if t.device.type != "cpu"]
        if bad:
            raise RuntimeError(f"the compiled sampler runs on the CPU only, and this policy is on {bad[0]}")
        import onnxruntime as ort  # the train extra's dependency; a missing one is a reason to fall back

        graph = export_onnx(module, inputs)
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = num_threads or torch.get_num_threads()
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        # idle threads sleep instead of spinning: on a shared CPU a spinning thread takes a core from others
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        self.session = ort.InferenceSession(graph, opts, providers=["CPUExecutionProvider"])
        self.names = [i.name for i in self.session.get_inputs()]
        if len(self.names) != len(inputs):
            # the exporter drops an input the graph does not read: a step it could not trace (an
            # opaque autograd.Function, a .item()) was stored as a constant, and the graph is wrong
            missing = sorted(set(f"in{i}" for i in range(len(inputs))) - set(self.names))
            raise RuntimeError(f"the exported graph does not read its input(s) {', '.join(missing)}")
        # the graph answers as the module does on the example, in the module's dtype (a traced
        # Python scalar can come out as a double constant and promote the graph's output)
        with torch.no_grad():
            eager = module(*inputs)
        self.dtype = eager.dtype
        got = self(*inputs)
        if got.shape != eager.shape or not torch.allclose(got, eager, rtol=1e-3, atol=1e-4):
            diff = (got - eager).abs().max().item() if got.shape == eager.shape else f"shape {tuple(got.shape)}"
            raise RuntimeError(f"the exported graph differs from the eager module on its example ({diff})")

    def __call__(self, *inputs: torch.Tensor) -> torch.Tensor:
        feed = {n: np.ascontiguousarray(t.numpy()) for n, t in zip(self.names, inputs)}
        return torch.from_numpy(self.session.run(None, feed)[0]).to(self.dtype)
