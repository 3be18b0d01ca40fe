"""`make demo` / `tacdex demo`: load the default hand, featurise a batch of frames, print
throughput and write pictures (the taxel layouts before and after canonicalisation as in
the paper's figure 3, the hand's taxels with their force arrows, the tactile image); then
learning in the simulator at a small scale (`tacdex bench --scale demo`): expert
demonstrations of open_box (the box anywhere in an 18 x 12 cm area), a camera policy (DP)
trained and evaluated on held-out seeds beside the three rows that show what the task
gives away (one demonstration replayed blind, proprioception only, the privileged box
pose), ending with the success table with 95 % intervals, its picture, rollout GIFs and a
summary that says what the numbers mean (also in summary.json)."""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

import tacdex
from tacdex.runstate import atomic_write_json, save_figure


def synthetic_frames(hand, n: int, seed: int = 0):
    """Joint configurations within limits and smooth contact blobs on a few sensors."""
    rng = np.random.default_rng(seed)
    lo, hi = np.array(hand.joint_limits).T
    joints = rng.uniform(lo, lo + 0.6 * (hi - lo), size=(n, hand.num_joints))
    forces = np.zeros((n, hand.num_taxels, 3), dtype=np.int16)
    canon = hand.canonical_taxels
    for i in range(n):
        for s in rng.choice(hand.num_sensors, size=3, replace=False):
            first, count = hand.sensor_taxels[s]
            centre = canon[first + rng.integers(count)]
            weight = np.exp(-np.sum((canon[first : first + count] - centre) ** 2, axis=1) / 0.15)
            normal = rng.uniform(40, 200) * weight
            shear = rng.normal(0, 15, size=2) * weight[:, None]
            forces[i, first : first + count, 2] = np.clip(normal, 0, 255)
            forces[i, first : first + count, :2] = np.clip(shear, -128, 127)
    return joints, forces


