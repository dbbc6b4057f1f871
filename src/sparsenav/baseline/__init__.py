"""Geometric baseline: monocular frame-to-frame ORB odometry with a keypoint cap."""

from sparsenav.baseline.config import BaselineConfig
from sparsenav.baseline.orb import OrbOdometry, OrbResult, OrbStep, constant_scale, run_orb, scale_from_gt

__all__ = ["BaselineConfig", "OrbOdometry", "OrbResult", "OrbStep", "constant_scale", "run_orb", "scale_from_gt"]
