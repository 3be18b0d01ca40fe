"""tacdex_core: the Rust core of tacdex (kinematics, tactile features, graphs, driver)."""
from ._native import *  # noqa: F401,F403
from ._native import __all__, __version__  # noqa: F401
