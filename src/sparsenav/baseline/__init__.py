"""Geometric odometry: monocular frame-to-frame ORB with a keypoint cap (``orb``), the flow odometry on
the motion front-end's flow (``flow_odometry``). Both give unit-scale planar motion."""
