"""Dense optical flow between consecutive frames (OpenCV's DIS, Kroeger et al. 2016).

``DenseFlow(cfg)(prev, cur)`` returns the flow ``(h, w, 2)`` float32 in pixels of the
working size. With ``cfg.backward`` (the default) it is the negated flow from ``cur`` back
to ``prev``: the pixel (x, y) of the *current* frame came from about (x - u, y - v) of the
previous one. Under forward motion the scene expands, so every current pixel has its source
inside the previous frame, while forward flow near the bottom and the sides points out of
the image and is under-read (measured, docs/decisions.md "Motion front-end"). Otherwise it
is OpenCV's forward flow, ``cur(x + u, y + v) ~ prev(x, y)``. One DIS instance per ``DenseFlow`` (it keeps
scratch memory between calls; not shared across threads).

The frame size the flow runs at is ``MotionConfig.working_size(width, height)``.
"""

from __future__ import annotations

import cv2
import numpy as np

from sparsenav.config.motion import MotionConfig
from sparsenav.errors import DataError

__all__ = ["DenseFlow", "PRESETS"]

PRESETS = {
    "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
    "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
    "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
}


class DenseFlow:
    """DIS optical flow with the configured preset (see module docstring)."""

    def __init__(self, cfg: MotionConfig | None = None) -> None:
        self.cfg = cfg or MotionConfig()
        self._dis = cv2.DISOpticalFlow_create(PRESETS[self.cfg.preset])
        if self.cfg.finest_scale is not None:
            self._dis.setFinestScale(int(self.cfg.finest_scale))
        if self.cfg.coarsest_scale is not None and hasattr(self._dis, "setCoarsestScale"):
            self._dis.setCoarsestScale(int(self.cfg.coarsest_scale))
        if self.cfg.patch_size is not None:
            self._dis.setPatchSize(int(self.cfg.patch_size))
        if self.cfg.patch_stride is not None:
            self._dis.setPatchStride(int(self.cfg.patch_stride))
        if self.cfg.descent_iterations is not None:
            self._dis.setGradientDescentIterations(int(self.cfg.descent_iterations))
        if self.cfg.refinement_iterations is not None:
            self._dis.setVariationalRefinementIterations(int(self.cfg.refinement_iterations))

    def __call__(self, prev: np.ndarray, cur: np.ndarray) -> np.ndarray:
        a, b = np.asarray(prev), np.asarray(cur)
        if a.shape != b.shape or a.ndim != 2:
            raise DataError(f"Optical flow needs two gray frames of one size, got shapes {a.shape} and {b.shape}.")
        if a.dtype != np.uint8 or b.dtype != np.uint8:
            raise DataError(f"Optical flow needs uint8 frames, got {a.dtype} and {b.dtype}.")
        a, b = np.ascontiguousarray(a), np.ascontiguousarray(b)
        if self.cfg.backward:
            f = self._dis.calc(b, a, None)
            np.negative(f, out=f)
            return f
        return self._dis.calc(a, b, None)
