"""The statistics a success table needs to say anything: intervals and a test.

With a few dozen episodes per cell, a success rate is an estimate with a wide interval
(0/8 is anywhere in [0 %, 37 %]), and two cells differ only when a test says so. Wilson's
score interval behaves at 0 and n (where the normal approximation gives empty or negative
intervals), and Fisher's exact test needs no large-sample assumption.
"""
from __future__ import annotations

from math import comb, sqrt

Z95 = 1.959963984540054


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval (default 95 %) of a success rate k/n, as fractions."""
    if n <= 0:
        return 0.0, 1.0
    if not 0 <= k <= n:
        raise ValueError(f"successes {k} outside 0..{n}")
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, mid - half), min(1.0, mid + half)


def fisher_exact(k1: int, n1: int, k2: int, n2: int) -> float:
    """Two-sided p of Fisher's exact test for k1/n1 against k2/n2 successes: the probability,
    under equal rates and fixed margins, of a table at most as likely as the one observed."""
    if n1 <= 0 or n2 <= 0:
        return 1.0
    total, succ = n1 + n2, k1 + k2
    lo, hi = max(0, succ - n2), min(succ, n1)
    denom = comb(total, succ)

    def prob(a: int) -> float:
        return comb(n1, a) * comb(n2, succ - a) / denom

    observed = prob(k1)
    p = sum(q for q in (prob(a) for a in range(lo, hi + 1)) if q <= observed * (1 + 1e-9))
    return min(1.0, p)


def power_two_proportions(p1: float, p2: float, n: int, alpha: float = 0.05, trials: int = 2000, seed: int = 0) -> float:
    """Monte-Carlo power of the two-sided Fisher test at level `alpha` to tell rates p1 and p2
    apart with n episodes each (for planning how many episodes a cell needs)."""
    import numpy as np

    rng = np.random.default_rng(seed)
    a, b = rng.binomial(n, p1, trials), rng.binomial(n, p2, trials)
    return float(np.mean([fisher_exact(int(x), n, int(y), n) < alpha for x, y in zip(a, b)]))


def format_rate(k: int, n: int) -> str:
    """'41/50 (82 %, 69-90)': count, rate and 95 % interval in percent."""
    lo, hi = wilson(k, n)
    return f"{k}/{n} ({100 * k / max(n, 1):.0f}%, {100 * lo:.0f}-{100 * hi:.0f})"


def format_p(p: float) -> str:
    """'p<0.001', 'p=0.012', 'p=0.47'."""
    return "p<0.001" if p < 0.001 else f"p={p:.3f}" if p < 0.1 else f"p={p:.2f}"