def plot_canonicalisation(hand, path: Path):
    import matplotlib.pyplot as plt

    offsets, canon = hand.taxel_offsets * 1000.0, hand.canonical_taxels
    kinds = {}
    for s, kind in enumerate(hand.sensor_types):
        kinds.setdefault(kind, s)
    fig = plt.figure(figsize=(4.2 * len(kinds), 7.5))
    for col, (kind, s) in enumerate(kinds.items()):
        first, count = hand.sensor_taxels[s]
        for row, (points, title, unit) in enumerate(
            [(offsets[first : first + count], "sensor frame", "mm"), (canon[first : first + count], "canonical", "")]
        ):
            ax = fig.add_subplot(2, len(kinds), row * len(kinds) + col + 1, projection="3d")
            ax.scatter(points[:, 0], points[:, 1], points[:, 2], c=np.arange(count), cmap="viridis", s=40)
            for k, p in enumerate(points):
                ax.text(p[0], p[1], p[2], str(k), fontsize=7)
            ax.set_title(f"{kind}: {title}")
            ax.set_xlabel(f"x {unit}")
            ax.set_ylabel(f"y {unit}")
            ax.set_zlabel(f"z {unit}")
            if row == 1:
                ax.set_xlim(-1, 1)
                ax.set_ylim(-1, 1)
                ax.set_zlim(-1, 1)
    fig.suptitle("Taxel layouts before and after canonicalisation (bounding box centred, diagonal 2)")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def plot_hand_forces(hand, features, frame: int, path: Path):
    import matplotlib.pyplot as plt

    xyz = features["taxel_xyz"][frame] * 1000.0
    pose = features["sensor_pose"][frame]
    raw = features["flat_force"][frame].reshape(-1, 3)
    axes = np.asarray(hand.force_axes, dtype=np.float32)  # sensor axes -> link axes, from the description
    arrows = np.zeros_like(raw)
    for s, (first, count) in enumerate(hand.sensor_taxels):
        arrows[first : first + count] = raw[first : first + count] @ axes[s].T @ pose[s, :3, :3].T
    fig = plt.figure(figsize=(8, 7))
    ax = fig.add_subplot(projection="3d")
    magnitude = np.linalg.norm(arrows, axis=1)
    ax.scatter(xyz[:, 0], xyz[:, 1], xyz[:, 2], c=magnitude, cmap="magma_r", s=14, edgecolor="grey", linewidth=0.3)
    scale = 6.0
    ax.quiver(xyz[:, 0], xyz[:, 1], xyz[:, 2], *(arrows * scale).T, color="tab:red", linewidth=0.8)
    net = features["net_force"][frame]
    centre = xyz.mean(axis=0)
    ax.quiver(*centre, *(net * scale * 0.3), color="tab:blue", linewidth=2.5, label="net force (x0.3)")
    for s, name in enumerate(hand.sensor_names):
        p = pose[s, :3, 3] * 1000.0
        ax.text(p[0], p[1], p[2], name, fontsize=7)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    ax.set_box_aspect(np.ptp(xyz, axis=0) + 1e-6)
    ax.set_title(f"{hand.name}: taxels in the {hand.base_link} frame, force arrows (raw/50 x {scale:g})")
    ax.legend(loc="upper left")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def plot_tactile_image(hand, raw_force, path: Path):
    import matplotlib.pyplot as plt

    image = hand.tactile_image(raw_force)
    fig, axes = plt.subplots(1, 3, figsize=(10, 3.6))
    for axis, ax in enumerate(axes):
        if axis < 2:  # shear: signed, so centre the diverging map on zero
            m = float(np.abs(image[axis]).max()) or 1.0
            im = ax.imshow(image[axis], cmap="coolwarm", vmin=-m, vmax=m)
        else:
            im = ax.imshow(image[axis], cmap="magma_r", vmin=0)
        ax.set_title(f"force axis {'xyz'[axis]} (raw/50)")
        fig.colorbar(im, ax=ax, fraction=0.046)
    fig.suptitle("Whole-hand tactile image (T-DEX input): tips on top, pads below; thumb, index, middle, ring")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def run_pipeline(out: Path, seed: int) -> dict:
    """`tacdex bench --scale demo` in `out/bench`, and what its table means."""
    import shutil

    from tacdex.bench import make_config, run_bench
    from tacdex.bench.stats import fisher_exact, format_p, wilson

    bench_dir = out / "bench"
    if bench_dir.exists():  # the demo shows a fresh run, not a resumed one
        shutil.rmtree(bench_dir)
    print("\n[2/2] learning in simulation (tacdex bench --scale demo): open_box demonstrations, a camera policy "
          "and three baseline rows trained and evaluated on held-out seeds ...", flush=True)
    summary = run_bench(make_config("demo", {"seed": seed}), bench_dir)
    print("\n" + (bench_dir / "results.md").read_text())
    rows = {r["label"]: r for r in summary["table_I"]}
    t1 = {}
    for label, r in rows.items():
        lo, hi = wilson(r["successes"], r["n"])
        t1[label] = f"{r['successes']}/{r['n']} (95% interval {100 * lo:.0f}-{100 * hi:.0f}%)"
    verdict = []
    dp, proprio = rows.get("dp"), rows.get("dp-proprio")
    if dp is not None and proprio is not None:
        p = fisher_exact(dp["successes"], dp["n"], proprio["successes"], proprio["n"])
        verdict.append(f"the camera policy {t1['dp']} against proprioception alone {t1['dp-proprio']}: Fisher {format_p(p)}"
                       + (" (the policy uses its camera to find the box)" if p < 0.05 and dp["successes"] > proprio["successes"]
                          else " (no significant difference at this budget)"))
    if "privileged" in t1:
        verdict.append(f"given the true box pose instead of the camera: {t1['privileged']} (what the task allows when perception is solved)")
    if "replay" in t1:
        verdict.append(f"one demonstration replayed blind: {t1['replay']} (what the task gives away without perception)")
    for line in verdict:
        print("  " + line)
    return {"bench_dir": str(bench_dir), "success_table_I": t1, "what_it_means": verdict,
            "bench_pictures": [str(p) for p in sorted(bench_dir.glob("table_*.png"))],
            "rollout_gifs": [str(p) for p in sorted((bench_dir / "gifs").glob("*.gif"))],
            # (the bench runs its jobs two at a time: wall-clock and the sum of the jobs' times)
            "bench_wall_minutes": round(summary["timings"].get("wall_s", 0) / 60, 1),
            "bench_job_minutes": round(summary["timings"].get("total_s", 0) / 60, 1)}


#: the touch task that needs where the contact is (issue 31): ridge's current Table I, pooled over training seeds (`rows_figure --json`; results/ridge/README.md)
TOUCH_RESULT = Path(__file__).resolve().parents[2] / "results" / "ridge" / "table_I.json"


