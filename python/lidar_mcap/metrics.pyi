"""Completion metrics on (N, 3) or (N, 4) float32/float64 clouds; definitions as `lidar-mcap eval`."""
from typing import Any, Optional, Union

import numpy as np
import numpy.typing as npt

_Cloud = npt.NDArray[Union[np.float32, np.float64]]

def chamfer(a: _Cloud, b: _Cloud) -> float:
    """(mean NN distance a→b + mean NN distance b→a) / 2, metres."""
def jsd_bev(a: _Cloud, b: _Cloud) -> float:
    """Jensen-Shannon distance of the clipped BEV occupancy histograms (0.5 m over ±50 m)."""
def jsd_3d(a: _Cloud, b: _Cloud) -> float:
    """Jensen-Shannon distance of the 3-D histograms."""
def emd(a: _Cloud, b: _Cloud, points: int = 1024, seed: int = 0, approximate: bool = False) -> float:
    """Mean distance of the optimal matching between seeded subsamples of `points` points.
    Ranges: points 1..=16384 (exact EMD's cost matrix and O(n^3) assignment); seed any."""
def iou(a: _Cloud, b: _Cloud, voxel: float, range: float = 50.0) -> float:
    """Voxel IoU of prediction a against ground truth b. Ranges: range in (0, 100000] m, voxel
    in (0, range]."""
def evaluate(prediction: _Cloud, ground_truth: _Cloud, emd_points: int = 1024, emd_seed: int = 0,
             scan: Optional[_Cloud] = None, unseen_distance: float = 0.5) -> dict[str, Any]:
    """Every metric of one frame, as `lidar-mcap metrics --json`; with the sensor's `scan` also
    unseen_share, unseen_recall_0.2, unseen_recall_0.5 and unseen_precision_0.2 (None where
    undefined), as `lidar-mcap eval`. Ranges: emd_points 1..=16384, emd_seed any,
    unseen_distance in (0, 50] m."""
