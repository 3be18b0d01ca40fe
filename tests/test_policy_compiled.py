"""Policy's compiled sampler (one ONNX Runtime graph of the DDIM loop) against the eager loop,
its fallback, and policies that share one model without touching it."""
import copy
import sys

import numpy as np
import pytest
import torch

from tacdex.data.synthetic import synthetic_buffer
from tacdex.policy import Policy, build_model, method_config
from tacdex.policy import compiled as compiled_mod
from tacdex.policy.train import normalizer_data, policy_dataset

torch.set_num_threads(1)

TABLE_I = ("ours", "dp", "hato", "tdex", "gnn")
SMALL = ["vision.image_size=(32,32)", "vision.crop_size=(28,28)", "vision.widths=(8,16)", "vision.feature_dim=16",
         "unet.down_dims=(16,32)", "unet.diffusion_step_embed_dim=16", "diffusion.num_inference_steps=4",
         "tactile.require_pretrained=false"]
KEYS = ("image", "joints", "raw_force", "arm_pose")


@pytest.fixture(scope="module")
def buf():
    return synthetic_buffer(1, 12, image_size=(32, 32), seed=3)


def _model(method, buf, extra=()):
    cfg = method_config(method, SMALL + list(extra))
    torch.manual_seed(0)
    model = build_model(cfg)
    model.normalizer.fit(normalizer_data(model, policy_dataset(cfg, buf)))  # every input's values, as training's
    return model


def _actions(policy, buf, n=9):
    ep = buf.get_episode(0)
    return np.stack([policy.act({k: ep[k][i] for k in KEYS}) for i in range(n)])


@pytest.mark.parametrize("method", TABLE_I)
def test_compiled_sampling_gives_the_eager_actions(method, buf):
    """For each Table I method: the compiled loop runs (no eager DDIM loop at act time) and its
    actions equal the eager loop's for the same noise seed, to float32 rounding, over two
    sampling calls."""
    model = _model(method, buf)
    compiled, eager = Policy(model, seed=5, jit=True), Policy(model, seed=5, jit=False)
    assert compiled.compiled.failed is None and len(compiled.compiled.cache) == 1
    a, b = _actions(compiled, buf), _actions(eager, buf)
    assert compiled.n_inferences == eager.n_inferences == 2
    # the newest frame was encoded by its graph (one, at batch 1), and the model stayed in eval mode
    assert compiled.compiled.encoder_failed is None and len(compiled.compiled.encoders) == 1
    assert not any(m.training for m in compiled.model.modules())
    np.testing.assert_allclose(a, b, atol=2e-5, rtol=1e-4)


def test_compiled_sampling_with_the_clock_and_net_force_inputs(buf):
    """The bench's CPU settings (spatial-softmax keypoints, the episode clock, the net-force
    input with load.z): the frame encoder's graph once answered in float64 (the exporter
    writes torch.linspace's grid as double constants), which the DDIM loop then refused. The
    graph now answers in the eager module's dtype, and the actions are the eager ones."""
    extra = ["vision.pool=spatial_softmax", "clock_steps=12", "tactile.net_force_frames=2", "tactile.net_force_gain=8",
             "tactile.net_force_components=('force.z','load.z')"]
    model = _model("ours", buf, extra)
    compiled, eager = Policy(model, seed=5), Policy(model, seed=5, jit=False)
    a, b = _actions(compiled, buf), _actions(eager, buf)
    assert compiled.compiled.failed is None and compiled.compiled.encoder_failed is None
    np.testing.assert_allclose(a, b, atol=2e-5, rtol=1e-4)


def test_compiled_graph_follows_weight_updates(buf):
    """The graph holds the weights as constants: an in-place update of a U-Net weight exports it
    again, and the actions follow the new weights; otherwise the graph is kept."""
    policy = Policy(_model("dp", buf), seed=1)
    cond = torch.randn(1, policy.model.unet.global_cond_dim)
    run = lambda c=policy.compiled: policy.model.sample(cond, torch.Generator().manual_seed(2), 4, c)  # noqa: E731
    first = next(iter(policy.compiled.cache.values()))[1]
    torch.testing.assert_close(run(), run(None), atol=2e-5, rtol=1e-4)
    assert next(iter(policy.compiled.cache.values()))[1] is first
    with torch.no_grad():
        policy.model.unet.final[1].bias.add_(0.5)
    torch.testing.assert_close(run(), run(None), atol=2e-5, rtol=1e-4)
    assert next(iter(policy.compiled.cache.values()))[1] is not first


