#!/usr/bin/env bash
# Quick start, first command: set up a virtual environment, then run the main job
# (train on the real KITTI frames in ../shared/data or --kitti ROOT, else on synthetic
# flights; evaluate beside the ORB-100 baseline and the constant-motion floor; write
# the report with plots to runs/demo/report/). Extra arguments go to `sparsenav demo`.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/sparsenav ]; then
  "$PY" -m venv .venv
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q -e '.[dask]'
fi
export MPLBACKEND=Agg
exec .venv/bin/sparsenav demo --out runs/demo "$@"
