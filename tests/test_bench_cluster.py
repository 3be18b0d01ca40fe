"""The bench's job graph beyond one machine: the same graph on a Ray cluster (a local one, two
CPUs) and through submitit (its local executor, each job a process as a queue's job would be),
each job given its kind's resources, and a job whose worker dies retried until the graph
finishes. The fast tests use cheap jobs; the slow ones run the tiny bench to the same tables
as the local executor."""
from __future__ import annotations

import json
import os
import signal
import sys
import time
from pathlib import Path

import pytest

from tacdex.bench import Bench, make_config
from tacdex.bench.cluster import RayExecutor, SlurmExecutor
from tacdex.bench.config import ExecutorConfig
from tacdex.bench.schedule import InlineExecutor, Job, JobFailed, PoolExecutor, Resources, run_graph
from tacdex.cli import main as cli

HERE = sys.modules[__name__]
RESOURCES = {"job": Resources(cpus=1, gpus=0, memory_gb=0.25), "wide": Resources(cpus=2, gpus=0, memory_gb=0.25)}


# -- jobs (pickled by value: a cluster's worker cannot import this test module) ---------------
def _stamp(name: str, seconds: float = 0.0) -> tuple[str, int, float, float]:
    t0 = time.time()
    time.sleep(seconds)
    return name, os.getpid(), t0, time.time()


def _die_once(marker: str, value: str) -> str:
    """Kills its own process (a worker or node that dies) the first time; then returns."""
    m = Path(marker)
    if not m.exists():
        m.write_text(str(os.getpid()))
        os.kill(os.getpid(), signal.SIGKILL)
    return value


def _fail_once(marker: str, value: str) -> str:
    m = Path(marker)
    if not m.exists():
        m.write_text("failed")
        raise RuntimeError("the first try fails")
    return value


def _cpus_given() -> float:
    import ray

    return ray.get_runtime_context().get_assigned_resources().get("CPU", 0.0)


@pytest.fixture(scope="module")
def ray_here():
    """A Ray cluster on this machine, two CPUs; the executors use it and leave it running."""
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    ray.cloudpickle.register_pickle_by_value(HERE)
    yield ray
    ray.cloudpickle.unregister_pickle_by_value(HERE)
    ray.shutdown()


@pytest.fixture
def submitit_here(monkeypatch):
    """submitit's local executor for this module's jobs. A job that died has written no result,
    and submitit waits 15 s for one (a shared filesystem may show it late): 1 s here."""
    import cloudpickle
    import submitit

    monkeypatch.setattr(submitit.core.core.Job, "_results_timeout_s", 1)
    cloudpickle.register_pickle_by_value(HERE)
    yield
    cloudpickle.unregister_pickle_by_value(HERE)


def _executor(name: str, request, tmp_path):
    if name == "pool":
        return PoolExecutor(2)
    if name == "ray":
        request.getfixturevalue("ray_here")
        return RayExecutor(ExecutorConfig(name="ray"), RESOURCES, local_cpus=2, log=lambda s: None)
    request.getfixturevalue("submitit_here")
    return SlurmExecutor(ExecutorConfig(name="slurm", slurm_cluster="local", slurm_time_min=5), RESOURCES, tmp_path / "slurm")


@pytest.mark.parametrize("name", ["pool", "ray", "slurm"])
def test_a_job_whose_worker_dies_is_retried_and_the_graph_finishes(name, request, tmp_path):
    marker = tmp_path / "died"
    jobs = [Job("dies", _die_once, (str(marker), "second try")), Job("after", _stamp, ("after",), deps=("dies",))]
    lines: list[str] = []
    done = run_graph(jobs, 2, log=lines.append, executor=_executor(name, request, tmp_path), retries=1, poll_s=0.05)
    assert marker.exists() and int(marker.read_text()) != os.getpid()  # it ran elsewhere, and died there
    assert done["dies"].value == "second try" and done["dies"].attempts == 2
    assert done["after"].attempts == 1 and done["after"].value[0] == "after"
    assert any(line.startswith("[bench] dies: FAILED") and "retry 1 of 1" in line for line in lines), lines


@pytest.mark.parametrize("name", ["ray", "slurm"])
def test_without_retries_the_dead_job_fails_the_graph_and_its_dependents_do_not_run(name, request, tmp_path):
    jobs = [Job("dies", _die_once, (str(tmp_path / "died"), "x")), Job("after", _stamp, ("after",), deps=("dies",))]
    finished: list[str] = []
    with pytest.raises(JobFailed, match="'dies' failed"):
        run_graph(jobs, 2, on_done=lambda r: finished.append(r.name), log=lambda s: None, executor=_executor(name, request, tmp_path),
                  retries=0, poll_s=0.05)
    assert finished == []


def test_a_job_that_raises_is_retried_in_process(tmp_path):
    done = run_graph([Job("flaky", _fail_once, (str(tmp_path / "m"), "ok"))], 1, log=lambda s: None, executor=InlineExecutor(), retries=1)
    assert done["flaky"].value == "ok" and done["flaky"].attempts == 2


