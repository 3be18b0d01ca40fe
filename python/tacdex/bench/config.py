"""What a benchmark run does, as one typed record per scale.

`tiny` is for the test suite (a minute, numbers meaningless), `demo` is `make demo`'s
end-to-end run (one task, ours against DP, about 6 minutes on 2 cores), `small` fits this
project's 2-core CPU budget (at most 2 hours for two tasks, every method), `paper` is sized
for a GPU machine (the published pretraining and policy settings). Every field can be
overridden on the command line (`tacdex bench --set train_steps=800`), and the exact record
is written to `<out>/bench_config.json` with the results.
"""
from __future__ import annotations

import copy
import json
from dataclasses import dataclass, field
from typing import Any, Literal, Optional, get_args

from ..config_overrides import apply_overrides, set_key, to_plain, typed_value
from ..policy.config import CPU_POLICY, PolicyPatch  # the CPU scales' policy settings
from ..policy.methods import EVAL_ABLATIONS, METHODS, Pretraining, method_names
from .schedule import Resources

#: Table I as published and Table II, the methods a run trains unless told otherwise
MAIN_METHODS = method_names("policy", optional=False)
ABLATION_METHODS = method_names("ablation")

#: how every tactile method reads its encoder at the CPU scales (see the `small` scale)
TABLE_I_TACTILE = PolicyPatch(("tactile.freeze", True), ("tactile.feature_norm", "whiten"), ("tactile.window", 8),
                              ("tactile.window_input", "frame+mean"))

#: where the pretrainings' frames come from (BenchConfig.pretrain_data)
PretrainData = Literal["play", "demos"]
PRETRAIN_DATA = get_args(PretrainData)

#: where the jobs run (bench/schedule.py, bench/cluster.py)
ExecutorName = Literal["local", "ray", "slurm"]
EXECUTORS = get_args(ExecutorName)
#: the kinds of job, each with its resources (`BenchConfig.job_resources`) and its line of the
#: time measured (`timings.json`'s `by_kind`): play data, demonstrations; pretrainings; policy
#: trainings; evaluations (the scripted experts' included)
JobKind = Literal["demos", "pretrain", "train", "eval"]
JOB_KINDS = get_args(JobKind)
#: the GPUs a kind takes where `ExecutorConfig.gpus` asks for them: the learning kinds
GPU_KINDS = ("pretrain", "train")


@dataclass
class ExecutorConfig:
    """How the jobs run: `local` (this machine, `workers` processes), `ray` (a task each on a Ray
    cluster) or `slurm` (a job each in a SLURM queue, through submitit). On every executor the
    driver, this process, keeps `workers` jobs in flight and waits for their dependencies;
    outputs go under `--out`, which a cluster's nodes must share."""

    name: ExecutorName = "local"
    retries: int = 1  # times a job that failed, or whose worker or node died, runs again
    gpus: int = 0  # GPUs for each pretraining and training job on ray or slurm (0: CPU only)
    # memory a job of each kind is given (GB): what Ray reserves and SLURM's --mem; declared, not measured
    memory_gb: dict = field(default_factory=lambda: {"demos": 4.0, "pretrain": 8.0, "train": 8.0, "eval": 4.0})
    # None: Ray started on this machine with workers x threads CPUs (a test, a workstation);
    # "auto": the cluster that `ray start` joined this machine to; "ray://HEAD:10001": a remote one
    ray_address: Optional[str] = None
    # submitit's cluster: "slurm" (sbatch), or "local" (each job a process here, no queue: tests)
    slurm_cluster: Literal["slurm", "local"] = "slurm"
    slurm_partition: Optional[str] = None
    slurm_time_min: int = 24 * 60  # a job's time limit
    slurm_setup: tuple = ()  # shell lines each job runs first, e.g. "source .venv/bin/activate"

    def validate(self) -> None:
        if self.name not in EXECUTORS:
            raise ValueError(f"executor.name must be one of {', '.join(EXECUTORS)}, got {self.name!r}")
        if self.retries < 0 or self.gpus < 0 or self.slurm_time_min < 1:
            raise ValueError(f"executor: retries and gpus must be >= 0 and slurm_time_min >= 1, got {self.retries}, {self.gpus}, "
                             f"{self.slurm_time_min}")
        if sorted(self.memory_gb) != sorted(JOB_KINDS) or not all(float(v) > 0 for v in self.memory_gb.values()):
            raise ValueError(f"executor.memory_gb needs a size > 0 for each job kind ({', '.join(JOB_KINDS)}), got {self.memory_gb}")
        if self.slurm_cluster not in ("slurm", "local"):  # (submitit's "debug" one opens pdb on a failure)
            raise ValueError(f"executor.slurm_cluster must be slurm or local, got {self.slurm_cluster!r}")


