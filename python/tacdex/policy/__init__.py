"""tacdex.policy: the visuo-tactile diffusion policy (training, inference, the methods).

    from tacdex.policy import Policy, method_config, train
"""
from __future__ import annotations

from .config import PolicyConfig, apply_overrides
from .methods import METHODS, build_model, method_config, method_names
from .obs_encoder import EVAL_ABLATIONS
from .policy import Policy
from .replay_buffer import PolicyDataset, ReplayBuffer, load_mcap_dir, open_data
from .train import train

__all__ = [
    "EVAL_ABLATIONS", "METHODS", "Policy", "PolicyConfig", "PolicyDataset", "ReplayBuffer", "apply_overrides",
    "build_model", "load_mcap_dir", "method_config", "method_names", "open_data", "train",
]
