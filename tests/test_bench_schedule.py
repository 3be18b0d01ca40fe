"""The bench's job graph: dependencies first, longest path first, two workers really overlap,
a failing job stops its dependents but not the jobs already running, and bad graphs are
refused with the job named."""
from __future__ import annotations

import time

import pytest

from tacdex.bench.schedule import Job, JobFailed, critical_path, run_graph


def _sleep_and_stamp(name: str, seconds: float) -> tuple[str, float, float]:
    t0 = time.time()
    time.sleep(seconds)
    return name, t0, time.time()


def _boom(name: str) -> None:
    raise RuntimeError(f"{name} broke")


def test_critical_path_adds_the_costliest_chain():
    jobs = [Job("a", _sleep_and_stamp, cost=1), Job("b", _sleep_and_stamp, deps=("a",), cost=5),
            Job("c", _sleep_and_stamp, deps=("a",), cost=2), Job("d", _sleep_and_stamp, cost=3)]
    assert critical_path(jobs) == {"a": 6, "b": 5, "c": 2, "d": 3}


def test_one_worker_runs_dependencies_first_and_the_longest_path_first():
    order = []
    jobs = [Job("cheap", _sleep_and_stamp, ("cheap", 0), cost=1),
            Job("data", _sleep_and_stamp, ("data", 0), cost=1),
            Job("train", _sleep_and_stamp, ("train", 0), deps=("data",), cost=10)]
    done = run_graph(jobs, 1, on_done=lambda r: order.append(r.name), log=lambda s: None)
    assert order == ["data", "train", "cheap"]  # data leads the 11-second chain
    assert done["train"].value[0] == "train"


def test_two_workers_overlap_and_respect_dependencies():
    # (the jobs' own clocks say whether they overlapped; a bound on the wall-clock time failed
    # on a loaded machine, where starting a worker process alone can take seconds)
    jobs = [Job("a", _sleep_and_stamp, ("a", 3.0), cost=1), Job("b", _sleep_and_stamp, ("b", 3.0), cost=1),
            Job("c", _sleep_and_stamp, ("c", 0.1), deps=("a", "b"), cost=1)]
    done = run_graph(jobs, 2, log=lambda s: None)
    (_, a0, a1), (_, b0, b1), (_, c0, _) = (done[k].value for k in "abc")
    assert a0 < b1 and b0 < a1  # a and b ran at the same time
    assert c0 >= max(a1, b1)


@pytest.mark.parametrize("workers", [1, 2])
def test_a_failed_job_stops_its_dependents_only(workers):
    finished = []
    jobs = [Job("bad", _boom, ("bad",), cost=5), Job("after-bad", _sleep_and_stamp, ("after-bad", 0), deps=("bad",)),
            Job("other", _sleep_and_stamp, ("other", 0.3), cost=4)]
    with pytest.raises(JobFailed, match="'bad' failed: RuntimeError: bad broke"):
        run_graph(jobs, workers, on_done=lambda r: finished.append(r.name), log=lambda s: None)
    assert "after-bad" not in finished
    if workers == 2:
        assert finished == ["other"]  # it was running beside the failure and finished


@pytest.mark.parametrize("jobs, message", [
    ([Job("a", _boom, deps=("ghost",))], "job 'a' depends on 'ghost'"),
    ([Job("a", _boom, deps=("b",)), Job("b", _boom, deps=("a",))], "cycle through"),
    ([Job("a", _boom), Job("a", _boom)], "unique"),
])
def test_bad_graphs_are_refused(jobs, message):
    with pytest.raises(ValueError, match=message):
        run_graph(jobs, 1, log=lambda s: None)