@dataclass
class BenchConfig:
    scale: str = "small"
    tasks: tuple = ("open_box", "sort")  # a perception task (the box anywhere) and a touch task (mass)
    methods: tuple = MAIN_METHODS + ABLATION_METHODS
    eval_ablations: tuple = EVAL_ABLATIONS
    baselines: tuple = method_names("baseline", optional=False)
    seed: int = 0
    # every method is trained with train_seeds[0]; `seeded_methods` with each of train_seeds,
    # so that the table shows how much a cell moves with the training seed alone
    train_seeds: tuple = (0, 1, 2)
    seeded_methods: tuple = ("ours", "dp")
    # play data and pretraining
    play_episodes: int = 24
    play_steps: int = 200
    pretrain_steps: int = 250
    pretrain_batch: int = 128
    byol_steps: int = 200  # 0: T-DEX trains its CNN from scratch with the policy
    byol_batch: int = 128
    # what the pretrainings learn from: "play" (one per encoder, on the random play data, as
    # the paper pretrains on play) or "demos" (one per task and encoder, on that task's
    # demonstrations). On sort, ours as published picked the zone in 27/50 episodes with the
    # play pretraining and 38/50 with one on sort's own frames (results/sort-table1)
    pretrain_data: PretrainData = "play"
    # demonstrations and policy training
    demos: int = 100  # successful expert episodes per task (about 1 s each)
    # DART noise in the demonstrations (sim.tasks.base.ActionNoise): a slow drift of this std
    # (m) on the executed wrist while the clean command is recorded; 0 = clean demonstrations
    demo_noise_m: float = 0.0
    demo_noise_tau_s: float = 1.0
    # a task with a DART window of its own (`Task.demo_noise`; sort's is sideways, between the
    # grasp and the carry) uses that instead of demo_noise_m
    task_demo_noise: bool = True
    # demonstrations per task where it differs from `demos`, e.g. {"sort": 1000}
    demos_by_task: dict = field(default_factory=dict)
    train_steps: int = 1500
    train_batch: int = 32
    # sample prediction (the U-Net predicts the clean actions): at a CPU budget of hundreds to
    # a few thousand steps it learns the demonstrations where the published epsilon
    # prediction stays near chance (docs/bench.md); the paper scale keeps epsilon
    # spatial-softmax keypoints: on open_box, DP with them completed 19/20 after 1500 steps
    # where the same DP with global average pooling completed 6/20 (docs/bench.md)
    # (each policy setting a PolicyPatch: typed pairs in code, KEY=VALUE texts in --set and in
    # bench_config.json)
    policy_overrides: PolicyPatch = CPU_POLICY
    # policy settings for the tactile methods only (every one of them alike, so that the
    # encoders are compared on equal terms)
    tactile_overrides: PolicyPatch = PolicyPatch()
    # policy settings per task, for every method on it alike (sort's episode clock in `small`)
    task_overrides: dict[str, PolicyPatch] = field(default_factory=dict)
    # evaluation
    eval_seed: int = 100_000  # held-out seeds: eval_seed, eval_seed + 1, ... (demos use seed, seed + 1, ...)
    eval_episodes: int = 50  # per training seed; Fisher power to tell 78 % from 53 %: 69 % at 50, >99 % at 150 (3 seeds)
    eval_step_limit: Optional[int] = None  # None: the task's own limit
    success_hold_steps: int = 10  # an episode ends early once success has held this many steps
    generalisation_tasks: tuple = ("open_box", "sort")
    generalisation_methods: tuple = ("ours",)
    generalisation_episodes: int = 4
    gif_episodes: int = 1  # rollouts saved as GIFs per (task, method)
    # jobs run at once, each in its own process (bench/schedule.py), with `threads` torch
    # threads each: at batch 32 a second thread adds little, a second job nearly doubles the work.
    # On ray or slurm (`executor`), the jobs in flight at once: the cluster's size, not a core count
    workers: int = 2
    threads: int = 1
    executor: ExecutorConfig = field(default_factory=ExecutorConfig)

    def to_dict(self) -> dict:
        return to_plain(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    def validate(self) -> None:
        from tacdex.sim.tasks import TASK_NAMES

        for t in self.tasks + self.generalisation_tasks:
            if t not in TASK_NAMES:
                raise ValueError(f"unknown task {t!r}; choose from {', '.join(TASK_NAMES)}")
        for m in self.methods + self.generalisation_methods:
            if m not in method_names(trained=True):
                raise ValueError(f"unknown method {m!r}; choose from {', '.join(method_names(trained=True))}")
        for b in self.baselines:
            if b not in method_names("baseline"):
                raise ValueError(f"unknown baseline {b!r}; choose from {', '.join(method_names('baseline'))}")
        if not self.train_seeds or len(set(self.train_seeds)) != len(self.train_seeds):
            raise ValueError(f"train_seeds must be distinct and at least one, got {self.train_seeds}")
        for a in self.eval_ablations:
            if a not in EVAL_ABLATIONS:
                raise ValueError(f"unknown evaluation-time ablation {a!r}; choose from {', '.join(EVAL_ABLATIONS)}")
        if self.eval_ablations and "ours" not in self.methods:
            raise ValueError("evaluation-time ablations apply to `ours`: add it to --methods or pass --ablations ''")
        missing = [m for m in self.generalisation_methods if m not in self.methods]
        if missing and self.generalisation_episodes > 0:
            raise ValueError(f"generalisation methods {missing} are not among the trained methods")
        if self.pretrain_data not in PRETRAIN_DATA:
            raise ValueError(f"pretrain_data must be one of {', '.join(PRETRAIN_DATA)}, got {self.pretrain_data!r}")
        if self.demo_noise_m < 0 or self.demo_noise_tau_s <= 0:
            raise ValueError(f"demo_noise_m must be >= 0 and demo_noise_tau_s > 0, got {self.demo_noise_m}, {self.demo_noise_tau_s}")
        for name in ("play_episodes", "demos", "train_steps", "train_batch", "pretrain_steps", "eval_episodes", "workers", "threads"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        # an entry for a task this run does not have is kept (a scale's sort settings on an
        # open_box run), one for a task that does not exist is refused (a misspelling)
        for t, over in self.task_overrides.items():
            if t not in TASK_NAMES or not isinstance(over, (tuple, list)):
                raise ValueError(f"task_overrides: {t!r}: {over!r} (needs a task name and a tuple of policy settings)")
        for t, n in self.demos_by_task.items():
            if t not in TASK_NAMES or int(n) < 1:
                raise ValueError(f"demos_by_task: {t!r}: {n} (needs a task name and at least 1 demonstration)")
        if self.eval_seed < self.seed + 10 * max([self.demos, *self.demos_by_task.values()]):
            raise ValueError(f"eval_seed {self.eval_seed} may overlap the demonstration seeds (from {self.seed}); held-out seeds must be disjoint")
        self.executor.validate()
        self._check_policy_settings()

    def _check_policy_settings(self) -> None:
        """Read every policy setting this config holds now rather than when the job that uses
        it starts, which may be an hour into the run: each tuple on its own against
        PolicyConfig's keys and types (so a misspelt key is refused even where no job reads
        it), then each training job's whole list as `policy_settings` gives it, validated."""
        from tacdex.policy import method_config

        for name in ("policy_overrides", "tactile_overrides", "task_overrides"):  # texts given past set_key (replace)
            typed_value(BenchConfig, name, getattr(self, name))
        for task in self.tasks:
            for method in self.trained_methods():
                try:
                    method_config(method, self.policy_settings(task, method, self.train_seeds[0]))
                except ValueError as err:
                    raise ValueError(f"the policy settings of {task}/{method}: {err}") from err

    def job_resources(self) -> dict[str, Resources]:
        """What a job of each kind is given on a cluster: `threads` CPUs for the learning kinds
        (one for a simulation: demonstrations and evaluations), `executor.gpus` GPUs for them
        where asked, and the kind's `executor.memory_gb`."""
        learn = {k: k in GPU_KINDS for k in JOB_KINDS}
        return {k: Resources(cpus=self.threads if learn[k] else 1, gpus=self.executor.gpus if learn[k] else 0,
                             memory_gb=float(self.executor.memory_gb[k])) for k in JOB_KINDS}

    def in_process(self) -> bool:
        """Whether the jobs run in this process (one local worker): their output stays on the terminal."""
        return self.executor.name == "local" and self.workers <= 1

    def policy_settings(self, task: str, method: str, train_seed: int) -> PolicyPatch:
        """The settings of the policy that `method` trains on `task`, in the order they apply:
        the scale's, the run's size and seed, the tactile methods' and the task's."""
        settings = PolicyPatch(*self.policy_overrides, ("train.num_steps", self.train_steps), ("train.batch_size", self.train_batch),
                               ("train.threads", self.threads), ("train.seed", train_seed))
        if METHODS[method].encoder is not None:  # a tactile method
            settings += self.tactile_overrides
        return settings + self.task_overrides.get(task, ())

    def demos_of(self, task: str) -> int:
        return int(self.demos_by_task.get(task, self.demos))

    def demo_noise_of(self, task: str):
        """The DART noise (`ActionNoise`) of `task`'s demonstrations, or None."""
        from tacdex.sim.tasks import task_class
        from tacdex.sim.tasks.base import ActionNoise

        own = task_class(task).demo_noise if self.task_demo_noise else None
        if own is not None:
            return own
        return ActionNoise(self.demo_noise_m, self.demo_noise_tau_s) if self.demo_noise_m > 0 else None

    def trained_methods(self) -> list[str]:
        """The methods and the policy baselines that are trained (the replay row is not)."""
        return list(self.methods) + [b for b in self.baselines if METHODS[b].trained and b not in self.methods]

    def seeds_of(self, method: str) -> tuple:
        return tuple(self.train_seeds) if method in self.seeded_methods else tuple(self.train_seeds[:1])

    def pretrainings(self) -> list[Pretraining]:
        """The pretraining runs the chosen methods need, one record per run (methods that share
        one, as ours and ours-load do, share its run)."""
        needed = []
        for m in self.methods:
            p = METHODS[m].pretraining
            if p is None or (p.objective == "byol" and self.byol_steps <= 0):
                continue
            if p.name not in {q.name for q in needed}:
                needed.append(p)
        return needed


SCALES: dict[str, BenchConfig] = {
    "tiny": BenchConfig(
        scale="tiny", tasks=("flip",), methods=("ours", "dp"), train_seeds=(0, 1), play_episodes=2, play_steps=40, pretrain_steps=3,
        pretrain_batch=16, byol_steps=0, demos=2, train_steps=3, train_batch=4,
        policy_overrides=PolicyPatch(("vision.widths", (8, 16, 16, 32)), ("unet.down_dims", (16, 32, 64)), ("train.lr_warmup_steps", 1),
                                     ("train.checkpoint_every", 3), ("diffusion.num_inference_steps", 2)),
        eval_episodes=2, eval_step_limit=12, generalisation_tasks=("flip",), generalisation_episodes=1, threads=1,
        tactile_overrides=PolicyPatch(("tactile.net_force_frames", 2)),
        executor=ExecutorConfig(memory_gb={k: 0.5 for k in JOB_KINDS})),  # small reservations: a Ray started here fits two
    # make demo: the perception task, vision DP beside the three baseline rows; no tactile
    # method, so no play data or pretraining (the tiny bench in the tests covers those)
    "demo": BenchConfig(
        scale="demo", tasks=("open_box",), methods=("dp",), eval_ablations=(), train_seeds=(0,), byol_steps=0, demos=60,
        train_steps=1000, eval_episodes=20, generalisation_tasks=(), generalisation_methods=(), generalisation_episodes=0),
    # DART noise: without it the privileged policy on sort drifted and followed its drift to the
    # wrong zone (15/30); with 1 cm it completed 28/30 (docs/bench.md, session 5)
    # sort: 1000 demonstrations with its sideways window (Task.demo_noise): with them every
    # failure of ours was the touch decision itself, none a missed zone (results/sort-ydart);
    # the decision needs ~8000 steps, which Table I cannot afford here (results/sort-budget)
    # the episode clock on sort, for every method: the expert pauses to weigh, and two frames
    # cannot tell how long a pause has lasted (results/sort-clock); ours' 149/150 had it
    # Table I as published: each tactile method reads touch through its own encoder only. The
    # hand-computed vertical load that decides sort (load.z) is the labelled rows `ours-load`
    # and `proprio-load` (--methods ...,ours-load --set "baselines=(...,'proprio-load')");
    # results/small was made when every tactile method also read it (its README's command)
    # Table I and the three baseline rows with one training seed each: what fits 2 hours on 2
    # cores. Table II and the extra training seeds of ours and DP are a second run into the
    # same directory, which adds its cells to the tables (docs/bench.md gives the command)
    # Every tactile method alike (session 24, results/sort-table1): its encoder pretrained on
    # the task's own demonstrations (3000 steps), frozen, its output whitened, and read beside
    # its mean over the last 8 frames. On sort ours went from 27/50 (small play pretraining,
    # one frame, one seed) to 109/150 over 3 seeds (64-86 % a seed) with this, DP 72/150; the
    # window reads the weight, the frame beside it keeps the grasp timed by the contact's onset
    "small": BenchConfig(methods=MAIN_METHODS, train_seeds=(0,), demo_noise_m=0.01, demos_by_task={"sort": 1000},
                         task_overrides={"sort": PolicyPatch(("clock_steps", -1))}, pretrain_data="demos", pretrain_steps=3000,
                         byol_steps=3000, tactile_overrides=TABLE_I_TACTILE),
    "paper": BenchConfig(
        scale="paper", tasks=("open_box", "reorient", "flip", "assembly"), play_episodes=400, play_steps=400,
        pretrain_steps=20000, pretrain_batch=512, byol_steps=2000, byol_batch=256, demos=100, train_steps=50000,
        train_batch=64, policy_overrides=PolicyPatch(), eval_episodes=20, generalisation_methods=MAIN_METHODS,
        generalisation_episodes=10, workers=2, threads=8),  # two jobs share the GPU and 16 cores
}


def make_config(scale: str, overrides: dict[str, Any] | None = None, sets: list[str] | None = None) -> BenchConfig:
    """The scale's config with `overrides` (field -> value) and then `sets` ("field=value", the
    grammar of every command: `tacdex.config_overrides`) applied."""
    if scale not in SCALES:
        raise ValueError(f"unknown scale {scale!r}; choose from {', '.join(SCALES)}")
    cfg = copy.deepcopy(SCALES[scale])
    for key, value in (overrides or {}).items():
        set_key(cfg, key, value)
    cfg = apply_overrides(cfg, sets or [])
    cfg.validate()
    return cfg


__all__ = ["ABLATION_METHODS", "BenchConfig", "EVAL_ABLATIONS", "ExecutorConfig", "JOB_KINDS", "MAIN_METHODS", "SCALES", "make_config"]
