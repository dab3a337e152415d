"""Completion metrics on numpy clouds (float32/float64, shape (N, 3) or (N, 4)), computed by the
Rust core with the GIL released. Definitions as `lidar-mcap eval` (see docs/commands.md, "eval and metrics")."""
from ._native import (  # noqa: F401
    metrics_chamfer as chamfer,
    metrics_emd as emd,
    metrics_evaluate as evaluate,
    metrics_iou as iou,
    metrics_jsd_3d as jsd_3d,
    metrics_jsd_bev as jsd_bev,
)

__all__ = ["chamfer", "emd", "evaluate", "iou", "jsd_3d", "jsd_bev"]
