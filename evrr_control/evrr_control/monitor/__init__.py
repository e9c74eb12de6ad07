"""The monitor: §6 joint quantities (formulas), the jump report (report), the node (node)."""

from .formulas import DEFAULT_MIN_RATIO, KneeMonitorModel, KneeSample
from .report import JumpReportBuilder, Takeoff, estimate_takeoff_index

__all__ = [
    "DEFAULT_MIN_RATIO",
    "JumpReportBuilder",
    "KneeMonitorModel",
    "KneeSample",
    "Takeoff",
    "estimate_takeoff_index",
]
