"""The `flip` task's oval cap: the start drawn in its area, the yaw seen by the camera and
given to the privileged policy, the expert turning its scoop to the cap, and a blind replay
of one demonstration failing where the cap lies otherwise."""
from __future__ import annotations

import numpy as np
import pytest

from tacdex.sim.tasks import TaskEnv, run_episode
from tacdex.sim.tasks.base import wrap
from tacdex.sim.tasks.flip import GRASP_YAW, POS, START_JITTER, Flip, scoop_yaw

FULL_SEEDS = range(200)  # the tuning set (docs/tasks_sim.md)
FAST_SEEDS = FULL_SEEDS[:20]
RATE = 0.9


def _env(task=None, image=False):
    return TaskEnv(task or Flip(), image=image, taxels=False)


def test_flip_start_is_drawn_in_its_area():
    inits = [Flip().sample(np.random.default_rng(s)) for s in range(400)]
    xy = np.array([i["cap_xy"] for i in inits]) - POS
    yaw = np.array([i["yaw"] for i in inits])
    assert np.abs(xy).max() <= START_JITTER and np.abs(xy).max() > 0.9 * START_JITTER
    assert np.allclose(xy.std(axis=0), 2 * START_JITTER / np.sqrt(12), rtol=0.15)  # uniform over the square
    assert yaw.min() >= -np.pi and yaw.max() < np.pi and np.allclose(yaw.std(), 2 * np.pi / np.sqrt(12), rtol=0.15)
    env = _env()
    for seed in (0, 1):  # placed where drawn, and still there after the settling steps
        env.reset(seed)
        p, q = env.sim.body_pose("cap")
        assert np.allclose(p[:2], env.init["cap_xy"], atol=1e-3)
        priv = dict(zip(env.task.privileged_names, env.task.privileged(env.sim, env.init)))
        assert np.isclose(priv["cap_cos_2yaw"], np.cos(2 * env.init["yaw"]), atol=1e-3)
        assert np.isclose(priv["cap_sin_2yaw"], np.sin(2 * env.init["yaw"]), atol=1e-3)
        assert priv["cap_up_z"] > 0.999


def test_flip_scoop_turns_with_the_cap_and_its_symmetry():
    for yaw in np.linspace(-np.pi, np.pi, 13):
        h = scoop_yaw(yaw)
        assert -np.pi / 2 <= h < np.pi / 2  # the nearer of the two equivalent hand yaws
        assert np.isclose(h, scoop_yaw(yaw + np.pi))
        assert np.isclose(abs(wrap(2 * (yaw - h - GRASP_YAW))), 0.0, atol=1e-9)  # GRASP_YAW off the long axis, mod 180 deg


def test_flip_the_camera_sees_the_yaw():
    env = _env(image=True)
    base = Flip().sample(np.random.default_rng(0))
    images = []
    for yaw in (0.0, np.pi / 2):
        env.task.sample = lambda rng, yaw=yaw: dict(base, yaw=yaw)
        images.append(env.reset(0)["image"].astype(int))
    env.sim.close()
    changed = (np.abs(images[0] - images[1]).max(axis=2) > 30).mean()
    assert changed > 0.005, f"only {changed:.4f} of the pixels show the cap's turn"


def _expert(seeds):
    task = Flip()
    env = _env(task)
    return [run_episode(task, s, env=env) for s in seeds]


def test_flip_expert_fast_seeds():
    runs = _expert(FAST_SEEDS)
    assert np.mean([r.success for r in runs]) >= RATE, {r.seed: r.cause for r in runs}
    assert all(r.steps <= Flip.step_limit for r in runs)


@pytest.mark.slow
def test_flip_expert_full_seed_set():
    runs = _expert(FULL_SEEDS)
    rate = np.mean([r.success for r in runs])
    assert rate >= RATE, f"flip expert {rate:.3f} on {len(FULL_SEEDS)} seeds: {[(r.seed, r.cause) for r in runs if not r.success]}"


def _replay(env, actions, init) -> bool:
    """Play a recorded action sequence open loop on the start `init`; whether the cap ends flipped."""
    env.task.sample = lambda rng: init
    env.reset(0)
    for a in actions + [actions[-1]] * 10:  # then 1 s for the cap to settle
        env.step(a)
    return env.success()


def test_flip_blind_replay_fails_where_the_cap_lies_otherwise():
    """Seed 0's demonstration, replayed blind: at its own start it flips the cap, on the same
    spot turned by 30-120 deg and on the bench's held-out starts it mostly does not. (Turned
    by 150 deg, the same as -30, the cap lies inside the scoop's window and flips.)"""
    task = Flip()
    env = _env(task)
    demo = run_episode(task, 0, env=env, record=True)
    assert demo.success
    actions = [r.action for r in demo.records]
    draw = Flip().sample
    assert _replay(env, actions, demo.init)  # the replay itself is faithful
    turned = [_replay(env, actions, dict(demo.init, yaw=demo.init["yaw"] + np.deg2rad(d))) for d in (30, 60, 90, 120)]
    assert sum(turned) <= 1, turned
    held_out = [_replay(env, actions, draw(np.random.default_rng(s))) for s in range(100000, 100020)]
    assert np.mean(held_out) <= 0.3, held_out
