"""Root configuration: one pydantic model per component, nested; loads YAML.

``RootConfig`` is saved beside every output and printed by ``sparsenav dump-config``.
Overrides use dotted keys (``--set extractor.gscng.nu=0.8``); the value is parsed
as YAML (so ``[5,3,1]``, ``true`` and ``1e-3`` work) and validated by the model.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from sparsenav.config.baseline import BaselineConfig
from sparsenav.config.data import AugmentConfig, PreprocessConfig
from sparsenav.config.evaluation import EvalConfig
from sparsenav.config.features import ExtractorConfig, GSCNGConfig
from sparsenav.config.models import ClassifierConfig, ELMConfig, LabelConfig
from sparsenav.config.motion import MotionConfig
from sparsenav.config.runtime import RuntimeConfig
from sparsenav.config.training import AnnealingConfig, CriterionConfig, SweepConfig, TrainingConfig
from sparsenav.errors import UsageError

__all__ = [
    "RootConfig", "load_config", "PRESETS", "MotionConfig", "apply_overrides", "user_sets_key", "PreprocessConfig", "AugmentConfig",
    "ExtractorConfig", "GSCNGConfig", "ELMConfig", "ClassifierConfig", "LabelConfig",
    "AnnealingConfig", "CriterionConfig", "SweepConfig", "TrainingConfig", "BaselineConfig",
    "EvalConfig", "RuntimeConfig",
]


#: named presets: overrides applied on top of the defaults, before a YAML file and ``--set``.
#: ``paper``: the paper's configuration (sparse codes of the 4-layer network, annealing, the ELM of
#: eq. 17 without a penalty, ORB-100 as the corrector's partner, no augmentation); validation is by
#: sequence as everywhere (docs/decisions.md, "Presets").
PRESETS: dict[str, list[str]] = {
    "paper": ["training.features=codes", "training.partner=orb", "augment.mirror=false", "augment.skip=[]",
              "elm.alpha=0", "elm.direct_link=false", "labels.selection=balanced", "training.prior=none"],
}


class RootConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    preprocess: PreprocessConfig = Field(default_factory=PreprocessConfig)
    augment: AugmentConfig = Field(default_factory=AugmentConfig)
    extractor: ExtractorConfig = Field(default_factory=ExtractorConfig)
    motion: MotionConfig = Field(default_factory=MotionConfig)
    elm: ELMConfig = Field(default_factory=ELMConfig)
    classifier: ClassifierConfig = Field(default_factory=ClassifierConfig)
    labels: LabelConfig = Field(default_factory=LabelConfig)
    training: TrainingConfig = Field(default_factory=TrainingConfig)
    baseline: BaselineConfig = Field(default_factory=BaselineConfig)
    evaluation: EvalConfig = Field(default_factory=EvalConfig)
    runtime: RuntimeConfig = Field(default_factory=RuntimeConfig)

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.model_dump(mode="json"), sort_keys=False)


def _format_validation(err: ValidationError, where: str) -> str:
    first = err.errors()[0]
    loc = ".".join(str(p) for p in first["loc"])
    msg = first["msg"]
    if first["type"] == "extra_forbidden":
        msg = "unknown key"
    return f"{where}: {loc}: {msg}."


def apply_overrides(data: dict[str, Any], overrides: Iterable[str]) -> dict[str, Any]:
    """Apply ``section.key=value`` strings to a nested dict (values parsed as YAML)."""
    for item in overrides:
        if "=" not in item:
            raise UsageError(f"--set expects section.key=value, got {item!r}.")
        key, raw = item.split("=", 1)
        parts = [p for p in key.strip().split(".") if p]
        if not parts:
            raise UsageError(f"--set has an empty key in {item!r}.")
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError:
            value = raw
        node = data
        for p in parts[:-1]:
            nxt = node.get(p)
            if not isinstance(nxt, dict):
                raise UsageError(f"--set {key}: unknown configuration section {p!r}.")
            node = nxt
        if parts[-1] not in node:
            raise UsageError(f"--set {key}: unknown configuration key {parts[-1]!r}.")
        node[parts[-1]] = value
    return data


def preset_overrides(preset: str | None) -> list[str]:
    """The overrides of a named preset (``PRESETS``); ``None`` gives none."""
    if preset is None:
        return []
    if preset not in PRESETS:
        raise UsageError(f"Unknown preset {preset!r}; choose one of {', '.join(PRESETS)}.")
    return list(PRESETS[preset])


def load_config(path: str | Path | None = None, overrides: Iterable[str] = (),
                base_overrides: Iterable[str] = (), preset: str | None = None) -> RootConfig:
    """Defaults, then the ``preset`` (``PRESETS``), then ``base_overrides`` (a command's own
    reductions, e.g. the main job's), then the YAML file (if any), then the overrides; validated."""
    data = apply_overrides(RootConfig().model_dump(mode="json"), preset_overrides(preset) + list(base_overrides))
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise UsageError(f"Configuration file {p} does not exist.")
        try:
            loaded = yaml.safe_load(p.read_text(encoding="utf-8")) or {}
        except yaml.YAMLError as e:
            raise UsageError(f"Configuration file {p} is not valid YAML ({e.__class__.__name__}).") from None
        if not isinstance(loaded, dict):
            raise UsageError(f"Configuration file {p} must hold a mapping of sections.")
        try:
            RootConfig.model_validate(loaded)
        except ValidationError as e:
            raise UsageError(_format_validation(e, str(p))) from None
        data = _deep_merge(data, loaded)
    data = apply_overrides(data, list(overrides))
    try:
        return RootConfig.model_validate(data)
    except ValidationError as e:
        raise UsageError(_format_validation(e, "configuration")) from None


def user_sets_key(path: str | Path | None, overrides: Iterable[str], key: str) -> bool:
    """Whether the YAML file at ``path`` or one of the ``--set`` overrides gives ``key``
    (dotted, e.g. ``training.annealing.epochs_max``); call after ``load_config`` validated them."""
    if any(item.split("=", 1)[0].strip() == key for item in overrides):
        return True
    if path is None:
        return False
    node: Any = yaml.safe_load(Path(path).read_text(encoding="utf-8")) or {}
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return False
        node = node[part]
    return True


def _deep_merge(base: dict[str, Any], new: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in new.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = v
    return out
