"""Command line interface (typer). ``sparsenav --help`` lists the commands."""

from __future__ import annotations

import importlib

from sparsenav.cli.common import app

# Each module registers its commands on ``app`` / ``bench_app``; a module that is
# not there yet (development) is skipped so the rest of the CLI keeps working.
_COMMAND_MODULES = [
    "sparsenav.cli.data_cmds",      # info, dump-config
    "sparsenav.cli.eval_cmds",      # baseline, eval
    "sparsenav.cli.bench_extractor",  # bench extractor
    "sparsenav.cli.train_cmds",     # train
    "sparsenav.cli.run_cmds",       # run, report
    "sparsenav.cli.experiment_cmds",  # loso, protocol, sweep, demo
    "sparsenav.cli.bench_pipeline",  # bench pipeline
    "sparsenav.cli.bench_motion",   # bench motion
]

for _m in _COMMAND_MODULES:
    try:
        importlib.import_module(_m)
    except ModuleNotFoundError as _e:  # only a missing command module itself is tolerated
        if _e.name != _m:
            raise


def main() -> None:
    app()


__all__ = ["app", "main"]
