"""Expert and policy, side by side on the same seeds of a touch task, around the decision:
what the policy's net-force input reads, where the block is, and where the wrist is sent,
step by step, split by the hidden class.

A policy that reads touch on demonstrations and not in closed loop may not be ignoring the
input: its own rollouts may present the weight later, weaker or not at all (a slower lift,
a slipping grasp), so that at the step the demonstrations decide, a heavy block still
reads light. This script shows whether that happens.

    python -m tacdex.experiments.decision_trace --policy out/s10/ours_frz_8k --task sort --episodes 16 \\
        --out results/sort-budget/decision_trace_ours_frz_8k.json

At a few steps the policy also plans a chunk from its history, in both runs: shadowing the
expert (it sees the expert's observations, a noise-free demonstration of an unseen seed) and
on its own rollout. The side of that chunk's end says where it would carry to.

Then, shadowing the expert again at one step (`--swap-at`), each block of the policy's
input features (camera, tactile encoder, proprio, net force, clock) is replaced by the same
block of an episode of the other class: the share of plans that move to the donor's side
says which block the decision follows.

The net-force input is computed for both runs with the policy's own window
(`tactile.net_force_frames`) from the logged joints and taxels, so the two columns are the
same quantity. Writes the JSON and a picture beside it.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np


PROBE_STEPS = (36, 40, 44, 48, 52)


def planned_side(policy) -> float:
    """The wrist y at the end of the chunk the policy would plan now."""
    return float(policy.predict_chunk()[-1][1])


def episode(env, seed: int, policy, expert: bool, probe=None) -> dict:
    """One episode acted by the task's expert (the policy shadows it: it sees the same
    observations, its actions are not executed) or by the policy. At PROBE_STEPS the policy
    also plans a chunk from its history; the chunk's last wrist y is kept (the side it would
    carry to). `probe(t, policy)`, if given, is called after every step's `act`."""
    from tacdex.sim.tasks import policy_obs

    obs = env.reset(seed)
    policy.reset(seed)
    script = env.task.expert(env) if expert else None
    rows, planned = [], {}
    for t in range(env.task.step_limit):
        po = policy_obs(obs, env)
        act = np.asarray(policy.act(po), float)
        if t in PROBE_STEPS:
            planned[t] = planned_side(policy)
        if probe is not None:
            probe(t, policy)
        if script is not None:
            try:
                act = np.asarray(next(script), float)
            except StopIteration:
                break
        rows.append((obs["joints"], obs["tactile"], po["privileged"], po["arm_pose"], act))
        obs, done = env.step(act)
        if done:
            break
    result = "success" if env.success() else env.task.failure(env.sim, env.init)
    return {"result": result, "init": env.init, "rows": rows, "planned_y": planned}


def block_swaps(env, policy, seeds: list, step: int) -> dict:
    """Which input block decides: shadowing the expert, at `step` each block of the policy's
    features (both history frames) is replaced by the same block of an episode of the other
    class at the same step, and the planned side is compared with the unchanged plan.
    Returns per block the share of episodes whose plan lands on the donor's side."""
    taken = {}

    def grab(t, pol):
        if t == step:
            pol._encode(list(pol.history))
            taken["features"] = [f["features"].clone() for f in pol.history]

    feats, heavy = {}, {}
    for s in seeds:
        heavy[s] = bool(episode(env, s, policy, expert=True, probe=grab)["init"]["heavy"])
        feats[s] = taken.pop("features")
    heavies = [s for s in seeds if heavy[s]]
    lights = [s for s in seeds if not heavy[s]]
    donors = {s: (lights if heavy[s] else heavies)[i % len(lights if heavy[s] else heavies)] for i, s in enumerate(seeds)}
    blocks = policy.model.obs_encoder.feature_blocks() + [("all", slice(None))]
    flips = {name: [] for name, _ in blocks}
    for s in seeds:
        def swap(t, pol, s=s):
            if t != step:
                return
            frames = list(pol.history)
            base = planned_side(pol) - float(frames[-1]["proprio"][1])
            for name, sl in blocks:
                kept = [f["features"].clone() for f in frames]
                for f, d in zip(frames, feats[donors[s]]):
                    x = f["features"].clone()  # (a normal tensor: the cached one is an inference tensor)
                    x[sl] = d[sl]
                    f["features"] = x
                moved = planned_side(pol) - float(frames[-1]["proprio"][1])
                flips[name].append(bool(np.sign(moved) == (-1 if heavy[s] else 1)))
                for f, k in zip(frames, kept):
                    f["features"] = k
            flips.setdefault("unchanged (right side)", []).append(bool(np.sign(base) == (1 if heavy[s] else -1)))

        episode(env, s, policy, expert=True, probe=swap)
    return {name: round(float(np.mean(v)), 3) for name, v in flips.items()}


