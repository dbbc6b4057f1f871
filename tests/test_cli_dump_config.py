"""``sparsenav dump-config`` documents itself: each key's description (and unit) as a comment, and loads back."""

from __future__ import annotations

import re

import yaml
from pydantic import BaseModel
from typer.testing import CliRunner

from sparsenav.cli import app
from sparsenav.config import RootConfig, load_config

runner = CliRunner()


def _leaf_fields(model: type[BaseModel], prefix: str = ""):
    for name, f in model.model_fields.items():
        ann = f.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            yield from _leaf_fields(ann, f"{prefix}{name}.")
        else:
            yield f"{prefix}{name}", f


def test_every_configuration_key_has_a_description():
    missing = [k for k, f in _leaf_fields(RootConfig) if not (f.description or "").strip()]
    assert not missing, f"fields without description=: {missing}"


def test_dump_config_comments_every_key_and_loads_back(tmp_path):
    res = runner.invoke(app, ["dump-config", "--set", "preprocess.width=64", "--set", "evaluation.lengths=[5,10]"])
    assert res.exit_code == 0, res.output
    text = res.stdout
    lines = text.splitlines()
    # every key line is preceded by a comment line at the same indentation
    for i, ln in enumerate(lines):
        m = re.match(r"^(\s*)([A-Za-z_0-9]+):", ln)
        if m:
            assert i > 0 and lines[i - 1].startswith(m.group(1) + "# "), f"no comment above {ln!r}"
    assert "# output width in pixels" in text
    assert re.search(r"# segment lengths .*\(m\)", text)
    # the same values as the plain dump, and it loads back through --config
    assert yaml.safe_load(text) == load_config(None, ["preprocess.width=64", "evaluation.lengths=[5,10]"]).model_dump(mode="json")
    f = tmp_path / "c.yaml"
    f.write_text(text)
    back = runner.invoke(app, ["dump-config", "--config", str(f)])
    assert back.exit_code == 0, back.output
    assert back.stdout == text
    out = tmp_path / "o.yaml"
    assert runner.invoke(app, ["dump-config", "--config", str(f), "--out", str(out)]).exit_code == 0
    assert out.read_text() == text
