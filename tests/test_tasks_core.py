"""Simulated tasks: success detection on hand-made states, experts on a small seed set,
`tacdex sim demos` episodes read back."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from tacdex.sim.tasks import TaskEnv, make_task, policy_obs, run_episode
from tacdex.geometry import quat_axis_angle, quat_mul, quat_yaw

# the fast suite's seeds per task and the full set (slow)
FAST_SEEDS = {"open_box": [0, 1, 2], "reorient": [0, 1, 2], "flip": [0, 1, 2], "assembly": [0, 1, 2]}
FULL_SEEDS = list(range(100, 200))  # the measured set (`tacdex sim experts --seeds 100:200`)
RATE = 0.9


def _env(name):
    return TaskEnv(make_task(name), image=False, taxels=False)


def test_open_box_success_detection():
    env = _env("open_box")
    env.reset(0)
    t, sim = env.task, env.sim
    assert not t.success(sim, env.init) and t.failure(sim, env.init) == "lid_shut"
    hinge = sim.model.jnt_qposadr[sim.model.joint("lid_hinge").id]
    sim.data.qpos[hinge] = np.deg2rad(90)
    sim.step(1)
    assert t.lid_angle(sim) > 80 and t.success(sim, env.init)
    sim.data.qpos[hinge] = np.deg2rad(30)
    sim.step(1)
    assert not t.success(sim, env.init) and t.failure(sim, env.init) == "lid_partly_open"
    # open but pushed away 5 cm
    x, y = env.init["box_xy"]
    t.set_free(sim, "box_free", [x + 0.05, y, 0.0255], [1, 0, 0, 0])
    sim.data.qpos[hinge] = np.deg2rad(90)
    sim.step(1)
    assert not t.success(sim, env.init) and t.failure(sim, env.init) == "box_pushed"


def test_assembly_success_detection():
    env = _env("assembly")
    env.reset(0)
    t, sim = env.task, env.sim
    assert not t.success(sim, env.init) and t.failure(sim, env.init) == "not_entered"
    from tacdex.sim.tasks.assembly import MOUTH_X, PEG

    t.set_free(sim, "peg_free", [MOUTH_X - 0.045 + PEG[0], 0.0, PEG[2]], quat_yaw(0.0))  # 4.5 cm deep, square
    sim.step(5)
    assert t.success(sim, env.init)
    t.set_free(sim, "peg_free", [MOUTH_X - 0.01 + PEG[0], 0.0, PEG[2]], quat_yaw(0.0))  # only 1 cm in
    sim.step(5)
    assert not t.success(sim, env.init) and t.failure(sim, env.init) == "not_deep_enough"
    t.set_free(sim, "peg_free", [0.2, 0.1, PEG[2]], quat_yaw(0.0))  # beside the socket
    sim.step(5)
    assert not t.success(sim, env.init)


def test_flip_success_detection():
    env = _env("flip")
    env.reset(0)
    t, sim = env.task, env.sim
    from tacdex.sim.tasks.flip import HALF_H, SHORT

    assert not t.success(sim, env.init) and t.failure(sim, env.init) == "not_flipped"
    t.set_free(sim, "cap_free", [0.05, 0.0, HALF_H], quat_axis_angle([1, 0, 0], np.pi))  # top down
    sim.step(20)
    assert t.tilt(sim) > 170 and t.success(sim, env.init)
    t.set_free(sim, "cap_free", [0.05, 0.0, SHORT], quat_axis_angle([1, 0, 0], np.pi / 2))  # on its long side
    sim.step(2)
    assert not t.success(sim, env.init) and t.failure(sim, env.init) == "on_edge"
    t.set_free(sim, "cap_free", [0.0, 0.6, -0.7], quat_axis_angle([1, 0, 0], np.pi))  # fell on the floor
    sim.step(2)
    assert not t.success(sim, env.init) and t.failure(sim, env.init) == "off_table"


def test_reorient_shows_its_target_to_the_camera():
    """The target arrow turns with the drawn target yaw, and the camera sees it turn."""
    task = make_task("reorient")
    env = TaskEnv(task, image=True, taxels=False)
    base = task.sample(np.random.default_rng(0))
    images = []
    for target in (0.0, np.pi / 2):
        task.sample = lambda rng, target=target: dict(base, target_yaw=target)
        images.append(env.reset(0)["image"].astype(int))
        arrow = env.sim.model.body_mocapid[env.sim.model.body("target_arrow").id]
        assert np.allclose(env.sim.data.mocap_quat[arrow], quat_yaw(target))
    env.sim.close()
    changed = (np.abs(images[0] - images[1]).max(axis=2) > 30).mean()
    assert changed > 0.002, f"only {changed:.4f} of the pixels show the target's turn"


def test_reorient_success_detection():
    env = _env("reorient")
    env.reset(0)
    t, sim = env.task, env.sim
    from tacdex.sim.tasks.reorient import HALF_H, RADIUS

    x, y = env.init["bottle_xy"]
    target = env.init["target_yaw"]
    assert not t.success(sim, env.init) and t.failure(sim, env.init) == "wrong_yaw"
    t.set_free(sim, "bottle_free", [x, y, HALF_H], quat_yaw(target + np.deg2rad(5)))  # upright, 5 deg off
    sim.step(20)
    assert t.success(sim, env.init)
    t.set_free(sim, "bottle_free", [x, y, HALF_H], quat_yaw(target + np.deg2rad(15)))  # upright, 15 deg off
    sim.step(20)
    assert not t.success(sim, env.init) and t.failure(sim, env.init) == "wrong_yaw"
    lying = quat_mul(quat_yaw(target), quat_axis_angle([0, 1, 0], np.pi / 2))  # toppled, x axis still at the target yaw
    t.set_free(sim, "bottle_free", [x, y, RADIUS], lying)
    sim.step(20)
    assert not t.success(sim, env.init) and t.failure(sim, env.init) == "toppled"


@pytest.mark.parametrize("name", sorted(FAST_SEEDS))
def test_start_state_hand_clear_of_objects(name):
    """The hand's start pose touches nothing (a start overlap shoves the objects)."""
    env = _env(name)
    sim = env.sim
    for seed in (0, 5, 11, 117, 125):
        env.reset(seed)
        for i in range(sim.data.ncon):
            c = sim.data.contact[i]
            bodies = {int(sim.model.geom_bodyid[c.geom1]), int(sim.model.geom_bodyid[c.geom2])}
            assert not (bodies & sim.hand_bodies), f"{name} seed {seed}: the hand touches {[sim.model.body(b).name for b in bodies]} at the start"


