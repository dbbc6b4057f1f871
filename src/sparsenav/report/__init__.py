"""The Markdown + HTML report that redoes the paper's tables and figures from results folders.

``build_report(runs, out_dir) -> (md_path, html_path)`` reads only the run folders it is
given (and their direct subfolders) and writes ``report.md``, ``report.html`` (one file:
styling inline, figures embedded as data URIs, so it can be mailed or attached) and the
PNGs in ``out_dir/figures``. Every table stands beside the paper's published numbers and
states its segment lengths; a part that is absent is reported as absent, never an error.

Modules, by what a reader looks for:

- ``load``: reading runs (protocol folders, leave-one-sequence-out, sweep, streaming, histories);
- ``tables``: the summary, leave-one-sequence-out, Tables 1-3, per-protocol tables;
- ``verdicts``: "beats" only when t_err and r_err are both lower; training-set results named so;
- ``figures``: Fig. 4-6 and the fold trajectories, with captions computed from the data;
- ``render``: the Markdown and HTML writers and the value formatting;
- ``reference``: the paper's numbers and the reference figures (``docs/reference-figures.md``);
- ``environment``: machine and package versions;
- ``build``: the section order and ``build_report``.
"""

from __future__ import annotations

from sparsenav.report.build import build_report
from sparsenav.report.environment import machine_info, package_versions
from sparsenav.report.load import load_runs
from sparsenav.report.reference import PAPER_TABLE1, PAPER_TABLE2, PAPER_TABLE3

__all__ = ["build_report", "load_runs", "PAPER_TABLE1", "PAPER_TABLE2", "PAPER_TABLE3", "machine_info",
           "package_versions"]
