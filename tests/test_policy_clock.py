"""The episode clock (`clock_steps`): per-episode step indices in training equal the rollout's
counter, -1 resolves to the longest demonstration, a policy trained with it reads it, and bad
settings are refused by name."""
import json

import numpy as np
import pytest
import torch

from tacdex.data.synthetic import synthetic_buffer
from tacdex.policy import Policy, method_config, train
from tacdex.policy import clock_input

torch.set_num_threads(1)

TINY = ["train.threads=1", "train.batch_size=8", "train.lr_warmup_steps=2", "train.log_every=1",
        "unet.down_dims=(16,32)", "unet.diffusion_step_embed_dim=16", "diffusion.num_inference_steps=4"]


def test_steps_restart_per_episode_and_clip():
    np.testing.assert_array_equal(clock_input.episode_steps([3, 7]), [0, 1, 2, 0, 1, 2, 3])
    np.testing.assert_array_equal(clock_input.buffer_input([3, 7], 2)[:, 0], [0, 1, 2, 0, 1, 2, 2])
    assert clock_input.longest_episode([3, 7, 8]) == 3
    assert clock_input.value(10, 4)[0] == 4 and clock_input.value(1, 4)[0] == 1
    with pytest.raises(ValueError, match="clock_steps >= 1"):
        clock_input.buffer_input([3], 0)
    with pytest.raises(ValueError, match="no episodes"):
        clock_input.longest_episode([])


def test_bad_settings_are_refused_by_name():
    with pytest.raises(ValueError, match="clock_steps must be >= 0"):
        method_config("dp-proprio", ["clock_steps=-2"])


def test_a_policy_trained_with_the_clock_counts_its_own_steps(tmp_path):
    buf = synthetic_buffer(2, 12, image_size=(32, 32), seed=3)
    cfg = method_config("dp-proprio", TINY + ["clock_steps=-1", "train.num_steps=2", "train.checkpoint_every=2"])
    train(cfg, buf, tmp_path, progress=False)
    saved = json.loads((tmp_path / "config.json").read_text())
    assert saved["clock_steps"] == 11  # two episodes of 12 steps: the last index
    assert "clock" in json.loads((tmp_path / "normalizer.json").read_text())
    pol = Policy.load(tmp_path, jit=False)
    assert pol.model.obs_encoder.widths["clock"] == 1

    def run():
        pol.reset(seed=0)
        out = [pol.act({k: buf[k][i] for k in ("joints", "arm_pose")}) for i in range(14)]
        return np.array(out), [float(f[clock_input.KEY][0]) for f in pol.history]

    a, clocks = run()
    assert clocks == [11.0, 11.0]  # past the longest demonstration the clock stays at its end
    b, _ = run()
    np.testing.assert_allclose(a, b)  # reset restarts the clock
    # the clock reaches the actions: the same frame and noise seed at another step give another action
    obs = {k: buf[k][0] for k in ("joints", "arm_pose")}
    pol.reset(seed=0)
    at_start = pol.act(obs)
    pol.reset(seed=0)
    pol.step = 8
    assert not np.allclose(at_start, pol.act(obs))

def test_a_model_is_not_built_with_an_unresolved_clock():
    from tacdex.policy import build_model

    with pytest.raises(ValueError, match="clock_steps=-1"):
        build_model(method_config("dp-proprio", ["clock_steps=-1"]))
