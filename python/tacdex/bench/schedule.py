"""Run a bench's stages as a dependency graph, on this machine's processes or on a cluster.

On a small machine the stages of a bench are many single-threaded jobs (a policy training at
batch 32 barely uses a second thread), so two one-thread jobs at once get about twice the
work of one two-thread job. The graph is what makes that safe: a training waits for its
demonstrations and its pretraining, an evaluation for its policy, and while the long sort
demonstrations are being made the other task's policies already train.

`run_graph` is the one driver of every executor: it keeps `workers` jobs in flight, starts the
ready ones longest path first (a job's own cost plus the most expensive chain of jobs waiting
on it, so that the critical path is never left waiting behind cheap work), awaits each job's
dependencies itself and retries a job that failed, or whose worker died, `retries` times. An
executor only starts a job and says when it is done: `InlineExecutor` runs it in this process
(one worker, in the same order), `PoolExecutor` in spawned processes here (MuJoCo's GL contexts
and torch's thread pools do not survive fork), and `cluster.py` has Ray's and SLURM's. Wherever
a job runs it calls `call_job(fn, args)`; its outputs are files under paths its arguments name.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable, Optional, Protocol


@dataclass
class Job:
    name: str  # unique, shown in progress lines ("train sort/ours")
    fn: Callable[..., Any]  # picklable (a module-level function or a bound method of a picklable object)
    args: tuple = ()
    deps: tuple = ()  # names of the jobs that must finish first
    cost: float = 1.0  # estimated seconds: orders the ready jobs, and the progress line's estimate
    kind: str = "job"  # what it needs to run (a key of the executor's resource table) and whose time it adds to


@dataclass
class JobResult:
    name: str
    value: Any
    seconds: float
    started: float = field(default=0.0)  # seconds since the graph started
    kind: str = "job"
    attempts: int = 1  # 2: it failed once and its retry finished


@dataclass(frozen=True)
class Resources:
    """What one job of a kind is given on a cluster (the local executors run every job alike)."""
    cpus: int
    gpus: int
    memory_gb: float


class JobFailed(RuntimeError):
    """A job raised: the jobs that depend on it never ran; the others that were running finished."""


class Pending(Protocol):
    """A submitted job: a `concurrent.futures.Future` is one."""

    def done(self) -> bool: ...

    def result(self) -> tuple[Any, float]: ...  # `call_job`'s (value, seconds); raises what the job raised


class Executor(Protocol):
    def submit(self, job: Job) -> Pending: ...

    def cancel(self, pending: Pending) -> None: ...  # a job still in flight when the driver gives up

    def close(self) -> None: ...


def call_job(fn: Callable[..., Any], args: tuple) -> tuple[Any, float]:
    """What runs where the job runs: its value and its own seconds."""
    t0 = time.perf_counter()
    value = fn(*args)
    return value, time.perf_counter() - t0


class _Ran:
    """A job already run in this process."""

    def __init__(self, job: Job):
        self._error: Optional[Exception] = None
        try:
            self._value = call_job(job.fn, job.args)
        except Exception as e:
            self._error = e

    def done(self) -> bool:
        return True

    def result(self) -> tuple[Any, float]:
        if self._error is not None:
            raise self._error
        return self._value


class InlineExecutor:
    """Each job in this process as it is submitted (one worker)."""

    def submit(self, job: Job) -> Pending:
        return _Ran(job)

    def cancel(self, pending: Pending) -> None:
        pass

    def close(self) -> None:
        pass


class PoolExecutor:
    """`workers` spawned processes on this machine. A worker that dies breaks the whole pool
    (every job in it fails, and is retried): the next job starts a new pool."""

    def __init__(self, workers: int):
        self.workers = workers
        self._pool = None

    def _new_pool(self):
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
        self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=mp.get_context("spawn"))

    def submit(self, job: Job) -> Pending:
        from concurrent.futures.process import BrokenProcessPool

        if self._pool is None:
            self._new_pool()
        try:
            return self._pool.submit(call_job, job.fn, job.args)
        except BrokenProcessPool:
            self._new_pool()
            return self._pool.submit(call_job, job.fn, job.args)

    def cancel(self, pending: Pending) -> None:
        pending.cancel()  # type: ignore[attr-defined]  # a Future: one already running finishes

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)


def local_executor(workers: int) -> Executor:
    return InlineExecutor() if workers <= 1 else PoolExecutor(workers)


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


def run_graph(jobs: list[Job], workers: int, on_done: Optional[Callable[[JobResult], None]] = None,
              log: Callable[[str], None] = print, poll_s: float = 0.2, heartbeat_s: float = 60.0,
              executor: Optional[Executor] = None, retries: int = 0) -> dict[str, JobResult]:
    """Run every job after its dependencies, `workers` at a time, on `executor` (default: this
    machine's, `local_executor`; run_graph closes it); `on_done` is called in this process as
    each one finishes (where a caller records times and markers without races). A job that
    raises, or whose worker dies, runs again up to `retries` times. Raises `JobFailed` naming
    the first job that failed for good, after the running ones finish."""
    if len({j.name for j in jobs}) != len(jobs):
        raise ValueError("job names must be unique")
    if retries < 0:
        raise ValueError(f"retries must be >= 0, got {retries}")
    priority = critical_path(jobs)
    executor = executor if executor is not None else local_executor(workers)
    pending = {j.name: j for j in jobs}
    done: dict[str, JobResult] = {}
    attempts = {j.name: 0 for j in jobs}
    total_cost = sum(j.cost for j in jobs) or 1.0
    t_start = time.perf_counter()
    running: dict[int, tuple[Pending, Job, float]] = {}  # by id: a Pending need not be hashable
    failure: Optional[tuple[str, BaseException]] = None

    def ready() -> list[Job]:
        r = [j for j in pending.values() if all(d in done for d in j.deps)]
        return sorted(r, key=lambda j: -priority[j.name])

    def finished(job: Job, value: Any, seconds: float, started: float) -> None:
        res = JobResult(job.name, value, seconds, started, job.kind, attempts[job.name])
        done[job.name] = res
        if on_done is not None:
            on_done(res)
        left = sum(j.cost for j in pending.values()) + sum(j.cost for _, j, _ in running.values())
        elapsed = time.perf_counter() - t_start
        log(f"[bench] {job.name}: {seconds:.0f} s ({len(done)}/{len(jobs)} jobs, {elapsed / 60:.1f} min, "
            f"about {100 * (1 - left / total_cost):.0f} % of the estimated work done)")

    def failed(job: Job, e: BaseException) -> None:
        nonlocal failure
        why = f"{type(e).__name__}: {(str(e).splitlines() or [''])[0]}"  # a cluster's error holds the job's whole log
        if attempts[job.name] <= retries and failure is None:
            log(f"[bench] {job.name}: FAILED ({why}); retry {attempts[job.name]} of {retries}")
            pending[job.name] = job
            return
        if failure is None:  # keep the others running; start nothing new
            failure = (job.name, e)
        log(f"[bench] {job.name}: FAILED ({why})")

    last_beat = time.perf_counter()
    try:
        while pending or running:
            while failure is None and len(running) < workers:
                nxt = ready()
                if not nxt:
                    break
                job = pending.pop(nxt[0].name)
                attempts[job.name] += 1
                log(f"[bench] {job.name} ...")
                p = executor.submit(job)
                running[id(p)] = (p, job, time.perf_counter() - t_start)
            if not running:
                if pending and failure is None:
                    raise ValueError(f"jobs {sorted(pending)} wait on jobs that never finish")
                break
            ended = [key for key, (p, _, _) in running.items() if p.done()]
            if not ended:
                time.sleep(poll_s)
            now = time.perf_counter()
            if now - last_beat >= heartbeat_s:
                last_beat = now
                log("[bench] running: " + ", ".join(f"{j.name} ({(now - t_start - s) / 60:.1f} min)" for _, j, s in running.values())
                    + f"; {len(done)}/{len(jobs)} jobs done, {(now - t_start) / 60:.1f} min")
            for key in ended:
                p, job, started = running.pop(key)
                try:
                    value, seconds = p.result()
                except Exception as e:
                    failed(job, e)
                    continue
                finished(job, value, seconds, started)
    finally:
        for p, _, _ in running.values():  # left only when this process gives up (an interrupt)
            executor.cancel(p)
        executor.close()
    if failure is not None:
        name, e = failure
        raise JobFailed(f"bench job {name!r} failed: {type(e).__name__}: {e} (jobs that needed it did not run; "
                        f"run the same command again to resume)") from e
    return done
