"""sparsenav.runtime: run a trained model on frames as they arrive (see docs/runtime.md).

``Navigator`` (per-frame pipeline, corrector with ORB in parallel, eq. 21-22 pose),
``navigate`` (iterator of ``FrameResult`` over a Sequence or StreamSource),
``run_batch`` (the same on a whole sequence at once). Beside it: ``outputs`` (the run's files),
``mavlink`` (the flight controller's link), ``ros`` (poses for ROS messages).
"""

from sparsenav.runtime.stream import (
    FrameResult,
    JsonLinesWriter,
    Navigator,
    Trajectory,
    navigate,
    run_batch,
    stop_on_signals,
)

__all__ = ["FrameResult", "JsonLinesWriter", "Navigator", "Trajectory", "navigate", "run_batch",
           "stop_on_signals"]
