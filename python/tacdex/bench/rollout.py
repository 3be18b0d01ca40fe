"""Trained policies rolled out in the simulated tasks, on held-out seeds.

An episode runs until the task's step limit, or ends early once the success rule has held
for `success_hold_steps` consecutive control steps (a lid that stays open, a cap that stays
flipped): transient successes do not count, and finished episodes do not waste time.
`EvalJob`s are plain records so that they can run in worker processes (`run_jobs`).
"""
from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field
from typing import Optional

import numpy as np

from ..runstate import atomic_write_json


@dataclass
class EvalJob:
    task: str
    label: str  # the row of the table: a method, or "ours+spatial" for an evaluation-time ablation
    policy: str  # what Policy.load reads: a run directory, or its policy directory
    seeds: list
    out: str  # result JSON
    ablation: Optional[str] = None
    variant: Optional[str] = None  # an unseen-object variant of the task (generalisation)
    step_limit: Optional[int] = None
    success_hold_steps: int = 10
    gif: Optional[str] = None  # write the first episode as a GIF here
    threads: int = 1
    train_seed: Optional[int] = None  # the policy's training seed (None: not a trained policy)


@dataclass
class EpisodeOutcome:
    seed: int
    success: bool
    cause: str
    steps: int
    seconds: float
    final: dict = field(default_factory=dict)
    ranges: dict = field(default_factory=dict)  # Policy.range_report(): normalised inputs outside the training range


#: `EvalJob.policy` of the blind-replay row: the prefix, then the demonstrations' replay buffer.
REPLAY_PREFIX = "replay:"


class ReplayPolicy:
    """The first demonstration's actions replayed open loop, whatever is observed (then its
    last action held). What it scores is what a task gives away without perception."""

    def __init__(self, buffer_path: str):
        from tacdex.data.replay_buffer import ReplayBuffer

        buf = ReplayBuffer.open(buffer_path)
        self.actions = np.asarray(buf["action"][buf.episode_slice(0)], dtype=np.float64)
        self.t = 0
        self.use_image = False

    def reset(self, seed: Optional[int] = None) -> None:
        self.t = 0

    def act(self, obs: dict) -> np.ndarray:
        a = self.actions[min(self.t, len(self.actions) - 1)]
        self.t += 1
        return a

    def range_report(self) -> dict:  # it reads no observation
        return {}


def load_policy(job: "EvalJob"):
    if job.policy.startswith(REPLAY_PREFIX):
        return ReplayPolicy(job.policy[len(REPLAY_PREFIX):])
    from tacdex.policy import Policy  # here: a worker imports torch on first use

    from .ablations import AblatedPolicy

    policy = Policy.load(job.policy)
    return policy if job.ablation is None else AblatedPolicy(policy, job.ablation)


def make_env(task_name: str, variant: Optional[str], step_limit: Optional[int]):
    from tacdex.sim.tasks import TaskEnv, make_task

    task = make_task(task_name, variant)
    if step_limit is not None:
        task.step_limit = int(step_limit)
    return TaskEnv(task, image=True, taxels=True)


def rollout(env, policy, seed: int, hold: int, frames: Optional[list] = None, trace=None) -> EpisodeOutcome:
    """One episode. `frames`, if given, receives each step's `GifFrame` (camera and touch);
    `trace(env, obs, action)` sees every observation with the action taken on it
    (`tacdex.bench.trace` writes them as a log for `tacdex view`)."""
    from ..sim.tasks import policy_obs  # here: the simulator loads on first use
    from .rollout_gif import GifFrame  # here: `python -m tacdex.bench.rollout_gif` imports this module's package first

    t0 = time.perf_counter()
    # the camera is rendered only for a policy that reads it, a GIF or a trace (rendering is
    # most of an episode's cost on a CPU)
    env.image = policy.use_image or frames is not None or trace is not None
    obs = env.reset(seed)
    policy.reset(seed)
    if frames is not None:
        frames.append(GifFrame(obs["image"], obs["tactile"]))
    held = 0
    for _ in range(env.task.step_limit):
        action = policy.act(policy_obs(obs, env))
        if trace is not None:
            trace(env, obs, action)
        obs, done = env.step(action)
        if frames is not None:
            frames.append(GifFrame(obs["image"], obs["tactile"]))
        held = held + 1 if env.success() else 0
        if done or held >= hold:
            break
    ok = env.success()
    cause = "success" if ok else env.task.failure(env.sim, env.init)
    ranges = policy.range_report()
    return EpisodeOutcome(int(seed), bool(ok), cause, int(env.t), round(time.perf_counter() - t0, 2), env.task.describe(env.sim, env.init),
                          ranges)


def run_job(job: EvalJob) -> dict:
    """Roll out one policy on the job's seeds; writes and returns the result record."""
    import warnings

    import torch

    torch.set_num_threads(job.threads)
    # each episode's range report goes into the result record; the warning would repeat it
    warnings.filterwarnings("ignore", message="normalised .* far outside the training range", category=RuntimeWarning)
    env = make_env(job.task, job.variant, job.step_limit)
    policy = load_policy(job)
    episodes = []
    t0 = time.perf_counter()
    try:
        for i, seed in enumerate(job.seeds):
            frames = [] if (job.gif and i == 0) else None
            episodes.append(rollout(env, policy, seed, job.success_hold_steps, frames))
            if frames:
                from .rollout_gif import write_rollout_gif

                write_rollout_gif(frames, job.gif)
    finally:
        env.sim.close()
    result = {"job": asdict(job), "episodes": [asdict(e) for e in episodes], "successes": sum(e.success for e in episodes),
              "n": len(episodes), "seconds": round(time.perf_counter() - t0, 1)}
    causes: dict[str, int] = {}
    for e in episodes:
        causes[e.cause] = causes.get(e.cause, 0) + 1
    result["causes"] = causes
    atomic_write_json(result, job.out)
    return result


def pooled(results: list[dict]) -> dict:
    """Result records (`run_job`'s) of one row summed: successes, n and the failure causes."""
    total: dict = {"successes": 0, "n": 0, "causes": {}}
    for r in results:
        total["successes"] += r["successes"]
        total["n"] += r["n"]
        for c, k in r["causes"].items():
            total["causes"][c] = total["causes"].get(c, 0) + k
    return total


def run_job_in_worker(job: EvalJob) -> dict:
    """`run_job` in a worker process: MuJoCo renders offscreen (EGL) unless told otherwise."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    return run_job(job)


def run_jobs(jobs: list[EvalJob], workers: int, progress: bool = True) -> list[dict]:
    """Run the jobs in `workers` processes (spawned: MuJoCo's GL contexts and torch's thread
    pools do not survive fork), longest first; results in the jobs' order."""
    from .schedule import Job, run_graph

    if not jobs:
        return []
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=sum(len(j.seeds) for j in jobs), desc="evaluate", unit="ep", dynamic_ncols=True)

    def on_done(r) -> None:
        if bar is not None:
            job = jobs[int(r.name)]
            bar.update(len(job.seeds))
            bar.set_postfix_str(f"{job.task}/{job.label} {r.value['successes']}/{r.value['n']}")

    graph = [Job(str(i), run_job_in_worker if workers > 1 else run_job, (job,), cost=len(job.seeds)) for i, job in enumerate(jobs)]
    try:
        done = run_graph(graph, workers, on_done=on_done, log=lambda line: None)
    finally:
        if bar is not None:
            bar.close()
    return [done[str(i)].value for i in range(len(jobs))]
