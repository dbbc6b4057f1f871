"""sparsenav: trainable visual navigation for compact drones.

Implements "The Model and Training Algorithm of Compact Drone Autonomous Visual
Navigation System": a 4-layer convolutional sparse-coding feature extractor whose
filters are learned by growing sparse-coding neural gas, an orthogonal incremental
ELM for the displacement (dx, dz, yaw), a boosted information-extreme classifier
for 5 turn classes, simulated-annealing fine-tuning of the complex criterion J,
and a geometric ORB odometry as baseline and as partner in corrector mode. The default
model reads motion (dense optical flow over the ground, in units of camera height) and
its default corrector partner is a flow odometry on the same flow.
"""

from sparsenav._jit_cache import drop_stale_caches as _drop_stale_caches

__version__ = "0.1.0"

__all__ = ["__version__"]

# before any kernel module is imported: numba's caches of kernels that call kernels of
# other modules go stale when only the callee's file changes (see sparsenav._jit_cache)
_drop_stale_caches()
