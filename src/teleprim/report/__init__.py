"""Reports: figures like the paper's (Fig. 4 comparison, estimated phases, EM objective)."""

from teleprim.report.plots import (
    comparison_files,
    plot_log_likelihood,
    plot_phases,
    plot_reproductions,
)

__all__ = ["comparison_files", "plot_log_likelihood", "plot_phases", "plot_reproductions"]
