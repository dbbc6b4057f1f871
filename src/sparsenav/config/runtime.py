"""Configuration of the navigation runtime (``sparsenav.runtime``)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class RuntimeConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    realtime: bool = Field(False, description="pace file sources at their frame rate, dropping frames when behind")
    jsonl: str | None = Field(None, description="write per-frame JSON lines here instead of stdout")
    orb_thread: bool = Field(True, description="corrector mode: run ORB in a worker thread beside preprocessing and the feature extractor")
    threads: int = Field(
        1, ge=0, description="BLAS/numba/OpenCV threads while navigating (per-frame work is small: 1 is fastest); 0 keeps the defaults"
    )
    late_frames: float = Field(
        1.0, ge=0.0, description="realtime: drop a frame when processing is more than this many frame periods late"
    )
