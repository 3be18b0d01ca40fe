"""tacdex: 3D tactile representation, force-based pretraining and visuo-tactile policies
for sensorised dexterous hands (an implementation of 3DTacDex)."""
from __future__ import annotations

from pathlib import Path

import tacdex_core
from tacdex_core import Hand, Robot

__all__ = ["Hand", "Robot", "load_hand", "hand_description_path", "ASSETS", "__version__"]
__version__ = tacdex_core.__version__

#: Hand descriptions, URDFs and simulator assets installed with the package.
ASSETS = Path(__file__).resolve().parent / "assets"


def hand_description_path(name_or_path: str | Path = "leap_paxini") -> Path:
    """The description file of a shipped hand (by name) or the given path."""
    candidate = Path(name_or_path)
    if candidate.suffix == ".toml" or candidate.exists():
        if not candidate.is_file():
            raise OSError(f"hand description {candidate} does not exist")
        return candidate
    shipped = ASSETS / "hands" / f"{name_or_path}.toml"
    if not shipped.is_file():
        known = sorted(p.stem for p in (ASSETS / "hands").glob("*.toml"))
        raise ValueError(f"unknown hand {name_or_path!r}: shipped hands are {known}, or pass a .toml path")
    return shipped


def load_hand(name_or_path: str | Path = "leap_paxini", urdf: str | Path | None = None) -> Hand:
    """Load a shipped hand description by name, or a description file by path.

    `urdf` replaces the URDF the description names (e.g. a lab's own calibrated file)."""
    return Hand.from_description(str(hand_description_path(name_or_path)), None if urdf is None else str(urdf))
