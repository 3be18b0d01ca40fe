"""The benchmark's tables, in the layout of the paper's: Table I (methods x tasks), Table II
(ablations of the representation and the pretraining), Table III (evaluation-time
ablations: spatial or force information removed), the generalisation test on unseen
objects, and the experts on the same seeds. Markdown (`results.md`), pictures
(`table_*.png`) and everything as JSON (`results.json`)."""
from __future__ import annotations

import json
import os
from pathlib import Path

from ..runstate import atomic_write, atomic_write_json, atomic_write_text, save_figure
from ..policy.methods import METHODS, method_names
from .config import MAIN_METHODS, BenchConfig
from .rollout import pooled
from .stats import fisher_exact, format_p, format_rate, wilson

#: the published success rates (real robot, Table I of the paper), shown beside ours
PAPER_TABLE_I = {n: m.paper for n, m in METHODS.items() if m.paper is not None}


def label_of(row: str) -> str:
    """A row's label in the tables (its name where no method has it)."""
    return METHODS[row].label if row in METHODS else row


def load_results(out: Path) -> tuple[dict, dict]:
    """(task, label) -> the result pooled over training seeds, and (task, method, variant) ->
    result. A pooled result has the summed `successes` and `n`, summed `causes`, and
    `per_seed`: (training seed, successes, n) of each policy."""
    rows: dict = {}
    gen = {}
    ev = out / "eval"
    for f in sorted(ev.glob("*.json")):
        r = json.loads(f.read_text())
        if "job" in r:
            rows.setdefault((r["job"]["task"], r["job"]["label"]), []).append(r)
    main = {key: dict(pooled(rs), per_seed=sorted(((r["job"].get("train_seed"), r["successes"], r["n"]) for r in rs),
                                                  key=lambda x: (x[0] is None, x[0] or 0)))
            for key, rs in rows.items()}
    for f in sorted((ev / "generalisation").glob("*.json")):
        r = json.loads(f.read_text())
        j = r["job"]
        gen[(j["task"], j["label"], j["variant"])] = r
    return main, gen


def cell(r: dict | None, ref: dict | None = None) -> str:
    """Pooled rate with its 95 % interval; the per-seed rates where there are several; and
    Fisher's p against `ref` (ours)."""
    if r is None:
        return "-"
    text = format_rate(r["successes"], r["n"])
    seeds = r.get("per_seed", [])
    if len(seeds) > 1:
        text += " seeds " + "/".join(f"{100 * k / max(n, 1):.0f}" for _, k, n in seeds)
    if ref is not None and ref is not r:
        text += " " + format_p(fisher_exact(r['successes'], r['n'], ref['successes'], ref['n']))
    return text


def rate(r: dict | None) -> float | None:
    return None if r is None else 100.0 * r["successes"] / max(r["n"], 1)


def table(rows: list[str], tasks: list[str], main: dict, reference: dict | None = None, against: str | None = "ours") -> tuple[str, list[dict]]:
    head = "| method | " + " | ".join(tasks) + " | average |" + (" paper (real robot, avg.) |" if reference else "")
    sep = "|---|" + "---|" * (len(tasks) + 1) + ("---|" if reference else "")
    lines, records = [head, sep], []
    for label in rows:
        rs = [main.get((t, label)) for t in tasks]
        if all(r is None for r in rs):
            continue
        got = [r for r in rs if r is not None]
        succ, n = sum(r["successes"] for r in got), sum(r["n"] for r in got)
        avg = format_rate(succ, n)
        ref = f" {reference[label]}% |" if reference and label in reference else (" - |" if reference else "")
        refs = [main.get((t, against)) if against else None for t in tasks]
        lines.append(f"| {label_of(label)} | " + " | ".join(cell(r, q) for r, q in zip(rs, refs)) + f" | {avg} |" + ref)
        per_task = {}
        for t, r, q in zip(tasks, rs, refs):
            if r is None:
                per_task[t] = None
                continue
            lo, hi = wilson(r["successes"], r["n"])
            per_task[t] = {"successes": r["successes"], "n": r["n"], "causes": r["causes"], "ci95": [round(lo, 4), round(hi, 4)],
                           "per_seed": r.get("per_seed", []),
                           "p_vs_" + str(against): (None if q is None or q is r else fisher_exact(r["successes"], r["n"], q["successes"], q["n"]))}
        records.append({"label": label, "per_task": per_task, "successes": succ, "n": n})
    return "\n".join(lines), records


