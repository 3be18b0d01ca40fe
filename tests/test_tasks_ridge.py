"""The `ridge` task (sort by the direction of a ridge only the thumb feels): the hidden variable
drawn apart from the mass, the image blind to it, the one solid ridge, the pattern measure,
and the expert deciding by the thumb pad's pattern."""
from __future__ import annotations

import numpy as np
import pytest

from tacdex.sim.tasks import TASKS, TaskEnv, make_task, run_episode
from tacdex.sim.tasks.ridge import DIRECTIONS, Ridge, line_ratio, stud_offsets
from tacdex.sim.tasks.sort import zone_center

FAST_SEEDS = list(range(20))
FULL_SEEDS = list(range(200))
RATE = 0.9


def _env(image=False, task=None):
    return TaskEnv(task or Ridge(), image=image, taxels=False)


def test_ridge_is_registered():
    assert TASKS["ridge"] is Ridge
    for variant in Ridge.unseen:
        make_task("ridge", variant)
    with pytest.raises(ValueError, match="unknown ridge parameters"):
        Ridge(heavy_g=(1, 2))


def test_ridge_mass_is_drawn_apart_from_the_ridge():
    t = Ridge()
    inits = [t.sample(np.random.default_rng(s)) for s in range(4000)]
    horizontal = np.array([i["ridge"] == "horizontal" for i in inits])
    mass = np.array([i["mass"] for i in inits])
    assert 0.45 < horizontal.mean() < 0.55
    lo, hi = (g / 1000 for g in t.params["mass_g"])
    assert mass.min() >= lo and mass.max() <= hi
    # the same mass distribution for both directions: means and quartiles within 3 g, no correlation
    for q in (25, 50, 75):
        assert abs(np.percentile(mass[horizontal], q) - np.percentile(mass[~horizontal], q)) < 0.003
    assert abs(np.corrcoef(mass, horizontal)[0, 1]) < 0.05


def test_ridge_only_the_drawn_ridge_is_solid():
    env = _env()
    m = env.sim.model
    for seed in (0, 1):  # vertical, horizontal
        env.reset(seed)
        for direction in DIRECTIONS:
            on = direction == env.init["ridge"]
            for k in range(len(stud_offsets(direction))):
                g = m.geom(f"ridge_{direction}_{k}").id
                assert bool(m.geom_contype[g]) == on and bool(m.geom_conaffinity[g]) == on
    assert {env.task.sample(np.random.default_rng(s))["ridge"] for s in (0, 1)} == set(DIRECTIONS)


def test_ridge_the_camera_does_not_see_the_ridge_at_reset():
    env = _env(image=True)
    base = Ridge().sample(np.random.default_rng(0))
    images = []
    for direction in DIRECTIONS:
        env.task.sample = lambda rng, d=direction: dict(base, ridge=d)
        images.append(env.reset(0)["image"].astype(int))
    env.sim.close()
    assert np.array_equal(images[0], images[1]), f"{(images[0] != images[1]).mean():.4f} of the pixels differ"


def test_ridges_share_centre_and_length():
    h, v = stud_offsets("horizontal"), stud_offsets("vertical")
    assert np.allclose(h.mean(0), v.mean(0))  # the same pressure centre: no net-torque cue
    assert np.isclose(np.ptp(h[:, 1]), np.ptp(v[:, 2])) and np.ptp(h[:, 2]) == 0 and np.ptp(v[:, 1]) == 0


def test_line_ratio_reads_the_pattern_direction():
    ys, zs = np.meshgrid([-0.0045, 0.0, 0.0045], [0.0075, 0.0035, -0.0005, -0.0045])
    xyz = np.stack([np.zeros(ys.size), ys.ravel(), zs.ravel()], axis=1)
    row = np.where(np.isclose(xyz[:, 2], 0.0035), 20.0, 1.0)  # one row pressed: a horizontal line
    col = np.where(np.isclose(xyz[:, 1], 0.0), 20.0, 1.0)
    assert line_ratio(row, xyz) < -1.0 and line_ratio(col, xyz) > 1.0
    assert np.isnan(line_ratio(np.zeros(len(xyz)), xyz))


def test_ridge_success_by_direction():
    env = _env()
    env.reset(1)
    t, init = env.task, env.init
    assert init["ridge"] == "horizontal" and t.plus_y(init)
    assert t.privileged(env.sim, init)[0] == 1.0
    env.task.set_free(env.sim, "block_free", [*zone_center(True), 0.036], [1, 0, 0, 0])
    env.sim.step(20)
    assert t.success(env.sim, init)
    env.task.set_free(env.sim, "block_free", [*zone_center(False), 0.036], [1, 0, 0, 0])
    env.sim.step(20)
    assert not t.success(env.sim, init) and t.failure(env.sim, init) == "wrong_zone"


def _run(seeds):
    task = Ridge()
    env = _env(task=task)
    out = []
    for s in seeds:
        r = run_episode(task, s, env=env)
        out.append((r, task.decision["plus_y"] == task.plus_y(r.init)))
    return out


def test_ridge_expert_fast_seeds():
    runs = _run(FAST_SEEDS)
    assert np.mean([r.success for r, _ in runs]) >= RATE, {r.seed: r.cause for r, _ in runs}
    assert np.mean([right for _, right in runs]) >= RATE
    assert {r.init["ridge"] for r, _ in runs} == set(DIRECTIONS)


def test_ridge_expert_decides_by_the_pad_not_by_the_label():
    """Relabel the episode after the ridge is built: the expert still goes where the ridge it
    feels says, so the episode fails as `wrong_zone`."""
    task = Ridge()
    env = _env(task=task)
    env.reset(1)  # a horizontal ridge, felt right by the expert
    place = task.place
    task.place = lambda sim, init: place(sim, dict(init, ridge="horizontal"))
    task.sample = lambda rng: dict(Ridge().sample(np.random.default_rng(1)), ridge="vertical")
    r = run_episode(task, 1, env=env)
    assert task.decision["plus_y"] is True and r.cause == "wrong_zone"


@pytest.mark.slow
def test_ridge_expert_full_seed_set():
    runs = _run(FULL_SEEDS)
    rate = np.mean([r.success for r, _ in runs])
    assert rate >= RATE, f"ridge expert {rate:.3f} on {len(FULL_SEEDS)} seeds: {[(r.seed, r.cause) for r, _ in runs if not r.success]}"
