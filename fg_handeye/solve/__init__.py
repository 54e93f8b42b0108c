"""The estimator: the closed-form start (``closed_form``), the free-motion start
(``free_start``), robust consensus and deleted-residual tests (``robust``), the capture's
consistency (``consistency``), the factor graph (``graph``: the only gtsam importer), what the
capture determines (``observability``), the fixed-point pipeline (``pipeline``), the board
pipeline (``board_calibrate``) and cross-validation (``validate``).

Import rights: ``fg_handeye.errors``, ``core``, ``io``, ``vision`` and this folder.
"""
