"""`tacdex bench`: the whole 3DTacDex pipeline, every method side by side, in simulation.

Stages, in order, each under `<out>/`:

1. `play/`: simulated play data (MCAP logs), featurised once into `play_cache/`;
2. `pretrain/<name>/`: the tactile pretrainings the methods need (force-based with the
   canonical or raw-position features and the LF+NF / LF / NF objectives; BYOL for T-DEX),
   on the play data; with `pretrain_data = "demos"`, `pretrain/<task>/<name>/` on each task's
   demonstrations instead (featurised into `demos_cache/<task>/`), after stage 3;
3. `demos/<task>/`: scripted-expert demonstrations, and `demos/<task>.zarr`, their replay buffer;
4. `policies/<task>/<method>/`: one diffusion policy per task and method;
5. `eval/`: every policy on held-out seeds (and `ours` with the evaluation-time ablations,
   and the generalisation runs on unseen objects), rollouts as GIFs under `gifs/`;
6. the tables (`results.md`, `table_*.png`, `results.json`).

The stages are jobs of one dependency graph (`schedule.py`), run `workers` at a time in
separate processes with `threads` torch threads each: while the sort demonstrations are made,
the other task's policies train, and an evaluation starts as soon as its policy is saved.
The same graph runs on a Ray cluster or a SLURM queue (`executor`, `cluster.py`), each job
given its kind's resources (`BenchConfig.job_resources`); a job that fails is retried
`executor.retries` times. Each job's output goes to `<out>/logs/<job>.log`; this process
prints a line as each job starts and ends, and every minute the jobs still running.
`timings.json` holds each job's seconds and their sums by kind (`by_kind`).

A finished stage leaves its marker and is skipped when the command is run again, so a run
that was killed resumes where it stopped (a policy's training resumes from `latest.pt`).
"""
from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path
from typing import Callable, Optional

from ..config_overrides import typed_value
from ..runstate import atomic_write_json
from ..policy.methods import METHODS, Pretraining, evaluation_row
from .config import BenchConfig, JobKind
from .rollout import REPLAY_PREFIX, EvalJob, run_job_in_worker
from .schedule import Job, JobResult, run_graph

DONE = "bench_done.json"
#: settings a later run into the same directory may change: how it executes, and which cells
#: it adds (another method, Table III's ablations, more training seeds after the same first
#: one); every setting that changes how a cell is computed must match
ADDABLE = ("workers", "threads", "executor", "gif_episodes", "tasks", "methods", "baselines", "eval_ablations", "seeded_methods",
           "train_seeds", "generalisation_tasks", "generalisation_methods")
STAGES = ("pretrain", "demos", "train", "evaluate")
#: the keys of timings.json that are not a job's seconds
TIMING_SUMS = ("total_s", "wall_s", "by_kind")


def _done(d: Path) -> Optional[dict]:
    f = d / DONE
    return json.loads(f.read_text()) if f.exists() else None


def _same_setting(key: str, recorded, requested) -> bool:
    """Whether a setting in a run's bench_config.json is the one requested, both read as
    BenchConfig types them: an earlier version wrote a patch's values otherwise ((16,32,64))."""
    if recorded == requested:
        return True
    try:
        return typed_value(BenchConfig, key, recorded) == typed_value(BenchConfig, key, requested)
    except ValueError:  # a key BenchConfig no longer has, or a value it cannot hold
        return False


def _job_log_name(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "+-." else "_" for ch in name) + ".log"


def run_logged(log_path: Optional[str], fn: Callable, *args):
    """`fn(*args)` with this process's stdout and stderr going to `log_path` (a job's log in a
    worker, so that two jobs' progress bars do not interleave on the terminal)."""
    if log_path is None:
        return fn(*args)
    import contextlib
    import sys

    Path(log_path).parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "a", buffering=1) as f, contextlib.redirect_stdout(f), contextlib.redirect_stderr(f):
        sys.stdout.flush()
        return fn(*args)


