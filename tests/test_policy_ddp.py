"""Data-parallel training under torchrun: 2 CPU processes on gloo keep identical weights and
write one policy."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = r'''
import sys, torch
torch.set_num_threads(1)
import torch.distributed as dist
from tacdex.data.synthetic import synthetic_buffer
from tacdex.policy import method_config, train
out = sys.argv[1]
cfg = method_config("dp", ["train.threads=1", "train.batch_size=4", "train.num_steps=3", "train.checkpoint_every=3",
    "train.lr_warmup_steps=1", "vision.image_size=(32,32)", "vision.crop_size=(28,28)", "vision.widths=(8,16)",
    "vision.feature_dim=16", "unet.down_dims=(16,32)", "unet.diffusion_step_embed_dim=16"])
r = train(cfg, synthetic_buffer(2, 12, image_size=(32, 32)), out, progress=False)
torch.save(r["model"].state_dict(), f"{out}/rank{dist.get_rank()}.pt")
dist.destroy_process_group()
'''


@pytest.mark.slow
def test_ddp_two_processes(tmp_path):
    script = tmp_path / "ddp_train.py"
    script.write_text(SCRIPT)
    torchrun = Path(sys.executable).with_name("torchrun")
    env = dict(os.environ, OMP_NUM_THREADS="1")
    res = subprocess.run([str(torchrun), "--standalone", "--nproc_per_node", "2", str(script), str(tmp_path / "run")],
                         capture_output=True, text=True, timeout=600, env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    import torch

    a = torch.load(tmp_path / "run" / "rank0.pt")
    b = torch.load(tmp_path / "run" / "rank1.pt")
    for k in a:
        assert torch.equal(a[k], b[k]), k
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["world_size"] == 2 and m["step"] == 3
    ck = torch.load(tmp_path / "run" / "latest.pt", weights_only=True)  # every rank's RNG state, in plain types
    assert len(ck["rng"]) == 2 and ck["rng"][0]["numpy"] != ck["rng"][1]["numpy"]
    from tacdex.policy import Policy

    assert Policy.load(tmp_path / "run").cfg.train.num_steps == 3
