"""Presentation: figures ([`plotting`][jaxrl_approx.report.plotting], the only module that imports matplotlib) and the
written report of a [`Comparison`][jaxrl_approx.pilots.Comparison] (``report.json``, ``report.md``, the
summary table): [`as_json`][jaxrl_approx.report.as_json], [`table`][jaxrl_approx.report.table],
[`markdown`][jaxrl_approx.report.markdown], [`figures`][jaxrl_approx.report.figures],
[`write`][jaxrl_approx.report.write] (and [`oracle_ratios`][jaxrl_approx.report.oracle_ratios], each pilot's real cost
over the oracle's)."""

from . import plotting as plotting
from ._toml import scenario_toml as scenario_toml
from ._write import FIGURE_STEMS as FIGURE_STEMS
from ._write import TABLE_COLUMNS as TABLE_COLUMNS
from ._write import WIND_FIGURE_STEMS as WIND_FIGURE_STEMS
from ._write import as_json as as_json
from ._write import figures as figures
from ._write import format_value as format_value
from ._write import markdown as markdown
from ._write import oracle_ratios as oracle_ratios
from ._write import table as table
from ._write import table_metrics as table_metrics
from ._write import write as write