def test_sampling_falls_back_with_a_warning_when_it_cannot_compile(buf, monkeypatch):
    """Without onnxruntime the policy says why it samples eagerly (once, at construction) and
    gives the eager actions."""
    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # import onnxruntime raises ImportError
    model = _model("dp", buf)
    with pytest.warns(UserWarning, match="could not be compiled.*onnxruntime"):
        policy = Policy(model, seed=5)
    assert "onnxruntime" in policy.compiled.failed and not policy.compiled.cache
    np.testing.assert_array_equal(_actions(policy, buf), _actions(Policy(model, seed=5, jit=False), buf))


def test_frame_encoder_falls_back_with_a_warning_and_the_eager_actions(buf, monkeypatch):
    """A frame encoder that cannot be exported (here its forward raises) is encoded eagerly
    with a warning that says why, and the policy's actions are the eager policy's: the failed
    export leaves the model in eval mode (the exporter would set a wrapper's training mode
    back on the model it wraps)."""
    model = _model("ours", buf)

    def broken(self, *flat):
        raise TypeError("no graph for this encoder")

    monkeypatch.setattr(compiled_mod._FrameFeatures, "forward", broken)
    policy = Policy(model, seed=5)
    with pytest.warns(UserWarning, match="frame encoder could not be compiled.*no graph for this encoder"):
        got = _actions(policy, buf)
    assert policy.compiled.failed is None and "no graph" in policy.compiled.encoder_failed
    assert not any(m.training for m in policy.model.modules())
    np.testing.assert_allclose(got, _actions(Policy(model, seed=5, jit=False), buf), atol=2e-5, rtol=1e-4)


def test_a_graph_that_ignores_an_input_is_refused():
    """An export that does not read one of its inputs (a step the tracer stored as a constant:
    here a detour through numpy, as an opaque fused kernel would be) is refused, naming the
    input, rather than run."""
    class ThroughNumpy(torch.nn.Module):
        def forward(self, a, b):
            return a + torch.from_numpy(b.numpy() * 2)

    with pytest.raises(RuntimeError, match="does not read its input.*in1"):
        compiled_mod._OnnxGraph(ThroughNumpy(), (torch.ones(2), torch.ones(2)), 1)


def _snapshot(model):
    """Everything a policy could change on a model: each module's attributes (by identity), its
    train/eval mode, and the weights' values, dtypes and devices."""
    attrs = {name: {k: id(v) for k, v in vars(m).items() if k != "_modules"} for name, m in model.named_modules()}
    modes = {name: m.training for name, m in model.named_modules()}
    state = {k: v.clone() for k, v in model.state_dict().items()}
    return attrs, modes, state


def test_policies_sharing_a_model_keep_their_settings_and_leave_it_as_given(buf):
    """Two policies over one model (still in training mode, as a training loop holds it), with
    different settings, used in turn: each gives what it gives alone on a copy of the model,
    and the model's attributes, modes and weights are unchanged."""
    model = _model("ours", buf)
    model.train()
    before = _snapshot(model)
    settings = [dict(seed=1, jit=True), dict(seed=2, jit=False, num_inference_steps=2)]
    alone = [_actions(Policy(copy.deepcopy(model), **s), buf) for s in settings]
    first, second = (Policy(model, **s) for s in settings)
    ep = buf.get_episode(0)
    got = [[], []]
    for i in range(9):
        obs = {k: ep[k][i] for k in KEYS}
        got[0].append(first.act(obs))
        got[1].append(second.act(obs))
    np.testing.assert_array_equal(np.stack(got[0]), alone[0])
    np.testing.assert_array_equal(np.stack(got[1]), alone[1])
    assert not np.allclose(alone[0], alone[1])
    attrs, modes, state = _snapshot(model)
    assert attrs == before[0] and modes == before[1] and model.training
    for k, v in model.state_dict().items():
        torch.testing.assert_close(v, before[2][k], atol=0, rtol=0)

