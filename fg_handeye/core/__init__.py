"""The model as data, numpy (and scipy) only: frames and poses (``geometry``), camera models
that declare their parameters (``camera``, ``projection``), targets (``target``), the joint
layout of the unknowns (``unknowns``), noise and statistics (``noise``) and the robot's pose
error model (``robot_error``).

Import rights: ``fg_handeye.errors`` and this folder; no file formats, no cv2, gtsam or rerun.
"""
