"""sparsenav.runtime: run a trained model on frames as they arrive (see docs/runtime.md).

``Navigator`` (per-frame pipeline, corrector with ORB in parallel, eq. 21-22 pose),
``navigate`` (iterator of ``FrameResult`` over a Sequence or StreamSource),
``run_batch`` (the same on a whole sequence at once), ``write_run_outputs``.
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
