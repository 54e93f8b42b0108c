"""What a user looks at: the HTML uncertainty report (``report``), its figures (``figures``: the
only matplotlib importer) and the lens' displacement in pixels (``lens``), and the Rerun recording (``rerun``: the only rerun importer).

Import rights: ``fg_handeye.errors``, ``core``, ``io``, ``solve`` and this folder.
"""
