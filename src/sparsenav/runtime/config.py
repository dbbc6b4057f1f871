"""Configuration of the navigation runtime (``sparsenav.runtime``)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class RuntimeConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    realtime: bool = Field(False, description="pace file sources at their frame rate, dropping frames when behind")
    jsonl: str | None = Field(None, description="write per-frame JSON lines here instead of stdout")
