"""Run a bench's stages as a dependency graph on worker processes.

On a small machine the stages of a bench are many single-threaded jobs (a policy training at
batch 32 barely uses a second thread), so two one-thread jobs at once get about twice the
work of one two-thread job. The graph is what makes that safe: a training waits for its
demonstrations and its pretraining, an evaluation for its policy, and while the long sort
demonstrations are being made the other task's policies already train.

Ready jobs start longest path first (a job's own cost plus the most expensive chain of jobs
waiting on it), so that the critical path is never left waiting behind cheap work. Workers
are spawned processes (MuJoCo's GL contexts and torch's thread pools do not survive fork);
with one worker the jobs run in this process, in the same order.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable, Optional


@dataclass
class Job:
    name: str  # unique, shown in progress lines ("train sort/ours")
    fn: Callable[..., Any]  # picklable (a module-level function or a bound method of a picklable object)
    args: tuple = ()
    deps: tuple = ()  # names of the jobs that must finish first
    cost: float = 1.0  # estimated seconds: orders the ready jobs, and the progress line's estimate


@dataclass
class JobResult:
    name: str
    value: Any
    seconds: float
    started: float = field(default=0.0)  # seconds since the graph started


class JobFailed(RuntimeError):
    """A job raised: the jobs that depend on it never ran; the others that were running finished."""


def critical_path(jobs: list[Job]) -> dict[str, float]:
    """Each job's cost plus the costliest chain of jobs that wait on it."""
    by_name = {j.name: j for j in jobs}
    waiting: dict[str, list[str]] = {j.name: [] for j in jobs}
    for j in jobs:
        for d in j.deps:
            if d not in by_name:
                raise ValueError(f"job {j.name!r} depends on {d!r}, which is not in the graph")
            waiting[d].append(j.name)
    memo: dict[str, float] = {}

    def path(name: str, seen: tuple = ()) -> float:
        if name in seen:
            raise ValueError(f"the job graph has a cycle through {name!r}")
        if name not in memo:
            memo[name] = by_name[name].cost + max((path(w, seen + (name,)) for w in waiting[name]), default=0.0)
        return memo[name]

    return {j.name: path(j.name) for j in jobs}


def _call(fn: Callable[..., Any], args: tuple) -> tuple[Any, float]:
    t0 = time.perf_counter()
    value = fn(*args)
    return value, time.perf_counter() - t0


def run_graph(jobs: list[Job], workers: int, on_done: Optional[Callable[[JobResult], None]] = None,
              log: Callable[[str], None] = print, poll_s: float = 0.2, heartbeat_s: float = 60.0) -> dict[str, JobResult]:
    """Run every job after its dependencies, `workers` at a time; `on_done` is called in this
    process as each one finishes (where a caller records times and markers without races).
    Raises `JobFailed` naming the first job that raised, after the running ones finish."""
    if len({j.name for j in jobs}) != len(jobs):
        raise ValueError("job names must be unique")
    priority = critical_path(jobs)
    pending = {j.name: j for j in jobs}
    done: dict[str, JobResult] = {}
    total_cost = sum(j.cost for j in jobs) or 1.0
    t_start = time.perf_counter()

    def ready() -> list[Job]:
        r = [j for j in pending.values() if all(d in done for d in j.deps)]
        return sorted(r, key=lambda j: -priority[j.name])

    def finished(job: Job, value: Any, seconds: float, started: float) -> None:
        res = JobResult(job.name, value, seconds, started)
        done[job.name] = res
        if on_done is not None:
            on_done(res)
        left = sum(j.cost for j in pending.values()) + sum(j.cost for j in running_jobs())
        elapsed = time.perf_counter() - t_start
        log(f"[bench] {job.name}: {seconds:.0f} s ({len(done)}/{len(jobs)} jobs, {elapsed / 60:.1f} min, "
            f"about {100 * (1 - left / total_cost):.0f} % of the estimated work done)")

    running: dict[Any, tuple[Job, float]] = {}

    def running_jobs() -> list[Job]:
        return [j for j, _ in running.values()]

    if workers <= 1:
        while pending:
            nxt = ready()
            if not nxt:
                raise ValueError(f"jobs {sorted(pending)} wait on jobs that never finish")
            job = pending.pop(nxt[0].name)
            log(f"[bench] {job.name} ...")
            started = time.perf_counter() - t_start
            try:
                value, seconds = _call(job.fn, job.args)
            except Exception as e:
                raise JobFailed(f"bench job {job.name!r} failed: {type(e).__name__}: {e}") from e
            finished(job, value, seconds, started)
        return done

    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    failure: Optional[tuple[str, BaseException]] = None
    last_beat = time.perf_counter()
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
        while pending or running:
            while failure is None and len(running) < workers:
                nxt = ready()
                if not nxt:
                    break
                job = pending.pop(nxt[0].name)
                log(f"[bench] {job.name} ...")
                running[pool.submit(_call, job.fn, job.args)] = (job, time.perf_counter() - t_start)
            if not running:
                if pending and failure is None:
                    raise ValueError(f"jobs {sorted(pending)} wait on jobs that never finish")
                break
            finished_futures, _ = wait(list(running), timeout=poll_s, return_when=FIRST_COMPLETED)
            now = time.perf_counter()
            if now - last_beat >= heartbeat_s:
                last_beat = now
                log(f"[bench] running: " + ", ".join(f"{j.name} ({(now - t_start - s) / 60:.1f} min)" for j, s in running.values())
                    + f"; {len(done)}/{len(jobs)} jobs done, {(now - t_start) / 60:.1f} min")
            for fut in finished_futures:
                job, started = running.pop(fut)
                try:
                    value, seconds = fut.result()
                except Exception as e:  # keep the others running; start nothing new
                    if failure is None:
                        failure = (job.name, e)
                    log(f"[bench] {job.name}: FAILED ({type(e).__name__}: {e})")
                    continue
                finished(job, value, seconds, started)
    if failure is not None:
        name, e = failure
        raise JobFailed(f"bench job {name!r} failed: {type(e).__name__}: {e} (jobs that needed it did not run; "
                        f"run the same command again to resume)") from e
    return done
