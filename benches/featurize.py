"""Side-by-side featurisation figures, measured in one run (this machine is noisy):

- `Hand.featurize` frames/s on a 100k-frame batch, all outputs and the canonical features only;
- the cost of one single-frame call from Python;
- pinocchio FK + all frame placements per frame from Python, on the same URDF;
- a stand-in for the official preprocessing: per-frame Python, pinocchio FK + numpy features,
  the shape of the official pipeline. The official code itself is not available here; issue
  16 measured it at 1.42 ms a frame where this stand-in took 0.65, so the stand-in is about
  2.2x faster than the real thing and the ratio against it understates ours;
- the memory floor: numpy writing the same output bytes (fresh and reused arrays).

Run: .venv/bin/python benches/featurize.py [--frames 100000]
"""
from __future__ import annotations

import argparse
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
    args = parser.parse_args()
    hand = tacdex.load_hand()
    n = args.frames
    joints, forces = uniform_frames(hand, n, counts=(-60, 200))
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} (other work on the machine skews figures)")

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

    single = 2000

    def single_calls():
        for i in range(single):
            hand.featurize(joints[i], forces[i])

    t_single = best_of(single_calls, 3) / single

    rows = [
        ("featurize, all outputs (frames/s)", n / t_all),
        ("featurize, canonical only (frames/s)", n / t_canon),
        ("featurize, net force only (frames/s)", n / t_net),
        ("featurize, all outputs into reused buffers (frames/s)", n / t_reuse),
        ("numpy writing the same bytes, fresh array (frames/s)", n / t_fill),
        ("numpy writing the same bytes, reused array (frames/s)", n / t_refill),
    ]
    print(f"\nbatch of {n:,} frames, {out_bytes / n / 1024:.1f} KiB of outputs per frame")
    for name, value in rows:
        print(f"  {name:<52} {value:>14,.0f}")
    print(f"  {'one single-frame call from Python (us)':<52} {t_single * 1e6:>14.1f}")
    # the headline: featurize against the memory floor (1.00 is the floor: writing the output
    # bytes is all the work left)
    print(f"\nfeaturize time / memory floor (numpy writing the same bytes, same run): "
          f"{t_all / t_fill:.2f}x into fresh outputs, {t_reuse / t_refill:.2f}x into reused ones")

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
    print(f"  single-frame call: {t_single * 1e6:.1f} us (target <= 20 us)")
    print(f"  all outputs: {n / t_all:,.0f} frames/s fresh, {n / t_reuse:,.0f} frames/s into reused buffers (target >= 500,000)")


if __name__ == "__main__":
    main()