@pytest.mark.parametrize("name", sorted(FAST_SEEDS))
def test_expert_fast_seeds(name):
    task = make_task(name)
    env = TaskEnv(task, image=False, taxels=False)
    results = [run_episode(task, s, env=env) for s in FAST_SEEDS[name]]
    causes = {r.seed: r.cause for r in results}
    assert all(r.success for r in results), f"{name} expert failures by seed: {causes}"
    assert all(r.steps <= task.step_limit for r in results)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(FAST_SEEDS))
def test_expert_full_seed_set(name):
    task = make_task(name)
    env = TaskEnv(task, image=False, taxels=False)
    results = [run_episode(task, s, env=env) for s in FULL_SEEDS]
    rate = np.mean([r.success for r in results])
    causes: dict[str, int] = {}
    for r in results:
        causes[r.cause] = causes.get(r.cause, 0) + 1
    print(f"{name}: success {rate:.2f} on {len(FULL_SEEDS)} seeds, causes {causes}")
    assert rate >= RATE, f"{name} expert success {rate:.2f} < {RATE}: causes {causes}"


def test_sim_demos_writes_readable_episodes(tmp_path):
    from tacdex.io import read_episode

    out = tmp_path / "demos"
    cmd = [sys.executable, "-m", "tacdex.cli", "sim", "demos", "--task", "reorient", "--episodes", "1", "--out", str(out), "--no-progress"]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    summary = json.loads(run.stdout.strip().splitlines()[-1])
    assert summary["episodes"] == 1
    rows = json.loads((out / "demos.json").read_text())["episodes"]
    ep = read_episode(out / "episode_0000.mcap")
    n = rows[0]["steps"]
    assert len(ep.timestamps) == n
    assert ep.actions.shape == (n, 23) and np.isfinite(ep.actions).all()
    assert ep.joints.shape == (n, 16)
    assert np.allclose(np.linalg.norm(ep.actions[:, 3:7], axis=1), 1.0, atol=1e-6)
    assert "diagonal" in ep.images and all(im is not None for im in ep.images["diagonal"])
    assert np.abs(ep.forces).max() > 0  # the grasp shows up on the pads
    meta = ep.metadata["episode"]
    assert meta["task"] == "reorient" and meta["success"] == str(rows[0]["success"]).lower()
    assert set(json.loads(meta["init"])) == {"bottle_xy", "yaw", "target_yaw"}


