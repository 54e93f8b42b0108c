"""ROS bags (rosbag1 and ROS 2) into datasets v1 (``bag``): the only rosbags importer.

Import rights: ``fg_handeye.errors``, ``core``, ``io``, ``vision`` and this folder.
"""