def _cells(rec: dict, tasks: list[str]) -> list[dict | None]:
    # each task's cell, then the row's pooled count (the "average" group)
    return [rec["per_task"][t] for t in tasks] + [rec]


def plot_table(records: list[dict], tasks: list[str], title: str, path: Path, reference: dict | None = None) -> None:
    """One table as a picture: per method and task the success rate as a dot on a pale bar, its
    95 % Wilson interval as an error bar (so a cell of 0 successes still shows how high the rate
    could be), and the paper's published figure as a black diamond where the bench knows one
    (`reference`: Table I's real-robot averages, drawn at "average")."""
    import textwrap

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    if not records:
        return
    groups = tasks + ["average"]
    width = 0.8 / len(records)
    fig_w = max(6.5, 2.0 + 1.4 * len(groups) + 0.3 * len(records))
    fig, ax = plt.subplots(figsize=(fig_w, 4.6))
    cmap = plt.get_cmap("tab10")
    paper_shown = False
    for k, rec in enumerate(records):
        colour = cmap(k % 10)
        x = np.arange(len(groups)) + (k - (len(records) - 1) / 2) * width
        for xi, r in zip(x, _cells(rec, tasks)):
            if r is None:
                continue
            v = 100 * r["successes"] / max(r["n"], 1)
            lo, hi = wilson(r["successes"], r["n"])
            ax.bar(xi, v, width * 0.9, color=colour, alpha=0.3, lw=0)
            # clamped: at 0/n and n/n the interval's end equals the rate up to rounding, and
            # matplotlib refuses a negative error of -1e-14
            ax.errorbar(xi, v, yerr=[[max(0.0, v - 100 * lo)], [max(0.0, 100 * hi - v)]], fmt="o", ms=4, color=colour, capsize=3, lw=1.2)
            ax.annotate(f"{r['successes']}/{r['n']}", (xi, 100 * hi), xytext=(0, 2), textcoords="offset points",
                        ha="center", va="bottom", fontsize=6, color=colour)
        if reference and rec["label"] in reference:
            ax.plot(x[-1], reference[rec["label"]], "D", color="k", mec="w", ms=6, zorder=5,
                    label=None if paper_shown else "paper, real robot (avg.)")
            paper_shown = True
        ax.plot([], [], "o-", color=colour, label=label_of(rec["label"]))  # the legend's entry
    ax.set_xticks(np.arange(len(groups)), groups)
    ax.set_xlim(-0.5, len(groups) - 0.5)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(-4, 110)  # below 0: a dot at 0 % sits clear of the axis
    ax.axhline(0, color="0.6", lw=0.6)
    # wrapped to the figure's width: a long title is never cut at the edges
    key = "dot: success rate; error bar: 95 % Wilson interval; number: successes/episodes"
    ax.set_title("\n".join(textwrap.wrap(title, int(fig_w * 12)) + [key]), fontsize=9, loc="left")
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.09), ncol=2, frameon=False)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def table_titles(scale: str, eval_episodes: int) -> dict[str, str]:
    return {
        "table_I": f"Table I: success on held-out seeds (scale {scale}, {eval_episodes} episodes per cell)",
        "table_II": "Table II: ablations of the representation and the pretraining",
        "table_III": "Table III: ours without spatial or force information (at evaluation; trained without)",
    }


def plot_tables(out: Path, summary: dict, eval_episodes: int) -> list[Path]:
    """table_I/II/III.png in `out` from a results.json summary."""
    titles = table_titles(summary["scale"], eval_episodes)
    paths = []
    for name, title in titles.items():
        path = Path(out) / f"{name}.png"
        plot_table(summary.get(name) or [], summary["tasks"], title, path, PAPER_TABLE_I if name == "table_I" else None)
        if path.exists():
            paths.append(path)
    return paths


def replot(run: str | os.PathLike, dest: str | os.PathLike | None = None) -> list[Path]:
    """Draw a finished run's table pictures again from its results.json (and bench_config.json
    for the episodes per cell): `python -m tacdex.bench.report RUN [--dest DIR]`."""
    run = Path(run)
    if not (run / "results.json").is_file():
        raise FileNotFoundError(f"{run} has no results.json (not a finished `tacdex bench` run or its exported results)")
    summary = json.loads((run / "results.json").read_text())
    config = json.loads((run / "bench_config.json").read_text()) if (run / "bench_config.json").is_file() else {}
    dest = Path(dest) if dest is not None else run
    dest.mkdir(parents=True, exist_ok=True)
    return plot_tables(dest, summary, config.get("eval_episodes", "?"))


