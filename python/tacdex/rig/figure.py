"""The rig's data flow as a picture (docs/rig_dataflow.png, docs/rig_walkthrough.md).

    python -m tacdex.rig.figure docs/rig_dataflow.png

Devices -> adapters -> Rig (one clock) -> teleop / expert / policy -> commands -> safety ->
devices, and the Recorder -> MCAP -> train / view / Foxglove. Boxes and arrows only; the
picture is drawn from the lists below, so a renamed class is one edit here.
"""

from __future__ import annotations

import argparse
import sys

from tacdex.runstate import save_figure

# (title, detail lines) per row: the device and its adapter (tacdex.rig), top to bottom
ROWS = [
    (("LEAP hand", "16 Dynamixel servos", "U2D2, 4 Mbaud"),
     ("DynamixelHand", "dynamixel-sdk, Protocol 2.0", "sync read / sync write")),
    (("Arm", "UR / xArm / (JAKA)", "Ethernet"),
     ("UrRtdeArm | XArm", "ur-rtde servoL", "xarm-python-sdk servo")),
    (("Camera", "RealSense / webcam", "USB 3"),
     ("RealSenseCamera", "OpenCVCamera", "ReplayCamera (a log)")),
    (("PaXini GEN2 / GEN3", "8 sensors", "2 serial ports"),
     ("PaxiniTactile", "tacdex_core.PortReader", "(Rust driver)")),
]

BLUE, GREEN, ORANGE, RED, GREY, PURPLE = "#dbe8f6", "#dcefd9", "#fde6c8", "#f8d7d5", "#ececec", "#e8dff2"


