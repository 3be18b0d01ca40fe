"""One picture of closed-loop rows: each row's success rate with its 95 % interval, and Fisher's
p against a reference row, from `tacdex.experiments.closed_loop` summaries (closed_loop*.json).

    python -m tacdex.bench.rows_figure --out results/ridge/session21.png --against ours \\
        "ours=out/s21/C1600/closed_loop.json" "DP=out/s21/DP1600/closed_loop.json" ...

A row is LABEL=PATH, or LABEL=PATH,PATH,... to pool runs (training seeds) in one row; the
label is what the row reads (the picture's only legend). `--json` also writes the rows in the
bench's Table I form (`label` the method, `reads` the row's label), which `make demo`'s touch
line reads from `results/ridge/table_I.json`."""
from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

from .stats import fisher_exact, format_p, wilson


@dataclass(frozen=True)
class Row:
    label: str
    successes: int
    n: int
    method: str = ""  # the runs' `--method`
    runs: tuple = ()


def read_row(spec: str) -> Row:
    """LABEL=PATH, or LABEL=PATH,PATH,... for one row over several runs (training seeds):
    their episodes pooled."""
    label, sep, paths = spec.partition("=")
    if not sep or not label or not paths or "" in paths.split(","):
        raise ValueError(f"a row is LABEL=PATH[,PATH...] to closed_loop*.json summaries, got {spec!r}")
    runs = [json.loads(Path(p).read_text()) for p in paths.split(",")]
    methods = sorted({str(d.get("method", "")) for d in runs})
    if len(methods) > 1:
        raise ValueError(f"row {label!r} pools runs of different methods {methods}: one row is one method")
    return Row(label, sum(int(d["successes"]) for d in runs), sum(int(d["n"]) for d in runs), methods[0],
               tuple(paths.split(",")))


def table_json(rows: list[Row]) -> dict:
    """The rows as the bench's Table I (`results.json`'s `table_I`): keyed by method."""
    return {"table_I": [{"label": r.method, "reads": r.label, "successes": r.successes, "n": r.n,
                         "ci95": [round(x, 4) for x in wilson(r.successes, r.n)], "runs": list(r.runs)} for r in rows]}


def plot_rows(rows: list[Row], path: str | Path, title: str, against: str | None = None) -> list[str]:
    """Writes the picture; returns one text line per row (rate, interval, p against `against`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ref = next((r for r in rows if r.label == against), None)
    if against is not None and ref is None:
        raise ValueError(f"--against {against!r} is not among the rows' labels {[r.label for r in rows]}")
    lines, ys = [], range(len(rows))
    fig, ax = plt.subplots(figsize=(12, 0.45 * len(rows) + 1.2))
    for y, r in zip(ys, rows):
        lo, hi = wilson(r.successes, r.n)
        rate = r.successes / r.n
        ax.barh(y, rate * 100, color="tab:orange" if r is ref else "tab:blue", alpha=0.8)
        ax.plot([lo * 100, hi * 100], [y, y], color="black", lw=1.5)
        p = "" if ref is None or r is ref else f", {format_p(fisher_exact(ref.successes, ref.n, r.successes, r.n))}"
        ax.text(101, y, f"{r.successes}/{r.n}{p}", va="center", fontsize=8)
        lines.append(f"{r.label}: {r.successes}/{r.n} ({rate:.0%}, 95 % {lo:.0%}-{hi:.0%}){p}")
    ax.set_yticks(list(ys), [r.label for r in rows], fontsize=8)
    ax.invert_yaxis()
    ax.set_xlim(0, 150)
    ax.set_xticks(range(0, 101, 20))
    ax.set_xlabel("success (%), 95 % interval")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return lines


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("rows", nargs="+", help="LABEL=PATH[,PATH...] to closed_loop*.json summaries (several: pooled)")
    p.add_argument("--out", required=True)
    p.add_argument("--title", default="")
    p.add_argument("--against", help="the label of the row the p-values compare with")
    p.add_argument("--json", help="also write the rows here in the bench's Table I form")
    a = p.parse_args(argv)
    rows = [read_row(s) for s in a.rows]
    for line in plot_rows(rows, a.out, a.title, a.against):
        print(line)
    if a.json:
        Path(a.json).write_text(json.dumps(table_json(rows), indent=1) + "\n")


if __name__ == "__main__":
    main()
