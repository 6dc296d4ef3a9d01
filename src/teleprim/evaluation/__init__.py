"""Evaluation of learned primitives: the paper's comparison against the DTW baselines."""

from teleprim.evaluation.compare import (
    Comparison,
    MethodResult,
    compare,
    metrics_table,
    path_error,
    to_json_dict,
)

__all__ = ["Comparison", "MethodResult", "compare", "metrics_table", "path_error", "to_json_dict"]
