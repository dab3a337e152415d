"""lidar_mcap: the lidar-mcap Rust core from Python, numpy in and out.

>>> import lidar_mcap
>>> for scan in lidar_mcap.read_scans("00.mcap"):
...     print(scan.timestamp_ns, scan.points.shape)
"""
from ._native import (  # noqa: F401
    LidarMcapError,
    Scan,
    ScanIterator,
    __version__,
    complete,
    ingest_kitti360,
    ingest_semantickitti,
    read_scans,
)
from . import metrics  # noqa: F401
