"""Side-by-side featurisation figures, measured in one run (this machine is noisy):

- `Hand.featurize` frames/s on a 100k-frame batch, all outputs and the canonical features only;
- the cost of one single-frame call from Python;
- pinocchio FK + all frame placements per frame from Python, on the same URDF;
- a stand-in for the official preprocessing: per-frame Python, pinocchio FK + numpy features,
  the shape of the official pipeline. The official code itself is not available here; issue
  16 measured it at 1.42 ms a frame where this stand-in took 0.65, so the stand-in is about
  2.2x faster than the real thing and the ratio against it understates ours;
- the memory floor: numpy writing the same output bytes (fresh and reused arrays);
- what bounds the batch: its compute rate (featurize into reused buffers that stay in
  cache) against that memory floor;
- one-frame featurize (all outputs and canonical only), with `--old PATH` an older build of
  the extension (a copy of python/tacdex_core/_native.abi3.so) timed alternately with this
  one in the same run. Issue 34 measured 124-133 us (41 us canonical only) when every call
  read /proc/meminfo about ten times, 7.4-7.85 us before that, on a quiet machine.

Every figure is printed beside the CPU's features and the load average.

Run: .venv/bin/python benches/featurize.py [--frames 100000] [--old /path/_native_old.so] [--single-only]
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import time

import numpy as np

import tacdex
from tacdex.pretrain.synthetic import uniform_frames


def best_of(fn, repeats):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def cpu_features() -> str:
    """Model, cores, L3 and the SIMD extensions that matter here, from /proc/cpuinfo and sysfs."""
    model, flags = "unknown CPU", set()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name") and model == "unknown CPU":
                    model = line.split(":", 1)[1].strip()
                elif line.startswith("flags") and not flags:
                    flags = set(line.split(":", 1)[1].split())
    except OSError:
        pass
    wanted = ["avx2", "fma", "avx512f", "avx512_vnni", "avx_vnni", "avx512_bf16", "amx_bf16"]
    simd = [f for f in wanted if f in flags] or ["none of " + "/".join(wanted)]
    l3 = "?"
    try:
        for index in sorted(os.listdir("/sys/devices/system/cpu/cpu0/cache")):
            base = f"/sys/devices/system/cpu/cpu0/cache/{index}"
            with open(f"{base}/level") as f:
                if f.read().strip() == "3":
                    with open(f"{base}/size") as g:
                        l3 = g.read().strip()
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} cores, L3 {l3}, {' '.join(simd)}"


def load_text() -> str:
    return "load average " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def load_old_extension(path: str):
    """An older build of tacdex_core's extension, imported beside this one (its own module
    object: both keep their own state)."""
    spec = importlib.util.spec_from_file_location("tacdex_core_old._native", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def single_frame_figures(hand, joints, forces, old_path: str | None, calls: int = 2000, rounds: int = 5):
    """Microseconds a one-frame call, best of `rounds` rounds of `calls` calls, this build and
    (with `old_path`) the old one alternated round by round, all outputs and canonical only."""
    hands = {"new": hand}
    if old_path:
        old = load_old_extension(old_path)
        hands["old"] = old.Hand.from_description(str(hand.description_path))
    best = {(name, keys): float("inf") for name in hands for keys in ("all", "canonical")}
    for _ in range(rounds):
        for name, h in hands.items():
            for keys, arg in (("all", None), ("canonical", ["canonical"])):
                start = time.perf_counter()
                for i in range(calls):
                    h.featurize(joints[i], forces[i], keys=arg)
                best[name, keys] = min(best[name, keys], (time.perf_counter() - start) / calls)
    print(f"\none-frame featurize from Python, best of {rounds} rounds of {calls:,} calls ({load_text()}; {cpu_features()})")
    for keys in ("all", "canonical"):
        line = f"  {'all outputs' if keys == 'all' else 'canonical only':<16} new {best['new', keys] * 1e6:7.2f} us"
        if "old" in hands:
            line += f"   old {best['old', keys] * 1e6:7.2f} us   old/new {best['old', keys] / best['new', keys]:5.1f}x"
        print(line)
    if "old" not in hands:
        print("  (no --old build given: issue 34 measured 124-133 us all outputs, 41 us canonical only, "
              "on a quiet machine; 7.4-7.85 us before the regression)")
    print(f"  target: all outputs <= 10 us: {'met' if best['new', 'all'] <= 10e-6 else 'NOT met'}")
    return best["new", "all"]


def python_preprocessing(hand, model, data, pin, joints, forces, frame_ids, q_index):
    """Per-frame features the way a Python pipeline computes them."""
    offsets = hand.sensor_offsets.astype(np.float64)
    taxels = hand.taxel_offsets.astype(np.float64)
    canon = hand.canonical_taxels
    swap = np.array([[0, 0, 1], [0, 1, 0], [1, 0, 0]], dtype=np.float64)
    out = []
    for j, f in zip(joints, forces):
        q = pin.neutral(model)
        q[q_index] = j
        pin.framesForwardKinematics(model, data, q)
        base = data.oMf[frame_ids["palm_lower"]].homogeneous
        inv_base = np.linalg.inv(base)
        rows, net = [], np.zeros(3)
        for s, (first, count) in enumerate(hand.sensor_taxels):
            link = inv_base @ data.oMf[frame_ids[hand.sensor_links[s]]].homogeneous
            pose = link @ offsets[s]
            r = pose[:3, :3]
            euler = np.array([np.arctan2(r[2, 1], r[2, 2]), -np.arcsin(np.clip(r[2, 0], -1, 1)), np.arctan2(r[1, 0], r[0, 0])])
            force = f[first : first + count] / 50.0
            net += (link[:3, :3] @ (swap @ force.T)).sum(axis=1)
            for k in range(count):
                rows.append(np.concatenate([pose[:3, 3], euler / np.pi, canon[first + k], force[k]]))
        out.append((np.array(rows), net))
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=100_000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--old", help="an older build of the extension (_native.abi3.so) to time one-frame calls against")
    parser.add_argument("--single-only", action="store_true", help="only the one-frame figures")
    args = parser.parse_args()
    hand = tacdex.load_hand()
    n = args.frames
    joints, forces = uniform_frames(hand, n, counts=(-60, 200))
    print(f"machine: {cpu_features()}; {load_text()} (other work on the machine skews figures)")
    t_single = single_frame_figures(hand, joints, forces, args.old)
    if args.single_only:
        return

    hand.featurize(joints[:1000], forces[:1000])  # warm the thread pool
    t_all = best_of(lambda: hand.featurize(joints, forces), args.repeats)
    t_canon = best_of(lambda: hand.featurize(joints, forces, keys=["canonical"]), args.repeats)
    t_net = best_of(lambda: hand.featurize(joints, forces, keys=["net_force"]), args.repeats)
    reused = hand.featurize(joints, forces)  # buffers written again in place below
    t_reuse = best_of(lambda: hand.featurize(joints, forces, out=reused), args.repeats)
    widths = {k: v.size // n for k, v in reused.items()}
    out_bytes = sum(widths.values()) * 4 * n
    t_fill = best_of(lambda: np.full(out_bytes // 4, 1.0, dtype=np.float32), args.repeats)
    scratch = np.empty(out_bytes // 4, dtype=np.float32)
    t_refill = best_of(lambda: scratch.fill(1.0), args.repeats)

    # Compute alone: into reused buffers small enough to stay in cache (no page faults, no
    # trips to memory), on the same threads.
    cached = min(n, 1024)
    small_out = hand.featurize(joints[:cached], forces[:cached])
    passes = max(1, n // cached // 4)

    def cached_calls():
        for _ in range(passes):
            hand.featurize(joints[:cached], forces[:cached], out=small_out)

    t_compute = best_of(cached_calls, args.repeats) / (passes * cached) * n
    single = 2000

    rows = [
        ("featurize, all outputs (frames/s)", n / t_all),
        ("featurize, canonical only (frames/s)", n / t_canon),
        ("featurize, net force only (frames/s)", n / t_net),
        ("featurize, all outputs into reused buffers (frames/s)", n / t_reuse),
        ("numpy writing the same bytes, fresh array (frames/s)", n / t_fill),
        ("numpy writing the same bytes, reused array (frames/s)", n / t_refill),
        (f"featurize compute alone, {cached} frames in cache (frames/s)", n / t_compute),
    ]
    print(f"\nbatch of {n:,} frames, {out_bytes / n / 1024:.1f} KiB of outputs per frame")
    for name, value in rows:
        print(f"  {name:<52} {value:>14,.0f}")
    print(f"  {'one single-frame call from Python (us)':<52} {t_single * 1e6:>14.1f}")
    # the headline: featurize against the memory floor (1.00 is the floor: writing the output
    # bytes is all the work left)
    print(f"\nfeaturize time / memory floor (numpy writing the same bytes, same run): "
          f"{t_all / t_fill:.2f}x into fresh outputs, {t_reuse / t_refill:.2f}x into reused ones")
    # The bound: the slower of computing the features (in cache) and writing their bytes into
    # fresh memory; the batch cannot beat it.
    bound, t_bound = ("compute", t_compute) if t_compute > t_fill else ("memory", t_fill)
    print(f"what bounds the batch: {bound} ({n / t_bound:,.0f} frames/s: compute alone {n / t_compute:,.0f}, "
          f"numpy's fresh writes {n / t_fill:,.0f}); the batch runs at {n / t_all:,.0f} frames/s, "
          f"{t_all / t_bound:.2f}x the bound (target <= 1.25x) ({load_text()})")
    # When every core is busy computing, the page faults and writes of fresh outputs cannot
    # overlap the compute: they add. This is the rate if they simply add.
    print(f"  compute and numpy's fresh writes added (no overlap): {n / (t_compute + t_fill):,.0f} frames/s "
          f"(the batch runs at {(t_compute + t_fill) / t_all:.2f}x that rate)")

    try:
        import pinocchio as pin
    except ImportError:
        print("\npinocchio is not installed: skipping the comparison")
        return
    urdf = str(tacdex.ASSETS / "hands" / "leap_paxini.urdf")
    model = pin.buildModelFromUrdf(urdf)
    data = model.createData()
    q_index = np.array([model.joints[model.getJointId(name)].idx_q for name in hand.joint_names])
    qs = np.zeros((single, model.nq))
    qs[:, q_index] = joints[:single]

    def pin_fk():
        for q in qs:
            pin.framesForwardKinematics(model, data, q)

    t_pin = best_of(pin_fk, 3) / single
    import tacdex_core

    robot = tacdex_core.Robot.from_urdf(urdf)
    q_ours = np.zeros((n, robot.num_dof))
    q_ours[:, [robot.joint_names.index(name) for name in hand.joint_names]] = joints
    t_ours_fk = best_of(lambda: robot.link_poses(q_ours), 3) / n
    frame_ids = {name: model.getFrameId(name, pin.BODY) for name in set(hand.sensor_links) | {"palm_lower"}}
    py_frames = 200
    t_py = best_of(
        lambda: python_preprocessing(hand, model, data, pin, joints[:py_frames], forces[:py_frames], frame_ids, q_index), 2
    ) / py_frames
    per_frame = t_all / n
    print(f"\npinocchio {pin.__version__} FK + {model.nframes} frame placements, per frame from Python: {t_pin * 1e6:.2f} us")
    print(f"tacdex_core Robot.link_poses, all {len(robot.link_names)} links, batched, per frame: {t_ours_fk * 1e6:.2f} us")
    print(f"stand-in for the official preprocessing (per-frame Python, pinocchio + numpy): {t_py * 1e3:.2f} ms/frame "
          f"({1 / t_py:,.0f} frames/s)")
    print("\nratios (same run)")
    print(f"  featurize per frame / pinocchio FK-only per frame: {per_frame / t_pin:8.3f}   (target <= 1.0)")
    print(f"  tacdex_core FK per frame / pinocchio FK per frame:  {t_ours_fk / t_pin:8.3f}")
    print(f"  featurize throughput / the stand-in preprocessing: {t_py / per_frame:8,.0f}x  (target >= 1,600x)")
    print(f"  single-frame call: {t_single * 1e6:.1f} us (target <= 10 us, issue 34)")
    print(f"  all outputs: {n / t_all:,.0f} frames/s fresh, {n / t_reuse:,.0f} frames/s into reused buffers (target >= 500,000)")


if __name__ == "__main__":
    main()
