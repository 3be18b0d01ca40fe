"""The `reorient` task's squat bottle: the start and the target drawn in range, the bottle's
yaw seen by the camera, the expert clean and under DART drift all episode long, and a blind
replay of one demonstration failing on other starts. (The target arrow's test is in
tests/test_tasks_core.py: `test_reorient_shows_its_target_to_the_camera`.)"""
from __future__ import annotations

import numpy as np
import pytest

from tacdex.sim.tasks import TaskEnv, run_episode
from tacdex.sim.tasks.base import ActionNoise, wrap
from tacdex.sim.tasks.evaluate import evaluate
from tacdex.sim.tasks.reorient import AREA, Reorient

FULL_SEEDS = range(200)  # docs/tasks_sim.md: 200/200
FAST_SEEDS = FULL_SEEDS[:20]
DRIFT_SEEDS = range(10)  # 10/10 under 1 cm all episode (48/50 on seeds 0-49)
RATE = 0.9


def _env(task=None, image=False):
    return TaskEnv(task or Reorient(), image=image, taxels=False)


def test_reorient_start_and_target_are_drawn_in_range():
    inits = [Reorient().sample(np.random.default_rng(s)) for s in range(400)]
    xy = np.array([i["bottle_xy"] for i in inits])
    half = 0.5 * np.asarray(AREA)
    assert np.all(np.abs(xy) <= half) and np.all(np.abs(xy).max(axis=0) > 0.95 * half)  # the whole 18 x 12 cm area
    yaw = np.array([i["yaw"] for i in inits])
    assert yaw.min() >= -np.pi and yaw.max() < np.pi and np.isclose(yaw.std(), 2 * np.pi / np.sqrt(12), rtol=0.15)
    delta = np.rad2deg([wrap(i["target_yaw"] - i["yaw"]) for i in inits])
    assert np.all((np.abs(delta) >= 30 - 1e-6) & (np.abs(delta) <= 90 + 1e-6))
    assert 0.4 < np.mean(delta > 0) < 0.6  # either way
    env = _env()
    for seed in (0, 1):  # placed where drawn, standing, still there after the settling steps
        env.reset(seed)
        p, _ = env.sim.body_pose("bottle")
        assert np.allclose(p[:2], env.init["bottle_xy"], atol=1e-3)
        assert env.task.standing(env.sim) and env.task.tilt(env.sim) < 1
        assert np.isclose(env.task.yaw_error(env.sim, env.init), abs(np.rad2deg(wrap(env.init["target_yaw"] - env.init["yaw"]))), atol=0.5)


def _image_at(env, init) -> np.ndarray:
    env.task.sample = lambda rng: init
    return env.reset(0)["image"].astype(int)


def test_reorient_the_camera_sees_the_bottle_yaw():
    """The label and the lid's stripe show the yaw: turned by 90 or 180 deg, the start renders otherwise."""
    env = _env(image=True)
    base = Reorient().sample(np.random.default_rng(0))
    images = [_image_at(env, dict(base, yaw=yaw)) for yaw in (0.0, np.pi / 2, np.pi)]
    env.sim.close()
    for i, j in ((0, 1), (1, 2), (0, 2)):
        changed = (np.abs(images[i] - images[j]).max(axis=2) > 30).mean()
        assert changed > 0.001, f"only {changed:.4f} of the pixels show the bottle's turn ({i}, {j})"


def test_reorient_expert_fast_seeds():
    r = evaluate("reorient", FAST_SEEDS)
    assert r["success_rate"] >= RATE and r["max_steps"] <= Reorient.step_limit, r["failed"]


@pytest.mark.slow
def test_reorient_expert_full_seed_set():
    r = evaluate("reorient", FULL_SEEDS)
    assert r["success_rate"] >= RATE, r["failed"]


def test_reorient_expert_under_drift_all_episode():
    """The stand-in for a cloned policy's errors: 1 cm of DART drift on the wrist from the first
    step to the last. It is also the drift the demonstrations carry (`Reorient.demo_noise`)."""
    noise = ActionNoise(0.01, 1.0)
    assert Reorient.demo_noise == noise
    task = Reorient()
    env = _env(task)
    runs = [run_episode(task, s, env=env, noise=noise) for s in DRIFT_SEEDS]
    assert np.mean([r.success for r in runs]) >= RATE, {r.seed: (r.cause, r.final) for r in runs}


def test_reorient_blind_replay_fails_on_other_starts():
    """Seed 0's demonstration played back blind (a policy that ignores what it observes): on
    its own start it succeeds, on the bench's held-out starts it mostly does not (1 of 50 on
    100000-100049)."""
    task = Reorient()
    env = _env(task)
    demo = run_episode(task, 0, env=env, record=True)
    assert demo.success

    def blind(seed):
        actions = iter([r.action for r in demo.records])
        last = demo.records[-1].action
        return run_episode(task, seed, env=env, policy=lambda obs: next(actions, last)).success

    assert blind(0)  # the playback itself is faithful
    held_out = [blind(s) for s in range(100000, 100020)]
    assert np.mean(held_out) <= 0.2, held_out
