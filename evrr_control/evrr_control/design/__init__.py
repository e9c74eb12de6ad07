"""Knee design tools (ROS-free): design studies, the optimizer (paper Algorithm 1 + local
refinement), its report and plots, and the mechanism explorer."""

from .optimize import (
    EVRR,
    FRR,
    AngleResult,
    DesignOutcome,
    StudyResult,
    evrr_grid,
    frr_grid,
    improvement,
    run_study,
)
from .report import format_table, result_to_dict, write_json
from .study import DesignStudy, GridRange, StudyError, load_study, parse_study

__all__ = [
    "EVRR",
    "FRR",
    "AngleResult",
    "DesignOutcome",
    "DesignStudy",
    "GridRange",
    "StudyError",
    "StudyResult",
    "evrr_grid",
    "format_table",
    "frr_grid",
    "improvement",
    "load_study",
    "parse_study",
    "result_to_dict",
    "run_study",
    "write_json",
]
