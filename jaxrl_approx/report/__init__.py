"""Presentation: figures (:mod:`.plotting`, the only module that imports matplotlib) and the
written report of a :class:`~jaxrl_approx.pilots.Comparison` (``report.json``, ``report.md``, the
summary table): :func:`as_json`, :func:`table`, :func:`markdown`, :func:`figures`, :func:`write`."""

from . import plotting as plotting
from ._write import FIGURE_STEMS as FIGURE_STEMS
from ._write import as_json as as_json
from ._write import figures as figures
from ._write import format_value as format_value
from ._write import markdown as markdown
from ._write import table as table
from ._write import write as write