def test_ray_runs_dependencies_first_two_at_once_with_each_kinds_cpus(ray_here, tmp_path):
    jobs = [Job("a", _stamp, ("a", 2.0)), Job("b", _stamp, ("b", 2.0)), Job("c", _stamp, ("c",), deps=("a", "b")),
            Job("wide", _cpus_given, kind="wide"), Job("narrow", _cpus_given, deps=("c",))]
    executor = RayExecutor(ExecutorConfig(name="ray"), RESOURCES, local_cpus=2, log=lambda s: None)
    done = run_graph(jobs, 2, log=lambda s: None, executor=executor, poll_s=0.05)
    (_, pa, a0, a1), (_, pb, b0, b1), (_, _, c0, _) = (done[k].value for k in "abc")
    assert a0 < b1 and b0 < a1 and pa != pb  # a and b ran at the same time, in two workers
    assert c0 >= max(a1, b1)
    assert done["wide"].value == 2.0 and done["narrow"].value == 1.0
    assert ray_here.is_initialized()  # a Ray the executor did not start is left running


def test_job_resources_by_kind_and_the_executor_settings():
    cfg = make_config("tiny", {"threads": 2}, ["executor.gpus=1", "executor.memory_gb.train=16"])
    res = cfg.job_resources()
    assert res["train"] == Resources(cpus=2, gpus=1, memory_gb=16.0) and res["pretrain"].gpus == 1
    assert res["eval"] == Resources(cpus=1, gpus=0, memory_gb=0.5) and res["demos"].gpus == 0
    for bad, message in [("executor.name=dask", "executor.name"), ("executor.memory_gb.gpu=1", "each job kind"),
                         ("executor.retries=-1", "retries"), ("executor.slurm_cluster=debug", "slurm_cluster")]:
        with pytest.raises(ValueError, match=message):
            make_config("tiny", sets=[bad])
    assert make_config("tiny").executor == ExecutorConfig(memory_gb={k: 0.5 for k in res})  # local, one retry


def test_timings_sum_each_kind_and_a_job_run_again_replaces_its_time(tmp_path):
    bench = Bench(make_config("tiny"), tmp_path, progress=False, log=lambda s: None)
    bench._record_time("train flip/ours", "train", 10.0)
    bench._record_time("train flip/dp", "train", 5.0)
    bench._record_time("train flip/ours", "train", 12.0)  # its retry, or a later run's
    bench._record_time("eval flip/ours", "eval", 3.0)
    t = json.loads((tmp_path / "timings.json").read_text())
    assert t["by_kind"] == {"train": {"jobs": 2, "seconds": 17.0}, "eval": {"jobs": 1, "seconds": 3.0}}
    assert t["total_s"] == 20.0


def test_the_executor_flag(capsys, tmp_path):
    args = ["bench", "--scale", "tiny", "--out", str(tmp_path / "x"), "--print-config"]
    assert cli(args + ["--executor", "ray", "--set", "executor.retries=3"]) == 0
    printed = json.loads(capsys.readouterr().out)["executor"]
    assert printed["name"] == "ray" and printed["retries"] == 3
    assert cli(args + ["--executor", "ray", "--set", "executor.name=slurm"]) == 2
    assert "disagree" in capsys.readouterr().err


# -- the tiny bench on each executor ----------------------------------------------------------
def _tables(summary: dict) -> dict:
    return {k: summary[k] for k in ("table_I", "table_II", "table_III", "generalisation")}


@pytest.fixture(scope="module")
def local_tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "run"
    return Bench(make_config("tiny"), out, progress=False, log=lambda s: None).run()


@pytest.mark.slow
def test_the_tiny_bench_on_ray_gives_the_local_tables(local_tiny, ray_here, tmp_path, monkeypatch):
    def not_here(self, job):
        raise AssertionError(f"{job.name} ran on this machine's executor")

    monkeypatch.setattr(PoolExecutor, "submit", not_here)
    monkeypatch.setattr(InlineExecutor, "submit", not_here)
    lines: list[str] = []
    summary = Bench(make_config("tiny", {"executor.name": "ray"}), tmp_path / "run", progress=False, log=lines.append).run()
    assert _tables(summary) == _tables(local_tiny)
    kinds = json.loads((tmp_path / "run" / "timings.json").read_text())["by_kind"]
    assert {k: v["jobs"] for k, v in kinds.items()} == {"demos": 2, "pretrain": 1, "train": 6, "eval": 14}
    assert any(line.startswith("[bench] job time by kind: ") for line in lines)
    assert "## Job time by kind" in (tmp_path / "run" / "results.md").read_text()


class _KilledOnce(Bench):
    """The bench whose first training of ours kills its own process (the node it ran on died)."""

    def train(self, task, method, train_seed):
        marker = self.out / "killed_once"
        if method == "ours" and train_seed == self.cfg.train_seeds[0] and not marker.exists():
            marker.write_text(str(os.getpid()))
            os.kill(os.getpid(), signal.SIGKILL)
        return super().train(task, method, train_seed)


@pytest.mark.slow
def test_the_tiny_bench_through_submitit_retries_a_killed_job_and_gives_the_local_tables(local_tiny, submitit_here, tmp_path):
    out = tmp_path / "run"
    lines: list[str] = []
    cfg = make_config("tiny", {"executor.name": "slurm"}, ["executor.slurm_cluster=local", "executor.slurm_time_min=20"])
    summary = _KilledOnce(cfg, out, progress=False, log=lines.append).run()
    assert int((out / "killed_once").read_text()) != os.getpid()
    assert any(line.startswith("[bench] train flip/ours: FAILED") and "retry 1 of 1" in line for line in lines), lines
    assert any(line.startswith("[bench] train flip/ours: ") and line.endswith("work done)") for line in lines)
    assert _tables(summary) == _tables(local_tiny)
    assert len(list((out / "slurm").glob("*/*_submitted.pkl"))) == 23 + 1  # every job once, the killed one twice