def generalisation_table(gen: dict, main: dict) -> tuple[str, list[dict]]:
    if not gen:
        return "", []
    variants = sorted({v for _, _, v in gen})
    lines = ["| task | method | training object | " + " | ".join(variants) + " |"]
    lines.append("|---|---|---|" + "---|" * len(variants))
    records = []
    for task, method in sorted({(t, m) for t, m, _ in gen}):
        cells = [cell(gen.get((task, method, v))) for v in variants]
        lines.append(f"| {task} | {method} | {cell(main.get((task, method)))} | " + " | ".join(cells) + " |")
        records.append({"task": task, "method": method, "training_object": main.get((task, method), {}).get("successes"),
                        "variants": {v: (None if (task, method, v) not in gen else {"successes": gen[(task, method, v)]["successes"],
                                                                                   "n": gen[(task, method, v)]["n"]}) for v in variants}})
    return "\n".join(lines), records


def kind_table(timings: dict, cfg: BenchConfig) -> str:
    """The jobs' time by kind (timings.json's `by_kind`, over every run into the directory) beside
    what a job of that kind is given on a cluster (`BenchConfig.job_resources`)."""
    res = cfg.job_resources()
    lines = ["## Job time by kind", "",
             f"The jobs' own time, measured by the runs into this directory (this one on the {cfg.executor.name} executor); "
             "on a cluster each job is given its kind's CPUs, GPUs and memory.", "",
             "| kind | jobs | minutes | minutes a job | CPUs | GPUs | memory (GB) |", "|---|---|---|---|---|---|---|"]
    kinds = timings.get("by_kind", {})
    for kind, r in res.items():  # every kind of job the bench plans, in the table's order
        if kind in kinds:
            k = kinds[kind]
            lines.append(f"| {kind} | {k['jobs']} | {k['seconds'] / 60:.1f} | {k['seconds'] / max(k['jobs'], 1) / 60:.2f} | "
                         f"{r.cpus} | {r.gpus} | {r.memory_gb:g} |")
    return "\n".join(lines)


def write_report(out: Path, cfg: BenchConfig, experts: dict, timings: dict) -> dict:
    out = Path(out)
    main, gen = load_results(out)
    tasks = list(cfg.tasks)
    # every row with results in the run directory: a second run into it (Table II, more
    # training seeds) adds its rows to the first one's tables
    t1, r1 = table(list(method_names("policy") + method_names("baseline")), tasks, main, PAPER_TABLE_I)
    t2, r2 = table(["ours", *method_names("ablation")], tasks, main)
    t3, r3 = table(["ours", *method_names("evaluation"), *method_names("withheld")], tasks, main)
    tg, rg = generalisation_table(gen, main)
    plot_tables(out, {"scale": cfg.scale, "tasks": tasks, "table_I": r1, "table_II": r2, "table_III": r3}, cfg.eval_episodes)
    exp_line = ", ".join(f"{t} {round(e['success_rate'] * e['episodes'])}/{e['episodes']}" for t, e in experts.items())
    gifs = sorted(p.name for p in (out / "gifs").glob("*.gif")) if (out / "gifs").exists() else []
    md = [
        f"# tacdex bench: scale `{cfg.scale}`",
        "",
        f"Simulated tasks {', '.join(tasks)}; expert demonstrations per task: {', '.join(f'{t} {cfg.demos_of(t)}' for t in tasks)}; policies trained {cfg.train_steps} steps "
        f"at batch {cfg.train_batch}; evaluated on {cfg.eval_episodes} held-out seeds from {cfg.eval_seed} per cell "
        f"(an episode ends at the step limit or once success has held {cfg.success_hold_steps} steps). "
        f"Scripted experts on the same seeds: {exp_line}. Time: {timings.get('wall_s', 0) / 60:.1f} min wall-clock, {timings.get('total_s', 0) / 60:.1f} min of job time "
        f"({cfg.workers} jobs at a time, {cfg.threads} torch thread(s) each; `timings.json` has each job's). "
        "The exact configuration is in `bench_config.json`.",
        "",
        "How to read a cell: successes/episodes (rate, 95 % Wilson interval); `seeds a/b/c` the rates of the policies "
        f"trained with training seeds {', '.join(str(x) for x in cfg.train_seeds)} (pooled in the count) for "
        f"{', '.join(m for m in cfg.seeded_methods if m in cfg.trained_methods()) or 'no method'}; `p` Fisher's exact "
        "two-sided p against ours on the same task (p < 0.05: the difference is unlikely to be chance). The baseline "
        "rows show what a task gives away: a blind replay of one demonstration, proprioception alone, and the "
        "privileged simulator state (object pose, hidden variable) in place of camera and touch.",
        "",
        "## Table I: methods",
        "",
        t1,
        "",
        "## Table II: ablations (canonical representation, pretraining, its two losses)",
        "",
        t2,
        "",
        "## Table III: ours without spatial or force information (evaluation-time ablations; trained without)",
        "",
        t3,
        "",
    ]
    if tg:
        md += ["## Generalisation: unseen objects (colour, shape details, mass, friction, hinge)", "", tg, ""]
    md += [kind_table(timings, cfg), ""]
    md += ["## Failure causes", ""]
    for (task, label), r in sorted(main.items()):
        md.append(f"- {task} / {label}: " + ", ".join(f"{k} {v}" for k, v in sorted(r["causes"].items())))
    if gifs:
        md += ["", "## Rollouts", "", "First evaluation episode of each policy: " + ", ".join(f"`gifs/{g}`" for g in gifs)]
    md.append("")
    atomic_write_text("\n".join(md), out / "results.md")
    summary = {"scale": cfg.scale, "tasks": tasks, "table_I": r1, "table_II": r2, "table_III": r3, "generalisation": rg,
               "experts": {t: {k: v for k, v in e.items() if k != "failed"} for t, e in experts.items()}, "timings": timings}
    atomic_write_json(summary, out / "results.json")
    return summary


