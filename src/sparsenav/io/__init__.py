"""File input/output helpers: atomic writes, pose files."""
