"""Bar chart of `tacdex.experiments.closed_loop` results: success rate with its 95 % (Wilson) interval
per run, labelled, in one PNG.

    python -m tacdex.experiments.plot_closed_loop --out results/sort-dart/sort_dart.png \\
        "clean demos=results/sort-dart/priv_b0.json" "DART demos=results/sort-dart/priv_dart.json"
"""
from __future__ import annotations

import argparse
import json


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", metavar="LABEL=closed_loop.json")
    p.add_argument("--out", required=True)
    p.add_argument("--title", default="")
    a = p.parse_args()

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tacdex.bench.stats import wilson
    from tacdex.runstate import save_figure

    labels, rates, lo, hi = [], [], [], []
    for item in a.runs:
        label, eq, path = item.partition("=")
        if not eq:
            raise SystemExit(f"{item!r} is not LABEL=path")
        r = json.loads(open(path).read())
        low, high = wilson(r["successes"], r["n"])
        labels.append(f"{label}\n{r['successes']}/{r['n']}")
        rates.append(100 * r["successes"] / r["n"])
        lo.append(100 * low)
        hi.append(100 * high)
    fig, ax = plt.subplots(figsize=(1.6 + 1.5 * len(labels), 3.6))
    x = range(len(labels))
    ax.bar(x, rates, color="tab:blue", alpha=0.75)
    # max(0, ...): at 0/n or n/n the Wilson bound equals the rate up to float rounding
    ax.errorbar(x, rates, yerr=[[max(0.0, r - l) for r, l in zip(rates, lo)], [max(0.0, h - r) for r, h in zip(rates, hi)]],
                fmt="none", ecolor="k", capsize=4)
    ax.set_xticks(list(x), labels, fontsize=8)
    ax.set_ylim(0, 100)
    ax.set_ylabel("success % (95 % interval)")
    ax.set_title(a.title, fontsize=9, wrap=True)
    fig.tight_layout()
    save_figure(fig, a.out, dpi=110)
    plt.close(fig)
    print(a.out)


if __name__ == "__main__":
    main()
