"""Data sources and preprocessing: KITTI, EuRoC / TUM-VI, TUM RGB-D, image folders, video files and
live streams, ROS bags, the built-in synthetic flights; calibration, camera heights and attitude
(``measurements``), ``sources.open_source``, and ``preprocess`` (gray, undistort, resize, K1 stacks)."""
