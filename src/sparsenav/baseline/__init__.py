"""Geometric baseline: monocular frame-to-frame ORB odometry with a keypoint cap.

The ORB classes are loaded on first use, so that importing the configuration does not
load OpenCV into the core modules.
"""

from sparsenav.baseline.config import BaselineConfig

__all__ = ["BaselineConfig", "OrbOdometry", "OrbResult", "OrbStep", "constant_scale", "run_orb", "scale_from_gt"]


def __getattr__(name: str):
    if name in __all__:
        from sparsenav.baseline import orb

        return getattr(orb, name)
    raise AttributeError(f"module 'sparsenav.baseline' has no attribute {name!r}")