def test_observation_and_action_format():
    env = TaskEnv(make_task("open_box"), image=True, taxels=True)
    obs = env.reset(3)
    assert obs["image"].shape == (96, 96, 3) and obs["image"].dtype == np.uint8
    assert obs["tactile"].shape == (120, 3) and obs["tactile"].dtype == np.int16
    assert obs["proprio"].shape == (23,) and obs["joints"].shape == (16,)
    assert np.allclose(obs["proprio"][7:], obs["joints"])
    a = env.current_action()
    assert a.shape == (23,)
    obs2, done = env.step(a)
    assert not done and env.t == 1
    with pytest.raises(ValueError, match="23"):
        env.step(np.zeros(16))
    po = policy_obs(obs2, env)  # the keys Policy.act reads
    assert set(po) == {"joints", "raw_force", "arm_pose", "privileged", "image"}
    assert np.array_equal(po["arm_pose"], obs2["proprio"][:7]) and po["raw_force"] is obs2["tactile"]
    env.sim.close()


def test_experts_cli_reports_causes(tmp_path):
    out = tmp_path / "experts.json"
    cmd = [sys.executable, "-m", "tacdex.cli", "sim", "experts", "--task", "assembly", "--seeds", "0,1", "--out", str(out), "--no-progress"]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    res = json.loads(out.read_text())["results"][0]
    assert res["episodes"] == 2 and sum(res["causes"].values()) == 2


def test_demo_episode_fits_the_policy_buffer(tmp_path):
    """A demo, read back and its PNGs decoded, maps onto tacdex.policy's replay buffer keys."""
    pytest.importorskip("PIL")
    from tacdex.data.logs import episode_from_log
    from tacdex.io import read_episode
    from tacdex.sim.tasks.demos import generate

    rows = generate("assembly", 1, tmp_path, seed=0, progress=False)
    ep = read_episode(tmp_path / rows[0]["file"])
    images = np.stack([ep.image("diagonal", i) for i in range(len(ep))])
    e = episode_from_log({"joints": ep.joints, "forces": ep.forces, "force_valid": ep.force_valid, "actions": ep.actions, "images": images})
    n = rows[0]["steps"]
    assert e["image"].shape == (n, 96, 96, 3) and e["action"].shape == (n, 23) and e["arm_pose"].shape == (n, 7)
    # the arm pose the buffer derives is the previous step's commanded wrist pose
    assert np.allclose(e["arm_pose"][1:], e["action"][:-1, :7], atol=1e-6)


def test_unseen_object_variants_change_the_model():
    from tacdex.sim.tasks import flip, open_box

    env = TaskEnv(open_box.OpenBox(**open_box.UNSEEN["stiff_hinge"]), image=False, taxels=False)
    m = env.sim.model
    assert m.jnt_stiffness[m.joint("lid_hinge").id] == pytest.approx(0.002)
    assert m.dof_damping[m.jnt_dofadr[m.joint("lid_hinge").id]] == pytest.approx(0.01)
    env = TaskEnv(flip.Flip(**flip.UNSEEN["heavy_cap"]), image=False, taxels=False)
    assert env.sim.model.body("cap").mass[0] == pytest.approx(0.12)
    with pytest.raises(ValueError, match="unknown flip parameters"):
        flip.Flip(colour="red")
    r = run_episode(env.task, 100, env=env)
    assert r.cause in {"success", "not_flipped", "on_edge", "off_table", "still_held", "held_flipped"}


def test_action_noise_is_a_slow_drift_of_the_stated_size():
    from tacdex.sim.tasks.base import CONTROL_HZ, ActionNoise

    gen = ActionNoise(wrist_m=0.01, tau_s=1.0).offsets(seed=3)
    x = np.array([next(gen) for _ in range(20000)])
    assert np.allclose(x.std(axis=0), 0.01, rtol=0.1)
    lag1 = np.mean([np.corrcoef(x[:-1, i], x[1:, i])[0, 1] for i in range(3)])
    assert abs(lag1 - np.exp(-1.0 / CONTROL_HZ)) < 0.02
    with pytest.raises(ValueError, match="tau_s"):
        ActionNoise(wrist_m=0.01, tau_s=0.0)


