"""The vision side of board targets: the only new cv2 importers (besides render.py and detect.py).

- ``board``: finding checkerboard / ChArUco corners in images, with one corner order across stations;
- ``opencv_handeye``: datasets <-> OpenCV's ``calibrateHandEye`` / ``calibrateRobotWorldHandEye``
  conventions, and the seven OpenCV methods on a board dataset (the baselines);
- ``render_board``: images of a simulated board seen through a lens.

cv2 is imported inside the functions, so importing this package stays cheap.
"""
