"""The motion front-end: dense optical flow between consecutive frames (``flow``), its features in
normalised camera coordinates (``features``) and the per-stream state that computes them (``frontend``)."""