def traces(ep: dict, hand, frames: int, names: tuple) -> dict:
    from tacdex.policy import net_force_input

    rows = ep["rows"]
    joints = np.asarray([r[0] for r in rows], float)
    raw = np.asarray([r[1] for r in rows], float)
    arm = np.asarray([r[3] for r in rows], float)
    values = net_force_input.frame_values(hand, joints, raw, arm)
    nf = net_force_input.compress(net_force_input.episode_windowed_mean(values, np.array([len(rows)]), frames))
    priv = np.asarray([r[2] for r in rows], float)
    return {"result": ep["result"], "planned_y": {str(k): v for k, v in ep["planned_y"].items()},
            "net_force_z": nf[:, 2].tolist(), "load_z": nf[:, 6].tolist(), "block_z": priv[:, names.index("block_z")].tolist(),
            "wrist_y": [float(r[3][1]) for r in rows], "command_y": [float(r[4][1]) for r in rows]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", required=True, help="a training run's folder or its policy directory")
    p.add_argument("--task", default="sort")
    p.add_argument("--seed", type=int, default=100_000, help="first evaluation seed")
    p.add_argument("--episodes", type=int, default=16)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--swap-at", type=int, default=44, help="the step of the block-swap probe (0: skip it)")
    p.add_argument("--swap-only", action="store_true", help="only the block-swap probe")
    p.add_argument("--out", required=True)
    a = p.parse_args()

    import torch

    from tacdex.bench.rollout import make_env
    from tacdex.policy.obs_encoder import default_hand
    from tacdex.policy.policy import Policy

    torch.set_num_threads(a.threads)
    policy = Policy.load(a.policy)  # a run directory or its policy directory
    frames = int(policy.cfg.tactile.net_force_frames) or 8
    hand = default_hand()
    env = make_env(a.task, None, None)
    env.image = policy.use_image
    names = env.task.privileged_names
    rows = []
    t0 = time.time()
    for i in range(0 if a.swap_only else a.episodes):
        seed = a.seed + i
        ex = episode(env, seed, policy, expert=True)
        po = episode(env, seed, policy, expert=False)
        heavy = bool(ex["init"]["heavy"])
        rows.append({"seed": seed, "heavy": heavy, "expert": traces(ex, hand, frames, names), "policy": traces(po, hand, frames, names)})
        print(f"[{i + 1}/{a.episodes}] seed {seed} {'heavy' if heavy else 'light'}: expert {ex['result']}, policy {po['result']}; "
              f"planned y (shadowing the expert / own rollout) at 44: {ex['planned_y'].get(44, float('nan')):+.3f} / "
              f"{po['planned_y'].get(44, float('nan')):+.3f} ({time.time() - t0:.0f} s)", flush=True)
    summary = summarise(rows) if rows else {}
    for line in summary.get("lines", []):
        print(line, flush=True)
    if rows:
        picture(rows, a.out.rsplit(".", 1)[0] + ".png", a.policy)
    if a.swap_at:
        print(f"block swap at step {a.swap_at}: two more expert runs per seed", flush=True)
        swaps = block_swaps(env, policy, [a.seed + i for i in range(a.episodes)], a.swap_at)
        summary["block_swap"] = {"step": a.swap_at, "donor_side": swaps}
        print(f"block swap at step {a.swap_at} (share of plans on the donor's side): " + ", ".join(f"{k} {v}" for k, v in swaps.items()))
    with open(a.out, "w") as f:
        json.dump({"policy": a.policy, "task": a.task, "net_force_frames": frames, "summary": summary, "episodes": rows}, f)


def class_mean(rows, who: str, key: str, heavy: bool, n: int) -> np.ndarray:
    xs = [np.asarray(r[who][key][:n]) for r in rows if r["heavy"] == heavy and len(r[who][key]) >= n]
    return np.mean(xs, axis=0) if xs else np.full(n, np.nan)


def summarise(rows) -> dict:
    steps = [32, 36, 40, 44, 48, 52, 56]
    n = max(steps) + 1
    out = {"steps": steps, "lines": []}
    for key in ("net_force_z", "block_z", "command_y"):
        for who in ("expert", "policy"):
            for heavy in (True, False):
                m = class_mean(rows, who, key, heavy, n)
                out[f"{key}/{who}/{'heavy' if heavy else 'light'}"] = [round(float(m[s]), 4) for s in steps]
                out["lines"].append(f"{key:12s} {who:6s} {'heavy' if heavy else 'light'}: "
                                    + " ".join(f"{s}:{m[s]:+.3f}" for s in steps))
    for who in ("expert", "policy"):
        for t in PROBE_STEPS:
            # the side relative to where the wrist is (the carry starts off the centre line)
            right = [np.sign(r[who]["planned_y"][str(t)] - r[who]["wrist_y"][t]) == (1 if r["heavy"] else -1)
                     for r in rows if str(t) in r[who]["planned_y"]]
            out[f"planned_right/{who}/{t}"] = round(float(np.mean(right)), 3) if right else None
        out["lines"].append(f"planned side right, {'shadowing the expert' if who == 'expert' else 'own rollout':20s}: "
                            + " ".join(f"{t}:{out[f'planned_right/{who}/{t}']}" for t in PROBE_STEPS))
    return out


def picture(rows, path: str, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    for ax, key, label in zip(axes, ("net_force_z", "block_z", "command_y"),
                              ("net-force input z (compressed)", "block height (m)", "commanded wrist y (m)")):
        for r in rows:
            for who, style in (("expert", "-"), ("policy", "--")):
                ax.plot(r[who][key], style, color="tab:blue" if r["heavy"] else "tab:orange", alpha=0.35, lw=1)
        ax.set_title(label)
        ax.set_xlabel("episode step")
        ax.set_xlim(20, 80)
    axes[0].plot([], [], "-", color="gray", label="expert")
    axes[0].plot([], [], "--", color="gray", label="policy")
    axes[0].plot([], [], color="tab:blue", label="heavy")
    axes[0].plot([], [], color="tab:orange", label="light")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"expert vs policy on the same seeds: {title}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
