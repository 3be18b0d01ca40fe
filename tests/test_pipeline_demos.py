"""Simulated demonstrations flow into policy training: `tacdex sim demos` writes MCAP logs
with camera images, the policy's replay buffer decodes them, and a policy trains on them."""
import json

import numpy as np
import pytest

from tacdex.cli import main as cli
from tacdex.data.logs import open_data

from conftest import as_sets


def test_sim_demos_train_a_policy(tmp_path, capsys):
    demos = tmp_path / "demos"
    assert cli(["sim", "demos", "--task", "open_box", "--episodes", "2", "--out", str(demos), "--seed", "3"]) == 0
    buffer = open_data(demos, progress=False)
    assert buffer.n_episodes == 2
    assert buffer.data["image"].dtype == np.uint8 and buffer.data["image"].shape[1:] == (96, 96, 3)
    assert buffer.data["raw_force"].shape[1:] == (120, 3) and buffer.data["action"].shape[1] == 23
    assert np.abs(buffer.data["raw_force"]).sum() > 0  # the expert touched the box
    run = tmp_path / "policy"
    assert cli(["train", "--data", str(demos), "--method", "dp", "--out", str(run), "--no-progress",
                *as_sets(["train.num_steps=2", "train.batch_size=4", "unet.down_dims=[16,32]"])]) == 0
    assert (run / "policy" / "model.safetensors").is_file()
    # the default preset is named on the terminal and recorded where a reader of the run looks
    assert "[preset] cpu (the default" in capsys.readouterr().out
    for record in ("config.json", "metrics.json", "policy/config.json"):
        assert json.loads((run / record).read_text())["preset"] == "cpu", record


def test_demos_log_the_measured_wrist_pose_and_training_reads_it(tmp_path):
    """The arm pose the policy trains on is the measured one, as in a rollout: not the
    previous commanded target (the two differ while the wrist tracks its target)."""
    import warnings

    from tacdex.io import read_episode
    from tacdex.sim.tasks import TaskEnv, make_task, run_episode
    from tacdex.sim.tasks.demos import write_demo

    task = make_task("open_box")
    env = TaskEnv(task, image=True, taxels=True)
    res = run_episode(task, 5, env=env, record=True)
    path = write_demo(tmp_path / "ep.mcap", res, env.sim.joint_names, env.sim.sensor_names, privileged_names=task.privileged_names)
    env.sim.close()
    measured = np.stack([r.arm_pose for r in res.records])
    ep = read_episode(path)
    np.testing.assert_allclose(ep.arm_pose, measured, atol=1e-9)
    assert ep.privileged.shape == (len(res.records), len(task.privileged_names))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no fallback to the commanded pose
        buf = open_data(path, progress=False)
    np.testing.assert_allclose(buf["arm_pose"][:], measured, atol=1e-6)
    commanded = np.stack([r.action[:7] for r in res.records])
    lag = np.abs(measured[1:, :3] - commanded[:-1, :3]).max()
    assert lag > 1e-4, "the measured and commanded wrist positions should differ while the wrist moves"
    assert "privileged" in buf.keys()


def test_noisy_demos_cli_records_the_noise(tmp_path):
    import json

    from tacdex.io import read_episode

    demos = tmp_path / "demos"
    assert cli(["sim", "demos", "--task", "sort", "--episodes", "1", "--out", str(demos), "--no-progress",
                "--noise-wrist-m", "0.01", "--noise-tau-s", "0.5", "--noise-until-s", "6", "--noise-axes", "1,1,0.5"]) == 0
    summary = json.loads((demos / "demos.json").read_text())
    assert summary["noise"] == {"wrist_m": 0.01, "tau_s": 0.5, "until_s": 6.0, "fade_s": 0.5, "from_s": 0.0,
                                "axes": [1.0, 1.0, 0.5]}
    logged = [g["action_noise"] for g in read_episode(demos / "episode_0000.mcap").metadata.values() if "action_noise" in g]
    assert [json.loads(x) for x in logged] == [summary["noise"]]  # the log says how it was made
    ep = read_episode(demos / "episode_0000.mcap")
    # the measured wrist is off the recorded (clean) command by about the noise
    gap = ep.arm_pose[1:, :3] - ep.actions[:-1, :3]
    assert 0.003 < gap.std() < 0.02
    assert cli(["sim", "demos", "--task", "sort", "--episodes", "1", "--out", str(tmp_path / "x"), "--noise-wrist-m", "-1"]) == 2
    with pytest.raises(SystemExit):  # argparse names the flag and the bad value
        cli(["sim", "demos", "--task", "sort", "--episodes", "1", "--out", str(tmp_path / "y"), "--noise-axes", "1,1"])


def test_task_noise_uses_the_tasks_own_window(tmp_path, capsys):
    import json
    from dataclasses import asdict

    from tacdex.sim.tasks import task_class

    demos = tmp_path / "demos"
    assert cli(["sim", "demos", "--task", "sort", "--episodes", "1", "--out", str(demos), "--no-progress", "--task-noise"]) == 0
    own = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(task_class("sort").demo_noise).items()}
    assert json.loads((demos / "demos.json").read_text())["noise"] == own
    assert own["from_s"] > 0 and own["axes"][1] > own["axes"][0]  # a sideways window after the grasp
    capsys.readouterr()
    assert cli(["sim", "demos", "--task", "flip", "--episodes", "1", "--out", str(tmp_path / "f"), "--task-noise"]) == 2
    assert "task 'flip' has no DART window of its own" in capsys.readouterr().err
    assert cli(["sim", "demos", "--task", "sort", "--episodes", "1", "--out", str(tmp_path / "g"), "--task-noise",
                "--noise-wrist-m", "0.01"]) == 2
    assert "exclude each other" in capsys.readouterr().err
