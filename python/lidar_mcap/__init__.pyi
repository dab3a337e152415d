"""Type stubs for lidar_mcap (the Rust core behind `import lidar_mcap`)."""
from os import PathLike
from typing import Any, Iterator, Optional, Union

import numpy as np
import numpy.typing as npt

from . import metrics as metrics

__version__: str
_Path = Union[str, PathLike[str]]
_Cloud = npt.NDArray[Union[np.float32, np.float64]]

class LidarMcapError(ValueError):
    """An error from the lidar-mcap core, with the CLI's message."""

class Scan:
    """One scan: a foxglove.PointCloud and the /tf pose with the same timestamp."""
    timestamp_ns: int
    points: npt.NDArray[np.float32]  # (N, 3), sensor frame, metres
    intensity: Optional[npt.NDArray[np.float32]]  # (N,)
    labels: Optional[npt.NDArray[np.uint16]]  # (N,) semantic labels
    pose: npt.NDArray[np.float64]  # (4, 4) world_from_lidar
    frame_id: str  # the cloud's frame
    world_frame: str  # the frame pose maps into

class ScanIterator(Iterator[Scan]):
    def __iter__(self) -> "ScanIterator": ...
    def __next__(self) -> Scan: ...

def read_scans(path: _Path, topic: str = "/velodyne/points", world_frame: Optional[str] = None) -> ScanIterator:
    """Streams the scans of an MCAP file (one in memory at a time): foxglove.PointCloud with
    /tf poses, or ROS 2 PointCloud2 placed by the tf2 tree from world_frame (default world,
    then map, then odom)."""

def ingest_semantickitti(root: _Path, sequence: str, out: _Path, frames: Optional[str] = None,
                         allow_missing_labels: bool = False) -> dict[str, Any]:
    """SemanticKITTI sequence → MCAP; returns the ingest summary."""

def ingest_kitti360(root: _Path, sequence: str, out: _Path, frames: Optional[str] = None) -> dict[str, Any]:
    """KITTI-360 sequence → MCAP; frames without a pose are skipped and listed in the summary."""

def complete(points: _Cloud, steps: Optional[int] = None, seed: int = 0, model: Optional[_Path] = None,
             cfg: Optional[float] = None, refine: bool = True,
             refiner: Optional[_Path] = None, diffusion: bool = True,
             scan_points: bool = True, samples: Optional[int] = None,
             free_space_margin: Optional[float] = 0.5,
             guidance_interval: Optional[str] = None,
             fill_max_distance: Optional[float] = None,
             surface_cell: Optional[float] = 0.2,
             agreement: Optional[int] = None,
             agreement_voxel: Optional[float] = None,
             occupancy: bool = True) -> npt.NDArray[np.float32]:
    """Completes one sensor-frame scan ((N, 3) or (N, 4)) into a dense (M, 3) scene. Defaults: the
    model's sidecar's (teacher 50 steps, w = 4, one sample; the embedded student 2 samples of 4
    steps, w = 2 at t <= 375). model=None uses the embedded model. With refine=True (default)
    the scan's points plus the diffusion's points where the scan has none are refined 6x by
    `refiner` (None: the embedded refiner), and the refined points in the scan's free space are
    removed (free_space_margin metres, as `complete --free-space-margin`; None keeps them);
    refine=False returns the coarse diffusion output (`samples` samples pooled). guidance_interval
    is `--guidance-interval` ("LO..=HI" or "all"; None: the model's). diffusion=False is
    `complete --no-diffusion`: the refiner on the scan's own points (refine=False, model, steps,
    cfg, samples, guidance_interval, fill_max_distance and agreement do not apply). fill_max_distance is
    `--fill-max-distance`: fill only with diffusion points closer than this to the scan (None:
    every point past the fill distance). surface_cell is `--surface-cell`: the refined points are
    moved onto the local planes of the completion, with cells of this many metres (None:
    `--no-surface-projection`). agreement is `--agreement`: keep the fill voxels (of
    agreement_voxel metres, None: 0.1, which needs agreement) whose 3x3x3 block holds points of
    at least this many samples, one point per voxel (None: every fill point). occupancy=False is
    `--no-occupancy`: by default, after the refiner, the embedded occupancy network's points are
    appended where the scene holds surfaces the completion has no point within 0.5 m of. The refined scene also holds the scan's own (cropped)
    points, as `complete` writes it; scan_points=False leaves them out. Ranges: steps 1..=100000
    (a student: 1, 2, 4 or 8), cfg 0..=20, samples 1..=16, free_space_margin 0..=50,
    fill_max_distance above 0.1 and at most 50, surface_cell above 0 and at most 1, agreement
    1 to the samples pooled, agreement_voxel 0.01..=1, seed any. A
    value outside raises ValueError naming it."""
