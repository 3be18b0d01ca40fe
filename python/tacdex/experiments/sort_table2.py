"""Table II on sort from the closed_loop JSONs: rate, 95 % interval, Fisher p against ours.

    python -m tacdex.experiments.sort_table2        # from the repository's root: reads results/sort-load and results/sort-table2
"""
import argparse
import json

from tacdex.bench.stats import fisher_exact, format_p, format_rate

R = "results/sort-table2/"
OURS = "results/sort-load/ours_load_ft_3k.json"
ROWS = (("ours, training seed 0", "canonical, LF + NF", OURS),
        ("no-CR", "12-D with the raw taxel positions for the canonical xyz, LF + NF", R + "ours_no_cr.json"),
        ("no-pre", "none (encoder trained from scratch with the policy)", R + "ours_no_pre.json"),
        ("no-NF", "canonical, LF only", R + "ours_no_nf.json"),
        ("no-LF", "canonical, NF only", R + "ours_no_lf.json"),
        ("ours, forces zeroed at evaluation (Table III 'force')", "canonical, LF + NF", R + "ours_eval_force.json"),
        ("ours, sensor poses frozen at evaluation (Table III 'spatial')", "canonical, LF + NF", R + "ours_eval_spatial.json"))


def main(argv: list[str] | None = None) -> None:
    argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter).parse_args(argv)
    ours_seeds = [json.load(open(f"results/sort-load/{n}.json")) for n in ("ours_load_ft_3k", "ours_load_ft_3k_s1", "ours_load_ft_3k_s2")]
    k0, n0 = ours_seeds[0]["successes"], ours_seeds[0]["n"]
    K, N = sum(r["successes"] for r in ours_seeds), sum(r["n"] for r in ours_seeds)
    print("| row | pretraining | sort | failures | p vs ours seed 0 | p vs ours, 3 seeds |")
    print("|---|---|---|---|---|---|")
    print(f"| ours, 3 training seeds | canonical, LF + NF | {format_rate(K, N)} | | | |")
    for label, pre, f in ROWS:
        try:
            r = json.load(open(f))
        except FileNotFoundError:
            print(f"| {label} | {pre} | not run | | | |")
            continue
        k, n = r["successes"], r["n"]
        fails = ", ".join(f"{c} {v}" for c, v in sorted(r["causes"].items(), key=lambda x: -x[1]) if c != "success") or "none"
        same = f == OURS
        p0 = "" if same else format_p(fisher_exact(k, n, k0, n0))
        p3 = "" if same else format_p(fisher_exact(k, n, K, N))
        print(f"| {label} | {pre} | {format_rate(k, n)} | {fails} | {p0} | {p3} |")


if __name__ == "__main__":
    main()
