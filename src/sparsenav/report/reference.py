"""Numbers the report stands beside this run's: the paper's tables and the reference figures.

Every citation here resolves inside the project: the paper by section, table and
equation (``/work/shared/paper``, section 5 for the results), the reference ORB figures
by ``docs/reference-figures.md``.
"""

from __future__ import annotations

__all__ = ["PAPER_TABLE1", "PAPER_TABLE2", "PAPER_TABLE3", "PAPER_K2_RANGE", "REFERENCE_ORB", "REFERENCE_ORB_DOC",
           "METHOD_NAMES", "METHOD_ORDER", "LEARNED", "PARTNER_INPUT", "SHORT_NAMES"]

# Published numbers (paper section 5, Tables 1-3).
PAPER_TABLE1 = [  # nu, K1, K2, E/Emax, eps_min/eps, Cmin/C, J
    (0.6, 3, 18, 0.083, 0.112, 1.000, 0.009296),
    (0.6, 5, 18, 0.101, 0.188, 0.827, 0.015703),
    (0.6, 7, 18, 0.098, 0.200, 0.705, 0.013818),
    (0.7, 3, 21, 0.28, 0.688, 0.297, 0.057214),
    (0.7, 5, 21, 0.29, 0.756, 0.264, 0.057879),
    (0.7, 7, 21, 0.29, 0.775, 0.238, 0.053491),
    (0.8, 3, 46, 0.39, 0.968, 0.082, 0.030957),
    (0.8, 5, 46, 0.55, 1.000, 0.077, 0.04235),
    (0.8, 7, 46, 0.51, 1.000, 0.072, 0.03672),
]
#: the K2 values of the paper's Table 1 (smallest, largest)
PAPER_K2_RANGE = (min(r[2] for r in PAPER_TABLE1), max(r[2] for r in PAPER_TABLE1))
PAPER_TABLE2 = [  # sequence, model t%, model deg/100m, ORB-100 t%, ORB-100 deg/100m
    ("KITTI-07", 1.57, 2.60, 2.24, 7.56),
    ("KITTI-09", 1.49, 2.12, 1.64, 6.89),
]
PAPER_TABLE3 = [
    ("TUM-outdoors 5", 4.31, 3.60, 6.24, 7.56),
    ("TUM-outdoors 6", 5.42, 3.68, 7.64, 8.11),
    ("TUM-outdoors 7", 4.33, 3.59, 6.44, 7.93),
    ("TUM-outdoors 8", 5.01, 3.61, 7.12, 7.99),
]
#: where the reference ORB figures and how they were measured are written down
REFERENCE_ORB_DOC = "docs/reference-figures.md"
#: ORB figures on ../shared/data measured independently of this code base (see REFERENCE_ORB_DOC)
REFERENCE_ORB = [
    ("07[0:160]", "10-80 m", "17.7 / 51", "8.0 / 22", "1.65 / 1.45"),
    ("07[80:160]", "10-30 m", "13.7 / 37", "2.0 / 13", "1.8 / 2.0"),
    ("00[0:200]", "10-80 m", "27 / 72", "11 / 38", "3.6 / 2.8"),
    ("03[0:400]", "100, 200 m", "46 / 118", "6.3 / 5.1", "0.93 / 0.27"),
]
METHOD_NAMES = {
    "orb100": "ORB-100 (frame-to-frame, GT step scale)",
    "orb100_const": "ORB-100 (constant mean training speed, no GT)",
    "flow_const": "optical flow (constant mean training speed, no GT)",
    "model": "proposed model (standalone)",
    "corrector": "ORB-100 + model corrector",
    "corrector_flow": "optical flow + model corrector",
    "floor": "constant-motion floor",
    "planar_truth": "planar ground truth (the exact planar steps: the lowest error of a planar trajectory)",
}
METHOD_ORDER = ["orb100", "orb100_const", "flow_const", "model", "corrector", "corrector_flow", "floor", "planar_truth"]
#: the learned rows of a protocol
LEARNED = ["model", "corrector", "corrector_flow"]
#: each corrector's own geometric input (the row its gain is measured against)
PARTNER_INPUT = {"corrector": "orb100_const", "corrector_flow": "flow_const"}
#: short column titles for the summary and the per-fold tables
SHORT_NAMES = {"orb100": "ORB-100", "orb100_const": "ORB-100 const", "flow_const": "flow const", "model": "model",
               "corrector": "corrector", "corrector_flow": "flow corrector", "floor": "floor",
               "planar_truth": "planar truth"}