def shrink_gif(src: Path, dst: Path, factor: int = 2, every: int = 2) -> None:
    """A lighter copy for the repository: 1/factor the size, every `every`-th frame shown
    `every` times as long (same real-time speed)."""
    from PIL import Image, ImageSequence

    with Image.open(src) as g:
        duration = g.info.get("duration", 100)
        frames = [f.convert("RGB").resize((f.width // factor, f.height // factor), Image.NEAREST)
                  for i, f in enumerate(ImageSequence.Iterator(g)) if i % every == 0]
    atomic_write(dst, lambda tmp: frames[0].save(tmp, format="GIF", save_all=True, append_images=frames[1:],
                                                 duration=duration * every, loop=0))


def export_results(out: str | os.PathLike, dest: str | os.PathLike) -> Path:
    """Copy what a reader needs (tables, pictures, GIFs, per-job results, configuration,
    timings, training curves) from a run directory, without the data and checkpoints."""
    import shutil

    out, dest = Path(out), Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    for name in ("results.md", "results.json", "bench_config.json", "timings.json", "table_I.png", "table_II.png", "table_III.png"):
        if (out / name).exists():
            shutil.copy2(out / name, dest / name)
    if (out / "eval").exists():
        shutil.copytree(out / "eval", dest / "eval", dirs_exist_ok=True)
    for gif in sorted((out / "gifs").glob("*.gif")):
        # the Table I methods' rollouts, at the camera's own resolution (the run keeps 2x)
        if gif.stem.split("_")[-1] in MAIN_METHODS:
            (dest / "gifs").mkdir(exist_ok=True)
            shrink_gif(gif, dest / "gifs" / gif.name)
    for curve in (out / "policies").glob("*/*/loss_curve.png"):
        task, method = curve.parent.parent.name, curve.parent.name
        (dest / "curves").mkdir(exist_ok=True)
        shutil.copy2(curve, dest / "curves" / f"policy_{task}_{method}.png")
    for curve in (out / "pretrain").glob("**/loss_curve.png"):  # pretrain/<name>/ or pretrain/<task>/<name>/
        (dest / "curves").mkdir(exist_ok=True)
        name = "_".join(curve.parent.relative_to(out / "pretrain").parts)
        shutil.copy2(curve, dest / "curves" / f"pretrain_{name}.png")
    return dest


def main(argv: list[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="python -m tacdex.bench.report",
                                description="Draw the table pictures (table_I/II/III.png) of a bench run again from its results.json.")
    p.add_argument("run", help="a `tacdex bench` output directory, or results exported from one (results/<name>)")
    p.add_argument("--dest", default=None, help="directory for the pictures (default: RUN)")
    args = p.parse_args(argv)
    for path in replot(args.run, args.dest):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main())