class Bench:
    def __init__(self, cfg: BenchConfig, out: str | os.PathLike, progress: bool = True, log: Callable[[str], None] = print):
        cfg.validate()
        self.cfg = cfg
        # a cluster's worker does not start in this process's directory
        self.out = Path(out) if cfg.executor.name == "local" else Path(out).absolute()
        self.progress = progress
        self.log = log
        path = self.out / "timings.json"
        self.timings: dict[str, float] = json.loads(path.read_text()) if path.exists() else {}

    def __getstate__(self):  # a job's worker gets the bench without the caller's log function
        state = dict(self.__dict__)
        state["log"] = print
        return state

    # -- bookkeeping ---------------------------------------------------------------------
    def _stage(self, d: Path, fn: Callable[[], dict]) -> dict:
        """Run a stage (in a worker) and leave its marker; one already marked is not rerun."""
        found = _done(d)
        if found is not None:
            return found
        t0 = time.perf_counter()
        d.mkdir(parents=True, exist_ok=True)
        info = fn() or {}
        info["seconds"] = round(time.perf_counter() - t0, 1)
        atomic_write_json(info, d / DONE)
        return info

    def _record_time(self, name: str, kind: str, seconds: float) -> None:
        """A job's seconds go to timings.json as it ends (in the parent, so no two processes
        write it), and a killed run keeps them. `total_s` sums the jobs' own times (core
        time, as jobs overlap), `by_kind` the jobs and their seconds of each kind."""
        def change(t: dict) -> None:
            k = t.setdefault("by_kind", {}).setdefault(kind, {"jobs": 0, "seconds": 0.0})
            k["jobs"] += name not in t
            k["seconds"] = round(k["seconds"] + seconds - t.get(name, 0.0), 1)  # a job run again replaces its time
            t[name] = seconds

        self._update_timings(change)

    def _record_wall(self, seconds: float) -> None:
        """`wall_s`: the wall-clock time of the runs that made the results, summed."""
        self._update_timings(lambda t: t.__setitem__("wall_s", round(t.get("wall_s", 0.0) + seconds, 1)))

    def _update_timings(self, change: Callable[[dict], None]) -> None:
        path = self.out / "timings.json"
        timings = json.loads(path.read_text()) if path.exists() else {}
        change(timings)
        timings["total_s"] = round(sum(v for k, v in timings.items() if k not in TIMING_SUMS), 1)
        atomic_write_json(timings, path)
        self.timings = timings

    def _check_config(self) -> BenchConfig:
        """A run directory belongs to one configuration: resuming with another is refused, but
        for the ADDABLE settings, whose union over the directory's runs is recorded and
        returned (the tables cover every run's cells)."""
        self.out.mkdir(parents=True, exist_ok=True)
        path = self.out / "bench_config.json"
        mine = self.cfg.to_dict()
        if path.exists():
            old = json.loads(path.read_text())
            diff = sorted(k for k in set(old) | set(mine) if k not in ADDABLE and not _same_setting(k, old.get(k), mine.get(k)))
            if old.get("train_seeds", [None])[:1] != mine.get("train_seeds", [None])[:1]:
                diff.append("train_seeds (the first one names the unsuffixed policies)")
            if diff:
                raise ValueError(f"{self.out} holds a run with other settings ({', '.join(diff)}); use another --out or the same settings")
            for k in ADDABLE:  # the record lists everything the directory's runs covered
                if isinstance(mine.get(k), list) and isinstance(old.get(k), list):
                    mine[k] = old[k] + [x for x in mine[k] if x not in old[k]]
        atomic_write_json(mine, path)
        return dataclasses.replace(self.cfg, **{k: tuple(mine[k]) for k in ADDABLE if isinstance(mine.get(k), list)})

    # -- stages --------------------------------------------------------------------------
    def play(self) -> dict:
        def make() -> dict:
            from tacdex.sim.play import PlayConfig, generate

            paths = generate(self.out / "play", self.cfg.play_episodes, seed=self.cfg.seed, cfg=PlayConfig(steps=self.cfg.play_steps),
                             progress=self.progress)
            return {"episodes": len(paths)}

        return self._stage(self.out / "play", make)

    def pretrain_dir(self, name: str, task: str) -> Path:
        """A pretraining's directory: one per encoder on the play data, one per task and encoder
        on the demonstrations (`pretrain_data`)."""
        return self.out / "pretrain" / (name if self.cfg.pretrain_data == "play" else f"{task}/{name}")

    def pretrain_source(self, task: str) -> tuple[Path, Path]:
        """(the MCAP logs a pretraining reads, its featurised cache)."""
        if self.cfg.pretrain_data == "play":
            return self.out / "play", self.out / "play_cache"
        return self.out / "demos" / task, self.out / "demos_cache" / task

    def pretrain(self, p: Pretraining, task: str) -> Path:
        d = self.pretrain_dir(p.name, task)
        logs, cache_dir = self.pretrain_source(task)

        def make() -> dict:
            import tacdex

            hand = tacdex.load_hand()
            c = self.cfg
            if p.objective == "byol":
                from tacdex.pretrain.byol import BYOLConfig, pretrain_byol
                from tacdex.pretrain.data import open_play_data

                cache = open_play_data(logs, cache_dir, hand=hand, progress=self.progress)
                bc = BYOLConfig(steps=c.byol_steps, batch_size=c.byol_batch, eval_every=max(1, c.byol_steps // 2), seed=c.seed,
                                progress=self.progress)
                m = pretrain_byol(bc, cache, d, hand)
                return {"best": m.get("best"), "step": m.get("step")}
            from tacdex.pretrain.config import PretrainConfig
            from tacdex.pretrain.train import pretrain

            pc = PretrainConfig()
            pc.model.feature = p.feature
            pc.objective.objective = p.objective
            pc.optim.steps = c.pretrain_steps
            pc.optim.batch_size = c.pretrain_batch
            pc.run.eval_every = max(1, c.pretrain_steps // 2)
            pc.run.save_every = max(1, c.pretrain_steps // 2)
            pc.run.num_threads = c.threads
            pc.run.seed = c.seed
            pc.run.progress = self.progress
            pc.data.cache_dir = str(cache_dir)
            pc.validate()
            m = pretrain(pc, logs, d, hand=hand)
            return {"best": m.get("best"), "step": m.get("step")}

        self._stage(d, make)
        return self.pretrained_path(p.name, task)

    def pretrained_path(self, name: str, task: str) -> Path:
        d = self.pretrain_dir(name, task)
        return d / "best.pt" if (d / "best.pt").exists() else d / "last.pt"

    def pretrain_job(self, name: str, task: str) -> str:
        return f"pretrain {name}" if self.cfg.pretrain_data == "play" else f"pretrain {task}/{name}"

    def demos(self, task: str) -> Path:
        d = self.out / "demos" / task
        zarr_path = self.out / "demos" / f"{task}.zarr"

        def make() -> dict:
            import shutil

            from tacdex.data.logs import load_mcap_dir
            from tacdex.sim.tasks.demos import generate

            rows = generate(task, self.cfg.demos_of(task), d, seed=self.cfg.seed, progress=self.progress, only_success=True,
                            noise=self.cfg.demo_noise_of(task))
            if zarr_path.exists():
                shutil.rmtree(zarr_path)
            buf = load_mcap_dir(d, out=zarr_path, progress=self.progress)
            return {"episodes": len(rows), "steps": int(buf.n_steps), "seeds": [r["seed"] for r in rows]}

        self._stage(d, make)
        return zarr_path

    def policy_name(self, method: str, train_seed: int) -> str:
        """A policy's directory and result name: the method, with the training seed appended
        for every seed but the first."""
        return method if train_seed == self.cfg.train_seeds[0] else f"{method}-s{train_seed}"

    def demos_path(self, task: str) -> Path:
        return self.out / "demos" / f"{task}.zarr"

    def policy_dir(self, task: str, method: str, train_seed: int) -> Path:
        return self.out / "policies" / task / self.policy_name(method, train_seed)

    def train(self, task: str, method: str, train_seed: int) -> Path:
        d = self.policy_dir(task, method, train_seed)
        data = self.demos_path(task)

        def make() -> dict:
            from tacdex.policy import method_config
            from tacdex.policy.train import train

            c = self.cfg
            p = METHODS[method].pretraining
            ckpt = self.pretrained_path(p.name, task) if p is not None and p.name in {q.name for q in c.pretrainings()} else None
            cfg = method_config(method, c.policy_settings(task, method, train_seed), pretrained=str(ckpt) if ckpt is not None else None)
            summary = train(cfg, str(data), d, resume=(d / "latest.pt").exists(), progress=self.progress)
            hist = summary["history"]
            return {"steps": summary["step"], "train_time_s": round(summary["train_time_s"], 1),
                    "loss_first": hist[0][1] if hist else None, "loss_last": hist[-1][1] if hist else None,
                    "pretrained": str(ckpt) if ckpt is not None else None}

        self._stage(d, make)
        return d  # Policy.load reads a run directory (its policy/, or the policy.pt of an earlier run)

    def train_cost(self, method: str) -> float:
        return self.cfg.train_steps * METHODS[method].step_s

    def eval_jobs(self, policies: dict[tuple[str, str, int], Path], data: dict[str, Path]) -> list[EvalJob]:
        from tacdex.sim.tasks import TASKS

        c = self.cfg
        ev = self.out / "eval"
        gifs = self.out / "gifs"
        for p in (ev, gifs, ev / "generalisation"):
            p.mkdir(parents=True, exist_ok=True)
        seeds = [c.eval_seed + i for i in range(c.eval_episodes)]
        jobs = []

        def job(task, label, policy, seeds, out, train_seed=None, **kw):
            first = train_seed in (None, c.train_seeds[0])
            gif = str(gifs / f"{task}_{label}.gif") if c.gif_episodes > 0 and kw.get("variant") is None and first else None
            jobs.append(EvalJob(task=task, label=label, policy=str(policy), seeds=seeds, out=str(out), step_limit=c.eval_step_limit,
                                success_hold_steps=c.success_hold_steps, gif=gif, train_seed=train_seed, **kw))

        for (task, method, ts), policy in policies.items():
            name = self.policy_name(method, ts)
            job(task, method, policy, seeds, ev / f"{task}_{name}.json", train_seed=ts)
            if method == "ours" and ts == c.train_seeds[0]:
                for a in c.eval_ablations:
                    row = evaluation_row(a)
                    job(task, row, policy, seeds, ev / f"{task}_{row}.json", train_seed=ts, ablation=a)
        if "replay" in c.baselines:
            for task in c.tasks:
                job(task, "replay", f"{REPLAY_PREFIX}{data[task]}", seeds, ev / f"{task}_replay.json")
        gseeds = seeds[: c.generalisation_episodes]
        first = c.train_seeds[0]
        for task in c.generalisation_tasks:
            for method in c.generalisation_methods:
                if (task, method, first) not in policies or not gseeds:
                    continue
                for variant in TASKS[task].unseen:
                    job(task, method, policies[(task, method, first)], gseeds, ev / "generalisation" / f"{task}_{method}_{variant}.json",
                        train_seed=first, variant=variant)
        return [j for j in jobs if not Path(j.out).exists()]

    def experts(self, tasks: Optional[tuple] = None) -> dict:
        """The scripted experts on the same held-out seeds: what the tasks allow (each task
        computed once, kept in eval/experts.json)."""
        path = self.out / "eval" / "experts.json"
        res = json.loads(path.read_text()) if path.exists() else {}
        missing = [t for t in (tasks or self.cfg.tasks) if t not in res]
        if missing:
            from tacdex.sim.tasks.evaluate import evaluate

            seeds = [self.cfg.eval_seed + i for i in range(self.cfg.eval_episodes)]
            res.update({t: evaluate(t, seeds) for t in missing})
            atomic_write_json(res, path)
        return {t: res[t] for t in (tasks or self.cfg.tasks)}

    # -- the whole run -------------------------------------------------------------------
    def plan(self, stop_after: Optional[str] = None) -> list[Job]:
        """The jobs still to run, with their dependencies; stages already marked done are left
        out (and logged as skipped)."""
        c = self.cfg
        jobs: list[Job] = []
        logs = self.out / "logs"

        def add(name: str, kind: JobKind, done: bool, fn: Callable, args: tuple, deps: tuple, cost: float) -> None:
            if done:
                self.log(f"[bench] {name}: done before, skipped")
                return
            planned = {j.name for j in jobs}
            log = None if c.in_process() else str(logs / _job_log_name(name))
            jobs.append(Job(name, run_logged, (log, fn, *args), tuple(d for d in deps if d in planned), cost, kind))

        needs = c.pretrainings()
        on_play = c.pretrain_data == "play"

        def add_pretrainings(tasks) -> None:
            for task in tasks:
                for p in needs:
                    steps, batch = (c.byol_steps, c.byol_batch) if p.objective == "byol" else (c.pretrain_steps, c.pretrain_batch)
                    add(self.pretrain_job(p.name, task), "pretrain", _done(self.pretrain_dir(p.name, task)) is not None, self.pretrain,
                        (p, task), ("play data",) if on_play else (f"demos {task}",), steps * batch * 0.004)

        if needs and on_play:
            add("play data", "demos", _done(self.out / "play") is not None, self.play, (), (), c.play_episodes * c.play_steps * 0.01)
            add_pretrainings(c.tasks[:1])  # one per encoder, whatever the task
        if stop_after == "pretrain" and on_play:
            return jobs
        for task in c.tasks:
            add(f"demos {task}", "demos", _done(self.out / "demos" / task) is not None, self.demos, (task,), (),
                c.demos_of(task) * 1.2)
        if needs and not on_play:
            add_pretrainings(c.tasks)
        if stop_after in ("pretrain", "demos"):
            return jobs
        policies: dict[tuple[str, str, int], Path] = {}
        trains: dict[Path, str] = {}
        for task in c.tasks:
            for method in c.trained_methods():
                p = METHODS[method].pretraining
                pre = (self.pretrain_job(p.name, task),) if p is not None else ()
                for ts in c.seeds_of(method):
                    name = f"train {task}/{self.policy_name(method, ts)}"
                    add(name, "train", _done(self.policy_dir(task, method, ts)) is not None, self.train, (task, method, ts),
                        (f"demos {task}",) + pre, self.train_cost(method))
                    policies[(task, method, ts)] = self.policy_dir(task, method, ts)
                    trains[policies[(task, method, ts)]] = name
        if stop_after == "train":
            return jobs
        data = {task: self.demos_path(task) for task in c.tasks}
        for ej in self.eval_jobs(policies, data):
            dep = trains.get(Path(ej.policy), f"demos {ej.task}")
            label = ej.label + (f"-s{ej.train_seed}" if ej.train_seed not in (None, c.train_seeds[0]) else "")
            name = f"eval {ej.task}/{label}" + (f" ({ej.variant})" if ej.variant else "")
            add(name, "eval", False, run_job_in_worker, (ej,), (dep,), len(ej.seeds) * 3.0)  # eval_jobs left out the done ones
        experts = self.out / "eval" / "experts.json"
        known = json.loads(experts.read_text()) if experts.exists() else {}
        add("experts on the evaluation seeds", "eval", all(t in known for t in c.tasks), self.experts, (), (),
            2.0 * c.eval_episodes * len(c.tasks))
        return jobs

    def run(self, stop_after: Optional[str] = None) -> Optional[dict]:
        """All stages; `stop_after` one of STAGES ends the run early (e.g. to prepare data)."""
        from .report import write_report

        if stop_after is not None and stop_after not in STAGES:
            raise ValueError(f"unknown stage {stop_after!r}; choose from {', '.join(STAGES)}")

        t0 = time.perf_counter()
        covered = self._check_config()
        jobs = self.plan(stop_after)
        c = self.cfg

        def on_done(r: JobResult) -> None:
            self._record_time(r.name, r.kind, round(r.seconds, 1))

        if jobs:
            from .cluster import make_executor

            self.log(f"[bench] {len(jobs)} jobs on {c.workers} {c.executor.name} worker(s) of {c.threads} thread(s)"
                     + ("" if c.in_process() else f"; each job's output in {self.out / 'logs'}"))
            executor = make_executor(c.executor, c.job_resources(), c.workers, c.threads, self.out / "slurm", log=self.log)
            try:
                run_graph(jobs, c.workers, on_done=on_done, log=self.log, executor=executor, retries=c.executor.retries)
            finally:
                self._record_wall(time.perf_counter() - t0)
            self.log(f"[bench] job time by kind: {kind_line(self.timings)}")
        if stop_after is not None:
            return None
        summary = write_report(self.out, covered, self.experts(covered.tasks), self.timings)
        self.log(f"[bench] done in {(time.perf_counter() - t0) / 60:.1f} min this run "
                 f"({self.timings.get('wall_s', 0) / 60:.1f} min of wall-clock time in all, {self.timings.get('total_s', 0) / 60:.1f} min "
                 f"of job time); tables in {self.out / 'results.md'}")
        return summary


def kind_line(timings: dict) -> str:
    """timings.json's `by_kind` as one line: jobs, minutes and minutes a job of each kind."""
    kinds = timings.get("by_kind", {})
    return ", ".join(f"{kind} {k['jobs']} job(s) {k['seconds'] / 60:.1f} min ({k['seconds'] / max(k['jobs'], 1) / 60:.2f} a job)"
                     for kind, k in kinds.items()) or "none"


def run_bench(cfg: BenchConfig, out: str | os.PathLike, progress: bool = True, stop_after: Optional[str] = None) -> Optional[dict]:
    return Bench(cfg, out, progress=progress).run(stop_after)
