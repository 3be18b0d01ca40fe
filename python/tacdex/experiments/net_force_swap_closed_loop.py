"""Does a policy read its net-force input in its own states? The closed-loop swap probe.

`tacdex.experiments.net_force_swap_offline` swaps the input on training windows. This probe swaps it where
the policy actually is: it rolls the policy out on evaluation seeds up to control step
`--at` (sort: just before the expert's decision at step ~45), then samples the next action
chunk three ways with the same noise: with the net force as observed, and with its vertical
component set to the heavy and to the light demonstrations' mean over the weighing (steps
`--window`). It prints, per seed, the wrist's y at that step and the chunk's last commanded
y under each input. A policy that decides by touch moves its carry by about the distance
between the zones (0.26 m) when the input is swapped; one that does not, by almost nothing.

    python -m tacdex.experiments.net_force_swap_closed_loop --policy out/s8/proprio_nfz_clock --data out/exp/sort100_dart.zarr \\
        --seeds 16 --at 40 --out results/sort-clock/swap_proprio_nfz_clock.json --plot results/sort-clock/swap.png
"""
from __future__ import annotations

import argparse
import json

import numpy as np

FORCE_Z = 2  # index of the vertical force in net_force_input.NAMES


def class_means(policy, data: str, window: tuple[int, int], at: int) -> tuple[dict[bool, np.ndarray], np.ndarray]:
    """The compressed net-force input averaged over `window` (episode steps), per class, and
    the demonstrations' measured wrist y at step `at` (5th and 95th percentiles)."""
    from tacdex.data.logs import open_data
    from tacdex.policy import net_force_input

    buf = open_data(data, progress=False)
    nf = net_force_input.buffer_input(buf, policy.cfg.tactile.net_force_frames)
    ends = np.asarray(buf.episode_ends)
    starts = np.r_[0, ends[:-1]]
    heavy = np.asarray(buf["privileged"])[starts, 0] > 0
    means = {h: np.concatenate([nf[s + window[0]:s + window[1]] for s, k in zip(starts, heavy) if k == h]).mean(0)
             for h in (True, False)}
    return means, np.percentile(np.asarray(buf["arm_pose"])[starts + at, 1], [5, 95])


def chunk_end_y(policy, frames: list, force_z, samples: int) -> float:
    """Mean last commanded y of `samples` chunks from `frames`, the vertical force set to `force_z` (None: as observed)."""
    edited = []
    for f in frames:
        g = {k: v for k, v in f.items() if k != "features"}
        if force_z is not None:
            x = g["net_force"].clone()
            x[FORCE_Z] = float(force_z)
            g["net_force"] = x
        edited.append(g)
    ys = []
    for s in range(samples):
        policy.history.clear()
        policy.history.extend(edited)
        policy.generator.manual_seed(s)
        ys.append(float(policy.predict_chunk()[-1, 1]))
    return float(np.mean(ys))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", required=True, help="a policy directory trained with tactile.net_force_frames > 0")
    p.add_argument("--data", required=True, help="its training replay buffer (for the class means)")
    p.add_argument("--task", default="sort")
    p.add_argument("--seeds", type=int, default=16, help="evaluation seeds 100000, 100001, ...")
    p.add_argument("--at", type=int, default=40, help="control step at which the input is swapped")
    p.add_argument("--window", type=int, nargs=2, default=(36, 46), help="episode steps of the weighing (class means)")
    p.add_argument("--samples", type=int, default=4, help="chunks sampled per input (noise seeds 0..n-1)")
    p.add_argument("--out", help="write the rows as JSON")
    p.add_argument("--plot", help="write a PNG")
    a = p.parse_args()

    import torch

    from tacdex.bench.rollout import make_env
    from tacdex.sim.tasks import policy_obs
    from tacdex.policy.policy import Policy

    torch.set_num_threads(1)
    policy = Policy.load(a.policy, jit=False)
    if not policy.cfg.tactile.net_force_frames:
        raise SystemExit(f"{a.policy} does not read the net-force input (tactile.net_force_frames = 0)")
    means, demo_y = class_means(policy, a.data, tuple(a.window), a.at)
    env = make_env(a.task, None, None)
    env.image = policy.use_image
    rows = []
    for seed in range(100_000, 100_000 + a.seeds):
        obs = env.reset(seed)
        policy.reset(seed)
        for _ in range(a.at):
            obs, _ = env.step(np.asarray(policy.act(policy_obs(obs, env)), float))
        po = policy_obs(obs, env)
        policy.act(po)  # the frame at step `at` joins the history
        frames = list(policy.history)
        row = {"seed": seed, "heavy": bool(env.init["heavy"]), "wrist_y": round(float(po["arm_pose"][1]), 4)}
        for label, value in (("observed", None), ("as_heavy", means[True][FORCE_Z]), ("as_light", means[False][FORCE_Z])):
            row[label] = round(chunk_end_y(policy, frames, value, a.samples), 4)
        rows.append(row)
        print(row, flush=True)
    env.sim.close()  # its GL context, before the interpreter tears EGL down
    shift = np.array([r["as_heavy"] - r["as_light"] for r in rows])
    print(f"carry shift heavy - light input: mean {shift.mean():+.4f} m, max |.| {np.abs(shift).max():.4f} m "
          f"(the expert's carries end 0.26 m apart); the demonstrations' wrist y at step {a.at}: "
          f"5-95 % {demo_y[0]:+.3f} to {demo_y[1]:+.3f} m")
    if a.out:
        with open(a.out, "w") as f:
            json.dump({"policy": a.policy, "at": a.at, "window": list(a.window), "demo_wrist_y_5_95": demo_y.tolist(),
                       "rows": rows}, f, indent=1)
    if a.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        for r in rows:
            c = "tab:blue" if r["heavy"] else "tab:orange"
            ax.plot([r["wrist_y"]] * 2, [r["as_light"], r["as_heavy"]], color=c, lw=2)
            ax.plot(r["wrist_y"], r["observed"], "o", color=c, ms=4)
        from tacdex.sim.tasks.sort import ZONE_Y

        ax.axhline(ZONE_Y, color="tab:blue", ls=":", lw=1)
        ax.axhline(-ZONE_Y, color="tab:orange", ls=":", lw=1)
        ax.axvspan(*demo_y, color="0.9", zorder=0)
        ax.set_xlabel(f"wrist y at step {a.at} (m); grey: the demonstrations' 5-95 %")
        ax.set_ylabel("commanded y at the chunk's end (m)")
        ax.set_title("swap the touch input: segment = light mean to heavy mean\n"
                     "(blue: heavy block, orange: light; dotted: the zones' centres)", fontsize=9)
        fig.tight_layout()
        fig.savefig(a.plot, dpi=120)


if __name__ == "__main__":
    main()
