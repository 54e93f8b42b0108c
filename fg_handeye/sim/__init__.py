"""Simulated captures with their truth: one fixed point (``point``) and boards (``board``),
with images rendered through ``vision``.

Import rights: ``fg_handeye.errors``, ``core``, ``io``, ``vision`` and this folder.
"""
