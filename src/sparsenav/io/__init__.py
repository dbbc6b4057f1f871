"""File input/output helpers: atomic writes, pose files, the line reader of text inputs."""
