"""Declared policy inputs (`tacdex.policy.inputs`): a new observation input is one class and a
`register` call. Here one is defined in this file, a function of proprioception (the wrist's
height above its lowest point in the data, squared), trained into a tiny policy and read at
`act` time: the features grow by its width and its value reaches the observation encoder."""
import numpy as np
import pytest
import torch

from tacdex.data.synthetic import synthetic_buffer
from tacdex.policy import Policy, method_config, train
from tacdex.policy.inputs import INPUTS, policy_inputs, register, unregister
from tacdex.policy.observation import InputReader, NormalizerSpec, ObservationInput

torch.set_num_threads(1)

TINY = ["train.threads=1", "train.batch_size=8", "train.lr_warmup_steps=2", "train.log_every=1",
        "unet.down_dims=(16,32)", "unet.diffusion_step_embed_dim=16", "diffusion.num_inference_steps=4",
        "train.num_steps=3", "train.checkpoint_every=3"]


def lift(arm_pose: np.ndarray) -> np.ndarray:
    """(N, 7) wrist poses -> (N, 1): the wrist's height (above -0.2 m) squared."""
    return ((np.asarray(arm_pose, dtype=np.float32)[:, 2:3] + 0.2) ** 2).astype(np.float32)


class WristLift(ObservationInput):
    """The new input: computed from the buffer for training, from the observation at `act`."""

    name, label = "wrist_lift", "wrist lift"
    observation_keys = ("arm_pose",)
    monitored = True

    def width(self, encoder) -> int:
        return 1

    def normalizer_spec(self) -> NormalizerSpec:
        return NormalizerSpec(["m"], ["wrist_lift"])

    def frame_array(self, buffer, hand) -> np.ndarray:
        return lift(buffer["arm_pose"][:])

    def reader(self, policy) -> InputReader:
        return _LiftReader()


class _LiftReader(InputReader):
    def read(self, frame):
        return lift(frame.arm_pose()[None])[0]


@pytest.fixture
def registered():
    register(WristLift)
    yield WristLift
    unregister(WristLift)
    assert WristLift not in INPUTS


@pytest.mark.filterwarnings("ignore:normalised observation far outside")
def test_a_new_input_trains_and_reaches_the_encoder(registered, tmp_path):
    buf = synthetic_buffer(3, 14, image_size=(32, 32), seed=4)
    cfg = method_config("dp-proprio", TINY)
    assert [i.name for i in policy_inputs(cfg)][-1] == "wrist_lift"  # after every built-in input
    train(cfg, buf, tmp_path, progress=False)
    pol = Policy.load(tmp_path, jit=False)
    enc = pol.model.obs_encoder
    unregister(WristLift)  # the same config without it: one feature fewer
    try:
        from tacdex.policy import build_model

        plain = build_model(cfg).obs_encoder
    finally:
        register(WristLift)
    assert enc.feature_dim == plain.feature_dim + 1
    block = dict(enc.feature_blocks())["wrist lift"]
    assert (block.start, block.stop) == (plain.feature_dim, plain.feature_dim + 1)
    assert "wrist_lift" in pol.model.normalizer and pol.monitor.names[-1] == "wrist_lift.wrist_lift"

    ep = buf.get_episode(0)
    obs = {k: ep[k][5] for k in ("joints", "arm_pose")}
    pol.reset(seed=0)
    pol.act(obs)
    frame = pol.history[-1]
    np.testing.assert_allclose(frame["wrist_lift"].numpy(), lift(ep["arm_pose"][5:6])[0])
    # the encoder's block is the normalised value, and another value changes the features there alone
    with torch.inference_mode():
        inputs = {k: frame[k][None] for k in ("proprio", "wrist_lift")}
        f = pol.model.frame_features(**inputs)[0]
        g = pol.model.frame_features(**{**inputs, "wrist_lift": inputs["wrist_lift"] + 0.1})[0]
        want = pol.model.normalizer.normalize("wrist_lift", frame["wrist_lift"])
    torch.testing.assert_close(f[block], want)
    changed = torch.nonzero(f != g).flatten().tolist()
    assert changed == [block.start]
    # it reaches the actions: the same observation with another lift gives another chunk
    pol.reset(seed=0)
    b = pol.act(obs)
    pol.reset(seed=0)
    pol.readers["wrist_lift"].read = lambda frame: np.array([3.0], np.float32)
    c = pol.act(obs)
    assert b.shape == c.shape and not np.allclose(b, c)
    with pytest.raises(ValueError, match="registered already"):
        register(type("Twin", (WristLift,), {}))
