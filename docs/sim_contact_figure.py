"""Makes docs/sim_contact.png: a 3 N sphere press on the simulated index pulp pad, the
camera view, and the 15 taxels' raw counts (normal z and shear x, y) on the pad layout.

    MUJOCO_GL=egl .venv/bin/python docs/sim_contact_figure.py
"""
from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import mujoco
import numpy as np

from tacdex.sim.probe import press
from tacdex.sim.taxels import TaxelConfig


def main(out: Path = Path(__file__).with_name("sim_contact.png")) -> None:
    r = press("index_pulp", 3.0, taxel=6, taxel_config=TaxelConfig(noise_counts=0.4))
    sim, s = r.sim, r.sensor
    # Close-up camera on the pressed pad.
    cam = mujoco.MjvCamera()
    cam.lookat[:] = r.target_world
    cam.distance, cam.azimuth, cam.elevation = 0.12, 150.0, -10.0
    renderer = mujoco.Renderer(sim.model, 320, 320)
    renderer.update_scene(sim.data, camera=cam)
    close_up = renderer.render().copy()
    renderer.close()
    overview = sim.render(width=320, height=320)
    counts = r.counts.reshape(8, 15, 3)[s]
    taxels = sim.layout.taxels[s] * 1000  # mm, sensor frame
    fig, ax = plt.subplots(1, 4, figsize=(16, 4.2))
    ax[0].imshow(overview); ax[0].set_title("diagonal camera"); ax[0].axis("off")
    ax[1].imshow(close_up); ax[1].set_title("3 N sphere press on index_pulp"); ax[1].axis("off")
    sc = ax[2].scatter(taxels[:, 2], taxels[:, 1], c=counts[:, 2], s=500, cmap="magma", vmin=0, vmax=max(1, counts[:, 2].max()), edgecolors="k")
    for (z, y), v in zip(taxels[:, [2, 1]], counts[:, 2]):
        ax[2].text(z, y, str(v), ha="center", va="center", color="c", fontsize=9)
    ax[2].set_title(f"normal counts (sensor z), sum {counts[:, 2].sum()} = {counts[:, 2].sum() * 0.1:.1f} N")
    ax[2].set_xlabel("sensor z (mm)"); ax[2].set_ylabel("sensor y (mm)"); ax[2].set_aspect("equal")
    fig.colorbar(sc, ax=ax[2], fraction=0.05)
    ax[3].bar(np.arange(15) - 0.25, counts[:, 0], 0.25, label="x (shear, int8)")
    ax[3].bar(np.arange(15), counts[:, 1], 0.25, label="y (shear, int8)")
    ax[3].bar(np.arange(15) + 0.25, counts[:, 2], 0.25, label="z (normal, uint8)")
    ax[3].set_xlabel("taxel (layout order)"); ax[3].set_ylabel("raw counts (0.1 N)"); ax[3].legend(); ax[3].set_title("raw counts per taxel")
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    sim.close()
    print(f"wrote {out}: pad force (link axes) {np.round(r.pad_forces[s], 3)} N, counts sum {counts.sum(axis=0)}")


if __name__ == "__main__":
    main()
