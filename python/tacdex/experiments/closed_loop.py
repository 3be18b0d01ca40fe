"""One policy configuration trained on a replay buffer and judged in closed loop, without the
whole bench: the quick way to compare two settings (e.g. vision pooling) on the same data.

    python -m tacdex.experiments.closed_loop --task open_box --data out/bench_ob/demos/open_box.zarr \\
        --method dp --out out/vision_ss --steps 1500 --episodes 20 --threads 1 --workers 1 \\
        --set 'vision.widths=(16,32,64)' --set vision.pool=spatial_softmax

Starts from the CPU presets' policy settings (`tacdex.policy.config.CPU_POLICY`, which `--set`
overrides), evaluates with the bench's own evaluation (`tacdex.bench.rollout`: its `EvalJob`s,
workers, step limit and success hold) on its held-out seeds (100000, 100001, ...), and prints
the training time, the success count with its 95 % interval, the failure causes and how far the
policy's normalised inputs left the training range.

Writes into `--out`: the training run (`policy/`, `config.json`, `metrics.json`, ...), one result
record per worker (`eval{i}{tag}.json`, as the bench's `eval/*.json`) and the summary
`closed_loop{tag}.json` (method, task, successes, n, causes, the `--set`s, the jobs), which
`tacdex.experiments.plot_closed_loop` and `tacdex.bench.rows_figure` read. `--eval-only`
evaluates the policy already trained in `--out`.
"""
from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from tacdex.errors import MissingInputError
from tacdex.runstate import atomic_write_json


def main(argv: list[str] | None = None) -> None:
    from tacdex.policy import EVAL_ABLATIONS

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", required=True)
    p.add_argument("--data", required=True, help="replay buffer (zarr) or directory of MCAP demonstrations")
    p.add_argument("--method", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--seed", type=int, default=0, help="training seed")
    p.add_argument("--pretrained", help="tactile encoder checkpoint for the methods that need one")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE")
    p.add_argument("--eval-only", action="store_true")
    p.add_argument("--ablation", choices=EVAL_ABLATIONS,
                   help="evaluate with this evaluation-time ablation (Table III); results go to eval*+ABLATION.json "
                        "and closed_loop+ABLATION.json beside the plain ones")
    p.add_argument("--eval-seed", type=int, help="first evaluation seed (default: the bench's held-out 100000); "
                   "e.g. 0 judges the policy on its own demonstrations' seeds: eval*@0.json, closed_loop@0.json")
    a = p.parse_args(argv)

    from tacdex.bench.config import BenchConfig
    from tacdex.policy.config import CPU_POLICY
    from tacdex.bench.rollout import EvalJob, pooled, run_jobs
    from tacdex.bench.stats import format_rate
    from tacdex.policy import method_config
    from tacdex.policy.train import train

    out = Path(a.out)
    if a.eval_only and not (out / "policy").exists():
        raise MissingInputError(f"--eval-only: {out} holds no trained policy ({out / 'policy'}); train it first, without --eval-only")
    if not a.eval_only:
        overrides = list(CPU_POLICY) + [f"train.checkpoint_every={a.steps}", f"train.num_steps={a.steps}",
                                        f"train.batch_size={a.batch}", f"train.threads={a.threads}", f"train.seed={a.seed}"] + a.set
        cfg = method_config(a.method, overrides, pretrained=a.pretrained)
        r = train(cfg, a.data, out, progress=True)
        print(f"train {a.method}: {r['train_time_s']:.0f} s, {1000 * r['train_time_s'] / a.steps:.0f} ms/step, "
              f"final loss {r['history'][-1][1]:.4f}", flush=True)
    bench = BenchConfig()  # the bench's evaluation settings: held-out seeds, step limit, success hold
    first = bench.eval_seed if a.eval_seed is None else a.eval_seed
    seeds = [first + i for i in range(a.episodes)]
    tag = (f"+{a.ablation}" if a.ablation else "") + (f"@{first}" if a.eval_seed is not None else "")
    label = a.method + tag
    jobs = [EvalJob(task=a.task, label=label, policy=str(out / "policy"), seeds=seeds[i::a.workers], out=str(out / f"eval{i}{tag}.json"),
                    ablation=a.ablation, step_limit=bench.eval_step_limit, success_hold_steps=bench.success_hold_steps)
            for i in range(a.workers)]
    t0 = time.perf_counter()
    res = run_jobs(jobs, a.workers, progress=True)
    total = pooled(res)
    succ, n, causes = total["successes"], total["n"], total["causes"]
    worst = [e["ranges"].get("max_abs", 0.0) for r in res for e in r["episodes"]]
    print(f"eval {label} on {a.task}: {format_rate(succ, n)}, causes {causes}, {time.perf_counter() - t0:.0f} s; "
          f"largest normalised input per episode: median {np.median(worst):.2f}, max {np.max(worst):.2f}", flush=True)
    summary = {"method": a.method, "ablation": a.ablation, "task": a.task, "successes": succ, "n": n, "causes": causes, "set": a.set, "steps": a.steps,
               "jobs": [asdict(j) for j in jobs]}
    atomic_write_json(summary, out / f"closed_loop{tag}.json")


if __name__ == "__main__":
    main()
