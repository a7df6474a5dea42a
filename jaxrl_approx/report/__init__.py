"""Presentation: figures (:mod:`.plotting`, the only module that imports matplotlib) and the
written report (``report.json``, ``report.md``, the summary table)."""

from . import plotting as plotting
