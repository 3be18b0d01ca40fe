"""Camera frames as the policy was trained on them. A policy records the image size of its
training data (`cfg.vision.image_size`, (H, W)) and centre-crops `crop_size` out of it; a
RealSense gives 640 x 480, the simulated camera 96 x 96. `FrameFit` makes a camera's frame
the policy's size: the largest centred crop of the policy's aspect, resized (Pillow's area
filter). A change of aspect is warned about once: the crop drops the frame's sides (or top
and bottom), which the training images may have shown."""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Optional

import numpy as np


@dataclass
class FrameFit:
    size: tuple[int, int]  # (H, W) the policy was trained on
    warned: bool = field(default=False, compare=False)

    def __post_init__(self):
        h, w = (int(v) for v in self.size)
        if h <= 0 or w <= 0:
            raise ValueError(f"a policy image size must be positive (H, W), got {self.size}")
        self.size = (h, w)

    def apply(self, color: np.ndarray) -> np.ndarray:
        """(H', W', 3) uint8 -> (H, W, 3) uint8: centre crop to the policy's aspect, then resize."""
        color = np.asarray(color)
        if color.ndim != 3 or color.shape[2] != 3:
            raise ValueError(f"a camera frame must be (H, W, 3), got shape {color.shape}")
        h, w = self.size
        fh, fw = color.shape[:2]
        if (fh, fw) == (h, w):
            return color
        # the largest centred window of aspect w / h
        ch, cw = (fh, round(fh * w / h)) if fw * h > fh * w else (round(fw * h / w), fw)
        if (ch, cw) != (fh, fw):
            if not self.warned:
                self.warned = True
                warnings.warn(f"camera frames {fw}x{fh} (aspect {fw / fh:.2f}) are centre-cropped to {cw}x{ch} for the "
                              f"policy's {w}x{h} (aspect {w / h:.2f}): check that the camera frames what the training "
                              "images did", UserWarning, stacklevel=2)
            top, left = (fh - ch) // 2, (fw - cw) // 2
            color = color[top:top + ch, left:left + cw]
        from PIL import Image

        return np.asarray(Image.fromarray(np.ascontiguousarray(color, dtype=np.uint8)).resize((w, h), Image.BOX))


def frame_fit_for(policy) -> Optional[FrameFit]:
    """The fit for a policy that reads images and records their size; None otherwise."""
    size = getattr(getattr(getattr(policy, "cfg", None), "vision", None), "image_size", None)
    if not getattr(policy, "use_image", False) or size is None:
        return None
    return FrameFit(tuple(size))