def draw(path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

    fig, ax = plt.subplots(figsize=(16, 9.4))
    ax.set_xlim(0, 16)
    ax.set_ylim(0, 9.4)
    ax.axis("off")

    def box(x, y, w, h, lines, color, bold_first=True, size=9.5, edge="#444444", style="-"):
        ax.add_patch(FancyBboxPatch((x, y), w, h, boxstyle="round,pad=0.02,rounding_size=0.12",
                                    fc=color, ec=edge, lw=1.2, ls=style))
        n = len(lines)
        for i, line in enumerate(lines):
            ty = y + h / 2 + (n - 1) / 2 * 0.27 - i * 0.27
            ax.text(x + w / 2, ty, line, ha="center", va="center", fontsize=size if i or not bold_first else size + 1,
                    fontweight="bold" if (i == 0 and bold_first) else "normal")

    def arrow(p0, p1, color="#333333", label=None, label_xy=None, rad=0.0, ls="-", ha="center"):
        ax.add_patch(FancyArrowPatch(p0, p1, arrowstyle="-|>", mutation_scale=14, lw=1.5, color=color,
                                     connectionstyle=f"arc3,rad={rad}", ls=ls, shrinkA=2, shrinkB=2))
        if label:
            lx, ly = label_xy if label_xy else ((p0[0] + p1[0]) / 2, (p0[1] + p1[1]) / 2 + 0.15)
            ax.text(lx, ly, label, ha=ha, va="center", fontsize=8.5, color=color, style="italic")

    def heading(x, text):
        ax.text(x, 9.05, text, ha="center", va="center", fontsize=11, fontweight="bold", color="#333333")

    # columns
    dev_x, dev_w = 0.55, 2.3
    ad_x, ad_w = 3.5, 2.7
    rig_x, rig_w = 7.0, 2.0
    ctl_x, ctl_w = 9.9, 2.7
    rec_x, rec_w = 13.3, 2.4
    row_h, row_y0, row_dy = 1.05, 7.45, 1.45
    heading(dev_x + dev_w / 2, "devices")
    heading(ad_x + ad_w / 2, "adapters (tacdex.rig)")
    heading(rig_x + rig_w / 2, "Rig")
    heading(ctl_x + ctl_w / 2, "what drives it")
    heading(rec_x + rec_w / 2, "the log")

    # the simulator: the same interface, behind the adapters
    sim_y = row_y0 - 3 * row_dy - 1.05
    box(ad_x, sim_y, ad_w, 0.8, ["or SimRig (MuJoCo)", "SimHand, SimArm, SimCamera, SimTactile"],
        GREY, size=8.5, style="--")

    rows_y = []
    for i, (dev, ad) in enumerate(ROWS):
        y = row_y0 - i * row_dy
        rows_y.append(y + row_h / 2)
        box(dev_x, y, dev_w, row_h, list(dev), BLUE, size=8.5)
        box(ad_x, y, ad_w, row_h, list(ad), GREEN, size=8.5)
        arrow((dev_x + dev_w, y + row_h / 2 + 0.18), (ad_x, y + row_h / 2 + 0.18))

    # the rig: one clock, read() of every component
    rig_y0, rig_y1 = sim_y, row_y0 + row_h
    box(rig_x, rig_y0, rig_w, rig_y1 - rig_y0,
        ["Rig", "", "rig.read()", "hand, arm,", "camera, tactile", "", "every stamp:", "one clock", "(t_ns)", "",
         "MonotonicClock", "or SimClock", "", "rig.toml", "names the", "adapters"],
        ORANGE, size=9)
    for y in rows_y:
        arrow((ad_x + ad_w, y + 0.18), (rig_x, y + 0.18), label="read()" if y == rows_y[0] else None,
              label_xy=(ad_x + ad_w + 0.4, y + 0.38))
    arrow((ad_x + ad_w, sim_y + 0.4), (rig_x, sim_y + 0.4), ls="--", color="#777777")

    # what drives it
    ctl = [
        (["tacdex teleop", "keypoints -> LeapRetargeter", "(dex-retargeting) + wrist"], PURPLE),
        (["tacdex collect", "source: expert | replay:", "| TeleopCommands (Python)"], PURPLE),
        (["tacdex deploy", "policy.act(obs)", "(a trained run)"], PURPLE),
    ]
    ctl_ys = []
    for i, (lines, color) in enumerate(ctl):
        y = row_y0 - i * 1.3
        ctl_ys.append(y)
        box(ctl_x, y, ctl_w, 1.0, lines, color, size=8.5)
        arrow((rig_x + rig_w, y + 0.5), (ctl_x, y + 0.5), label="observation" if i == 0 else None,
              label_xy=((rig_x + rig_w + ctl_x) / 2, y + 0.72))

    # commands -> safety -> back to the devices
    cmd_y = ctl_ys[-1] - 1.25
    box(ctl_x, cmd_y, ctl_w, 0.85, ["RigAction", "wrist xyz + wxyz, 16 joint targets"], GREY, size=8.5)
    arrow((ctl_x + ctl_w / 2, ctl_ys[-1]), (ctl_x + ctl_w / 2, cmd_y + 0.85))
    safe_y = cmd_y - 1.55
    box(ctl_x, safe_y, ctl_w, 1.25,
        ["safety (deploy)", "joint limits + speed, wrist speed", "workspace box, watchdog,", "stop key / SIGINT"],
        RED, size=8.5)
    arrow((ctl_x + ctl_w / 2, cmd_y), (ctl_x + ctl_w / 2, safe_y + 1.25))
    lane_y = 0.35
    ax.add_patch(FancyArrowPatch((ctl_x + ctl_w / 2, safe_y), (ctl_x + ctl_w / 2, lane_y), arrowstyle="-",
                                 lw=1.5, color="#b03030", shrinkA=2, shrinkB=0))
    ax.add_patch(FancyArrowPatch((ctl_x + ctl_w / 2, lane_y), (dev_x + dev_w / 2, lane_y), arrowstyle="-",
                                 lw=1.5, color="#b03030", shrinkA=0, shrinkB=0))
    ax.text((dev_x + ctl_x + ctl_w / 2) / 2 + 1.2, lane_y + 0.17,
            "hand.command(q)   arm.command(p, q)   (clipped to the joint limits in every adapter)",
            ha="center", va="center", fontsize=8.5, color="#b03030", style="italic")
    # up the left margin into the hand and the arm (each through its adapter's command())
    lx = 0.2
    ax.add_patch(FancyArrowPatch((dev_x + dev_w / 2, lane_y), (lx, lane_y), arrowstyle="-",
                                 lw=1.5, color="#b03030", shrinkA=0, shrinkB=0))
    ax.add_patch(FancyArrowPatch((lx, lane_y), (lx, rows_y[0] - 0.22), arrowstyle="-",
                                 lw=1.5, color="#b03030", shrinkA=0, shrinkB=0))
    for y in rows_y[:2]:
        arrow((lx, y - 0.22), (dev_x, y - 0.22), color="#b03030")
    ax.text(lx + 0.15, (lane_y + sim_y) / 2 + 0.2, "commands to the hand's servos and the arm,\nwritten by DynamixelHand, UrRtdeArm | XArm\n(SimHand, SimArm on SimRig)",
            ha="left", va="center", fontsize=8.5, color="#b03030", style="italic")

    # the recorder and what reads its logs
    rec_y = row_y0 - 0.35
    box(rec_x, rec_y, rec_w, 1.4, ["Recorder", "tacdex_core (Rust)", "observations + actions", "as sent, one clock"],
        ORANGE, size=8.5)
    mcap_y = rec_y - 1.7
    box(rec_x, mcap_y, rec_w, 1.15, ["MCAP", "episode_NNNN.mcap", "/joint_states /tactile/*", "/camera/* /action"],
        GREY, size=8.5)
    arrow((rec_x + rec_w / 2, rec_y), (rec_x + rec_w / 2, mcap_y + 1.15))
    for i, (lines, color) in enumerate([
            (["tacdex train", "--data OUT"], GREEN),
            (["tacdex view", "(rerun)"], BLUE),
            (["Foxglove", "docs/foxglove.md"], BLUE)]):
        y = mcap_y - 1.25 - i * 1.05
        box(rec_x, y, rec_w, 0.8, lines, color, size=8.5)
    arrow((rec_x + rec_w / 2, mcap_y), (rec_x + rec_w / 2, mcap_y - 0.45))
    # collect and deploy record; train's policy goes to deploy
    arrow((ctl_x + ctl_w, ctl_ys[1] + 0.5), (rec_x, rec_y + 0.5), label="record", rad=0.0,
          label_xy=(12.85, 7.55))
    arrow((ctl_x + ctl_w, ctl_ys[2] + 0.5), (rec_x, rec_y + 0.3), rad=0.0)
    train_y = mcap_y - 1.25
    arrow((rec_x, train_y + 0.4), (ctl_x + ctl_w, ctl_ys[2] + 0.2), color="#2f7d32", rad=-0.25,
          label="policy/", label_xy=(12.95, ctl_ys[2] - 0.55), ha="center")

    fig.tight_layout(pad=0.3)
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tacdex.rig.figure", description=__doc__.split("\n\n")[0])
    p.add_argument("out", nargs="?", default="docs/rig_dataflow.png", help="the PNG to write")
    args = p.parse_args(argv)
    draw(args.out)
    print(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
