"""Files in and out: YAML/JSON documents written atomically (``files``), validators that name
the file, station and field (``fields``), datasets v1 (``dataset``), results v1 (``result``),
ROS camera_info (``camera_info``), folders of images and pose files (``folder_import``) and
exports to other tools (``export``).  Conventions from outside are translated here.

Import rights: ``fg_handeye.errors``, ``core`` and this folder.
"""