def test_action_noise_can_stop_and_fade_out():
    from tacdex.sim.tasks.base import CONTROL_HZ, ActionNoise

    full, cut = ActionNoise(0.03).offsets(seed=5), ActionNoise(0.03, until_s=4.0, fade_s=0.5).offsets(seed=5)
    a = np.array([next(full) for _ in range(90)])
    b = np.array([next(cut) for _ in range(90)])
    stop = int(4.0 * CONTROL_HZ)
    np.testing.assert_allclose(b[:stop], a[:stop])  # the same drift until the stop
    np.testing.assert_allclose(b[stop + 9], a[stop + 9] * np.exp(-10 / (0.5 * CONTROL_HZ)))  # then it fades
    assert np.abs(b[stop + 30:]).max() < 0.03 * 0.01
    with pytest.raises(ValueError, match="until_s"):
        ActionNoise(0.01, until_s=-1.0)


def test_action_noise_window_starts_from_zero_and_scales_each_axis():
    from tacdex.sim.tasks.base import CONTROL_HZ, ActionNoise

    n = ActionNoise(0.05, tau_s=1.0, from_s=2.0, until_s=4.0, fade_s=0.5, axes=(0.0, 1.0, 0.5))
    runs = np.stack([np.array([next(it) for _ in range(80)]) for it in (n.offsets(seed=s) for s in range(200))])
    start, stop = int(2.0 * CONTROL_HZ), int(4.0 * CONTROL_HZ)
    assert np.all(runs[:, :start] == 0)  # nothing before the window
    assert np.all(runs[:, :, 0] == 0)  # x scaled to zero
    assert runs[:, start, 1].std() < 0.5 * 0.05  # it grows from zero: one step's innovation, not the full std
    late_y = runs[:, stop - 1, 1]
    assert 0.03 < late_y.std() < 0.06  # near the stationary std after 2 time constants
    np.testing.assert_allclose(runs[:, stop - 1, 2].std() / late_y.std(), 0.5, rtol=0.25)
    assert np.abs(runs[:, stop + 30:]).max() < 0.05 * 0.1  # faded out after the window (e^-6 of it)
    with pytest.raises(ValueError, match="from_s"):
        ActionNoise(0.01, from_s=3.0, until_s=2.0)
    with pytest.raises(ValueError, match="axis"):
        ActionNoise(0.01, axes=(1.0, 1.0))


def test_noisy_demonstrations_record_the_clean_action():
    # DART: the wrist goes where the noisy command sends it, the record keeps the expert's
    # command, so the logged pose and the logged action differ by about the noise
    from tacdex.sim.tasks.base import ActionNoise

    task = make_task("sort")
    env = TaskEnv(task, image=False, taxels=True)
    clean = run_episode(task, 0, env=env, record=True)
    noisy = run_episode(task, 0, env=env, record=True, noise=ActionNoise(wrist_m=0.01))
    # the pose measured at step k+1 is where the command of step k took the wrist
    gap = lambda res: np.array([b.arm_pose[:3] - a.action[:3] for a, b in zip(res.records, res.records[1:])])  # noqa: E731
    assert np.abs(gap(clean)).max() < 0.002
    assert 0.004 < gap(noisy).std() < 0.02
    # the expert's plan (its first 10 commands, before anything depends on touch) is the same
    first = lambda res: np.array([r.action for r in res.records[:10]])  # noqa: E731
    assert np.allclose(first(clean), first(noisy))


def test_a_task_frames_its_own_view():
    """A task's camera fields override the scene's default view, whatever config the caller
    passes, and leave the rest of that config alone."""
    from tacdex.sim.model import SimConfig

    task = make_task("reorient")
    assert task.camera, "reorient frames its area closer than the default view"
    env = TaskEnv(task, SimConfig(width=64, height=48), image=True, taxels=False)
    cfg = env.sim.config
    assert tuple(cfg.camera_pos) == tuple(task.camera["camera_pos"]) and (cfg.width, cfg.height) == (64, 48)
    assert env.reset(0)["image"].shape == (48, 64, 3)
    env.sim.close()
    assert tuple(TaskEnv(make_task("open_box"), image=False, taxels=False).sim.config.camera_pos) == SimConfig().camera_pos
