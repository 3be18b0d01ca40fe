"""Declared policy inputs (`tacdex.policy.inputs`): a new observation input is one class, a
`register` call and its name in `PolicyConfig.inputs`. Here one is defined in this file, a
function of proprioception (the wrist's height above its lowest point in the data, squared),
trained into a tiny policy and read at `act` time: the features grow by its width and its
value reaches the observation encoder. The list of a config's inputs is checked against the
registered inputs and the settings, recorded in config.json, and absent from the configs
saved before it, which load with the same inputs."""
import json
import re

import numpy as np
import pytest
import torch

from tacdex.data.synthetic import synthetic_buffer
from tacdex.policy import Policy, PolicyConfig, apply_overrides, build_model, method_config, train
from tacdex.policy.inputs import INPUTS, input_names, policy_inputs, register, unregister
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
    cfg = method_config("dp-proprio", TINY + ["inputs=proprio,wrist_lift"])
    assert [i.name for i in policy_inputs(cfg)] == ["proprio", "wrist_lift"]
    # registered, it is read by the configs that list it alone
    assert input_names(method_config("dp-proprio", TINY)) == ("proprio",)
    train(cfg, buf, tmp_path, progress=False)
    pol = Policy.load(tmp_path, jit=False)
    assert pol.cfg.inputs == ("proprio", "wrist_lift")
    enc = pol.model.obs_encoder
    plain = build_model(cfg.replace(inputs=None)).obs_encoder  # the same config without it: one feature fewer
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


def test_the_inputs_are_checked_against_the_registered_ones_and_the_settings():
    assert input_names(method_config("dp")) == ("image", "proprio")
    assert input_names(method_config("ours", ["tactile.net_force_frames=8", "clock_steps=-1"])) == (
        "image", "tactile", "proprio", "net_force", "clock")
    assert input_names(method_config("privileged")) == ("proprio", "privileged")
    listed = apply_overrides(PolicyConfig(), ["inputs=('image', 'tactile', 'proprio')"])
    assert listed.inputs == ("image", "tactile", "proprio") == input_names(listed)
    assert apply_overrides(listed, ["inputs=none"]).inputs is None
    for overrides, message in [
        (["inputs=image,tactile,proprio,wrist_lfit"], "no observation input is named 'wrist_lfit'; the inputs are image, tactile,"),
        (["inputs=image,proprio"], "leaves out 'tactile', but tactile.encoder turns it on"),
        (["inputs=image,tactile"], "leaves out 'proprio', but it is always read"),
        (["inputs=image,tactile,proprio,clock"], "lists 'clock', but clock_steps leaves it off"),
        (["inputs=image,tactile,proprio", "tactile.net_force_frames=4"], "leaves out 'net_force', but tactile.net_force_frames"),
        (["inputs=image,tactile,proprio,proprio"], "inputs must name distinct inputs"),
    ]:
        with pytest.raises(ValueError, match=re.escape(message)):
            method_config("ours", overrides)


@pytest.mark.filterwarnings("ignore:normalised observation far outside")
def test_a_config_saved_without_the_list_loads_with_the_same_inputs(tmp_path):
    buf = synthetic_buffer(3, 14, image_size=(32, 32), seed=4)
    cfg = method_config("proprio-sums", TINY + ["clock_steps=-1"])
    assert cfg.inputs is None
    train(cfg, buf, tmp_path, progress=False)
    saved = json.loads((tmp_path / "config.json").read_text())
    assert saved["inputs"] == ["proprio", "net_force", "clock"]  # training records the list
    pol = Policy.load(tmp_path, jit=False)
    # as a policy trained before the list was recorded: its config.json (and checkpoint) without it
    for path in (tmp_path / "config.json", tmp_path / "policy" / "config.json"):
        old = json.loads(path.read_text())
        del old["inputs"]
        path.write_text(json.dumps(old))
    ck = torch.load(tmp_path / "latest.pt", weights_only=True)
    del ck["config"]["inputs"]
    torch.save(ck, tmp_path / "latest.pt")
    old = Policy.load(tmp_path, jit=False)
    assert old.cfg.inputs is None and [i.name for i in old.inputs] == ["proprio", "net_force", "clock"]
    assert old.model.state_dict().keys() == pol.model.state_dict().keys()
    assert old.model.obs_encoder.feature_blocks() == pol.model.obs_encoder.feature_blocks()
    ep = buf.get_episode(1)
    for p in (pol, old):
        p.reset(seed=0)
    for t in (3, 4, 5):
        obs = {k: ep[k][t] for k in ("joints", "arm_pose", "raw_force")}
        np.testing.assert_array_equal(pol.act(obs), old.act(obs))
    # and its run resumes: the checkpoint's settings, the list aside, are the requested ones
    assert train(cfg, buf, tmp_path, resume=True, progress=False)["step"] == 3
