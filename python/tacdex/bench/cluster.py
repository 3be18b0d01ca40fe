"""The bench's jobs on a cluster: a task each on Ray, or a job each in a SLURM queue (submitit).

Both are executors of `schedule.run_graph`, which stays the driver: it keeps `workers` jobs in
flight, submits a job once its dependencies have finished, and retries a failed one. Neither
cluster retries on its own (Ray's `max_retries` is 0), so `executor.retries` is the one count.
A job is given its kind's `Resources` (`BenchConfig.job_resources`). It runs `call_job` on the
job's function and arguments, pickled by cloudpickle; the function reads and writes paths under
the run directory, so that directory must be on storage every node shares, and every node
needs the same Python environment with tacdex installed.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Mapping

from .config import ExecutorConfig
from .schedule import Executor, Job, Pending, Resources, call_job, local_executor


class _RayPending:
    def __init__(self, ref):
        self.ref = ref

    def done(self) -> bool:
        import ray

        ready, _ = ray.wait([self.ref], timeout=0)
        return bool(ready)

    def result(self) -> tuple[Any, float]:
        import ray

        return ray.get(self.ref)  # a task that raised raises here; a dead worker: WorkerCrashedError


class RayExecutor:
    """Each job a Ray task with its kind's CPUs, GPUs and memory. Uses the Ray this process is
    connected to, or connects (`ray_address`), or starts one here with `local_cpus` CPUs; only
    one it connected or started is shut down at the end."""

    def __init__(self, cfg: ExecutorConfig, resources: Mapping[str, Resources], local_cpus: int,
                 log: Callable[[str], None] = print):
        import ray

        self.resources = dict(resources)
        self._owned = not ray.is_initialized()
        if self._owned:
            if cfg.ray_address is None:
                ray.init(num_cpus=local_cpus, include_dashboard=False, log_to_driver=False)
            else:
                ray.init(address=cfg.ray_address, log_to_driver=False)
        self._task = ray.remote(max_retries=0)(call_job)
        have = ray.cluster_resources()
        for kind, r in self.resources.items():
            if r.cpus > have.get("CPU", 0) or r.gpus > have.get("GPU", 0) or r.memory_gb * 2**30 > have.get("memory", 0):
                log(f"[bench] the Ray cluster has {have.get('CPU', 0):.0f} CPUs, {have.get('GPU', 0):.0f} GPUs and "
                    f"{have.get('memory', 0) / 2**30:.1f} GB; a {kind} job asks for {r}: it waits until a node that has it joins "
                    f"(or set executor.gpus / executor.memory_gb.{kind} / threads)")

    def submit(self, job: Job) -> Pending:
        r = self.resources[job.kind]
        task = self._task.options(num_cpus=r.cpus, num_gpus=r.gpus, memory=int(r.memory_gb * 2**30), name=job.name)
        return _RayPending(task.remote(job.fn, job.args))

    def cancel(self, pending: Pending) -> None:
        import ray

        ray.cancel(pending.ref, force=True)  # type: ignore[attr-defined]

    def close(self) -> None:
        import ray

        if self._owned:
            ray.shutdown()


class SlurmExecutor:
    """Each job a submitit job: `sbatch` on SLURM (`slurm_cluster="slurm"`), or a process on this
    machine (`"local"`, submitit's executor for trying without a queue). Each job's submitit
    files (its pickled call, result, stdout and stderr) go to `folder/<job id>_*`."""

    def __init__(self, cfg: ExecutorConfig, resources: Mapping[str, Resources], folder: Path):
        import submitit

        self.resources = dict(resources)
        self._ex = submitit.AutoExecutor(folder=str(folder / "%j"), cluster=cfg.slurm_cluster)
        self._common = {"timeout_min": cfg.slurm_time_min, "slurm_partition": cfg.slurm_partition,
                        "slurm_setup": list(cfg.slurm_setup) or None}  # None: not set

    def submit(self, job: Job) -> Pending:
        r = self.resources[job.kind]
        self._ex.update_parameters(name=f"tacdex {job.name}", cpus_per_task=r.cpus, gpus_per_node=r.gpus, mem_gb=r.memory_gb,
                                   **self._common)
        return self._ex.submit(call_job, job.fn, job.args)  # a submitit Job: done(), result()

    def cancel(self, pending: Pending) -> None:
        pending.cancel(check=False)  # type: ignore[attr-defined]

    def close(self) -> None:
        pass


def make_executor(cfg: ExecutorConfig, resources: Mapping[str, Resources], workers: int, threads: int, folder: Path,
                  log: Callable[[str], None] = print) -> Executor:
    """The executor `cfg.name` names; `folder` (under the run directory) holds SLURM's files."""
    if cfg.name == "ray":
        return RayExecutor(cfg, resources, local_cpus=workers * threads, log=log)
    if cfg.name == "slurm":
        return SlurmExecutor(cfg, resources, folder)
    return local_executor(workers)
