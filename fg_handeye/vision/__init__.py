"""Everything that imports cv2 (images in, images out):

- ``marker``: finding the fixed point's marker (ArUco or dot) in images, sub-pixel;
- ``render_marker``: perspective-correct images of a marker, through a lens;
- ``board``: finding checkerboard / ChArUco corners in images, with one corner order across stations;
- ``opencv_handeye``: datasets <-> OpenCV's ``calibrateHandEye`` / ``calibrateRobotWorldHandEye``
  conventions, and the seven OpenCV methods on a board dataset (the baselines);
- ``render_board``: images of a simulated board seen through a lens.

cv2 is imported inside the functions, so importing this package stays cheap.
"""
