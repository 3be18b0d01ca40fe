"""`tacdex bench`: every method of the paper through the whole pipeline in simulation
(play data, pretraining, demonstrations, policy training, evaluation on held-out seeds),
with the paper's tables. See `pipeline` for the stages and `config` for the scales."""
from .config import SCALES, BenchConfig, make_config
from .pipeline import Bench, run_bench

__all__ = ["SCALES", "Bench", "BenchConfig", "make_config", "run_bench"]