def touch_status(path: Path = TOUCH_RESULT) -> str:
    """What the committed touch bench shows, since the demo trains no tactile policy (a touch
    task's bench takes about half an hour on 2 cores): the best tactile row against DP."""
    from tacdex.bench.stats import fisher_exact, format_p
    from tacdex.policy.methods import METHODS, method_names

    if not path.exists():
        return ("touch: the demo trains no tactile policy; the touch bench's results are in the repository's "
                "results/ridge (not found beside this install)")
    rows: dict = {}
    for r in json.loads(path.read_text())["table_I"]:  # a method's first row is its headline; later ones are variants
        rows.setdefault(r["label"], r)
    tactile = [rows[m] for m in method_names("policy", optional=False) if METHODS[m].encoder is not None and m in rows]
    if "dp" not in rows or not tactile:
        return f"touch: {path} has no DP row or no tactile row to compare"
    dp, best = rows["dp"], max(tactile, key=lambda r: r["successes"] / r["n"])
    p = fisher_exact(best["successes"], best["n"], dp["successes"], dp["n"])
    beats = p < 0.05 and best["successes"] / best["n"] > dp["successes"] / dp["n"]
    cells = ", ".join(f"{r['label']} {r['successes']}/{r['n']}" for r in [*tactile, dp]
                      + [rows[b] for b in method_names("baseline", trained=True, optional=False) if b in rows])
    verdict = (f"{best['label']} beats DP (Fisher {format_p(p)})" if beats
               else f"no tactile encoder beats DP yet (best {best['label']}, Fisher {format_p(p)})")
    return (f"touch (the demo trains no tactile policy; the committed bench on ridge, the task that needs where the "
            f"contact is): {verdict}: {cells}; {path.parent.name} README in results/")


def run(out: Path, frames: int = 100_000, seed: int = 0, pipeline: bool = True) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    out.mkdir(parents=True, exist_ok=True)
    hand = tacdex.load_hand()
    print(f"[1/2] loaded {hand!r}")
    print(f"generating {frames:,} synthetic frames ...", flush=True)
    joints, forces = synthetic_frames(hand, min(frames, 2000), seed)
    reps = int(np.ceil(frames / len(joints)))
    joints = np.tile(joints, (reps, 1))[:frames]
    forces = np.tile(forces, (reps, 1, 1))[:frames]
    hand.featurize(joints[:256], forces[:256])
    start = time.perf_counter()
    features = hand.featurize(joints, forces)
    elapsed = time.perf_counter() - start
    rate = frames / elapsed
    print(f"featurized {frames:,} frames (all outputs) in {elapsed * 1e3:.0f} ms: {rate:,.0f} frames/s")
    for key, value in features.items():
        print(f"  {key:<17} {str(value.shape):<18} {value.dtype}")
    busiest = int(np.argmax(np.abs(features["net_force"]).sum(axis=1)[:2000]))
    pictures = {
        "canonicalisation": out / "canonicalisation.png",
        "hand_forces": out / "hand_forces.png",
        "tactile_image": out / "tactile_image.png",
    }
    plot_canonicalisation(hand, pictures["canonicalisation"])
    plot_hand_forces(hand, features, busiest, pictures["hand_forces"])
    plot_tactile_image(hand, forces[busiest : busiest + 1][0], pictures["tactile_image"])
    summary = {
        "hand": hand.name,
        "frames": frames,
        "featurize_frames_per_s": round(rate),
        "net_force_example": features["net_force"][busiest].round(3).tolist(),
        "pictures": {k: str(v) for k, v in pictures.items()},
    }
    if pipeline:
        summary.update(run_pipeline(out, seed))
    summary["touch"] = touch_status()
    atomic_write_json(summary, out / "summary.json")
    print("\nsummary")
    for key, value in summary.items():
        print(f"  {key}: {value}")
    return summary


def add_commands(subparsers) -> None:
    parser = subparsers.add_parser("demo", help="featurise a batch and draw the taxel layout and forces")
    parser.add_argument("--out", type=Path, default=Path("out/demo"))
    parser.add_argument("--frames", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--features-only", action="store_true", help="skip the simulated pipeline (play data, pretraining, policies)")
    parser.set_defaults(func=lambda args: run(args.out, args.frames, args.seed, not args.features_only) and 0)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tacdex.demo", description=__doc__)
    parser.add_argument("--out", type=Path, default=Path("out/demo"))
    parser.add_argument("--frames", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--features-only", action="store_true", help="skip the simulated pipeline (play data, pretraining, policies)")
    args = parser.parse_args(argv)
    run(args.out, args.frames, args.seed, not args.features_only)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
