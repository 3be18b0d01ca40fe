"""Simulated demonstrations flow into policy training: `tacdex sim demos` writes MCAP logs
with camera images, the policy's replay buffer decodes them, and a policy trains on them."""
import numpy as np

from tacdex.cli import main as cli
from tacdex.policy.replay_buffer import open_data


def test_sim_demos_train_a_policy(tmp_path):
    demos = tmp_path / "demos"
    assert cli(["sim", "demos", "--task", "open_box", "--episodes", "2", "--out", str(demos), "--seed", "3"]) == 0
    buffer = open_data(demos, progress=False)
    assert buffer.n_episodes == 2
    assert buffer.data["image"].dtype == np.uint8 and buffer.data["image"].shape[1:] == (96, 96, 3)
    assert buffer.data["raw_force"].shape[1:] == (120, 3) and buffer.data["action"].shape[1] == 23
    assert np.abs(buffer.data["raw_force"]).sum() > 0  # the expert touched the box
    run = tmp_path / "policy"
    assert cli(["train", "--data", str(demos), "--method", "dp", "--out", str(run), "--no-progress",
                "train.num_steps=2", "train.batch_size=4", "unet.down_dims=[16,32]"]) == 0
    assert (run / "policy.pt").is_file()
