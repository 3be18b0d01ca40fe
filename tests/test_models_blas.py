"""tacdex.models.blas: BlasLinear is nn.Linear whichever BLAS runs its products (the speed is
measured by benches/pretrain.py, not asserted here)."""
from __future__ import annotations

import pytest
import torch
import torch.nn as nn
from threadpoolctl import threadpool_info

from tacdex.models import blas


@pytest.fixture(autouse=True)
def auto_backend():
    yield
    blas.set_backend("auto")


def pair(seed: int = 0, n_in: int = 300, n_out: int = 40):
    torch.manual_seed(seed)
    ref = nn.Linear(n_in, n_out)
    ours = blas.BlasLinear(n_in, n_out)
    ours.load_state_dict(ref.state_dict())
    return ref, ours


def run(layer, x, g):
    x = x.clone().requires_grad_(True)
    y = layer(x)
    y.backward(g)
    return y.detach(), x.grad, layer.weight.grad, layer.bias.grad


def openblas_threads() -> list:
    return [i["num_threads"] for i in threadpool_info() if i["internal_api"] == "openblas"]


@pytest.mark.parametrize("backend", ["openblas", "torch", "auto"])
@pytest.mark.parametrize("threads", [1, 2])
def test_same_values_and_gradients_as_linear(backend, threads):
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        blas.set_backend(backend)
        ref, ours = pair()
        x, g = torch.randn(65, 300), torch.randn(65, 40)  # odd rows: the split over threads is uneven
        for want, got in zip(run(ref, x, g), run(ours, x, g)):
            torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
    finally:
        torch.set_num_threads(before)


def test_openblas_threads_are_left_as_found():
    before = openblas_threads()
    blas.set_backend("openblas")
    ref, ours = pair()
    run(ours, torch.randn(8, 300), torch.randn(8, 40))
    assert openblas_threads() == before


@pytest.mark.parametrize("amd", [True, False])
def test_auto_is_a_rule_of_threads_cpu_and_size(monkeypatch, amd):
    """OpenBLAS only for a single-threaded torch on an AMD CPU and a product of at least
    OPENBLAS_MIN_GFLOP, every time alike (a resumed run must compute as the first did)."""
    monkeypatch.setattr(blas, "amd_cpu", lambda: amd)
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        big = blas.backend_for(512, 15360, 960)  # the net-force head's forward, 15 GFLOP
        assert big == ("openblas" if amd else "torch")
        assert blas.backend_for(32, 3840, 240) == "torch"  # 0.06 GFLOP
        assert blas.backend_of(nn.Linear(15360, 960), 512) == big
        torch.set_num_threads(2)
        assert blas.backend_for(512, 15360, 960) == "torch"
    finally:
        torch.set_num_threads(before)


def test_other_inputs_take_linears_path():
    blas.set_backend("openblas")
    ref, ours = pair()
    x = torch.randn(4, 300)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert ours(x).dtype == torch.bfloat16  # autocast: nn.Linear's bf16 product
    x3 = torch.randn(2, 4, 300)  # not 2-D
    torch.testing.assert_close(ours(x3), ref(x3))
    ours64, ref64 = ours.double(), ref.double()
    torch.testing.assert_close(ours64(x.double()), ref64(x.double()))


def test_state_dict_is_linears():
    ref, ours = pair()
    assert list(ours.state_dict()) == list(ref.state_dict())


def test_bad_backend_is_named():
    with pytest.raises(ValueError, match="one of auto, torch, openblas"):
        blas.set_backend("mkl")


def test_exports_as_linear():
    """An ONNX export records nn.Linear's product (the tracer cannot see into numpy): the
    graph runs and answers as the layer does."""
    import io

    import onnxruntime as ort
    blas.set_backend("openblas")
    ref, ours = pair()
    x = torch.randn(3, 300)
    buf = io.BytesIO()
    with torch.no_grad():
        torch.onnx.export(ours, (x,), buf, dynamo=False, input_names=["x"], output_names=["y"])
    got = ort.InferenceSession(buf.getvalue(), providers=["CPUExecutionProvider"]).run(None, {"x": x.numpy()})[0]
    torch.testing.assert_close(torch.from_numpy(got), ref(x).detach(), rtol=1e-5, atol=1e-5)
