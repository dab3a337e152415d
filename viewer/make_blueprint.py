#!/usr/bin/env python3
"""Writes viewer/lidar-mcap.rbl: the rerun blueprint `lidar-mcap view` opens recordings with.

One 3D view whose target frame is `world` (rerun's MCAP importer attaches each PointCloud to its
`frame_id`, and /tf places `velodyne` in `world`), showing scans, ground truth, the refined
completion, the map and the completed whole-drive map (`complete --accumulate`), with the
coarse completion (before refinement) listed but hidden: a toggle.
A second blueprint, viewer/lidar-mcap-ros2.rbl, is for ROS 2 logs: every entity, target frame
`map` (REP 105's fixed frame; kitti2mcap and most bags put the clouds below it).
usage: python viewer/make_blueprint.py   (needs rerun-sdk 0.41)
"""
import pathlib

import rerun.blueprint as rrb
from rerun.blueprint.archetypes import SpatialInformation

APPLICATION_ID = "lidar-mcap"

blueprint = rrb.Blueprint(
    rrb.Horizontal(
        rrb.Spatial3DView(
            name="world",
            origin="/",
            contents=["/velodyne/points", "/ground_truth/points", "/completion/points", "/completion/coarse",
                      "/map/points", "/completion/map", "/tf"],
            overrides={"/completion/coarse": rrb.EntityBehavior(visible=False)},
            spatial_information=SpatialInformation(target_frame="world", show_axes=True),
        ),
        rrb.Spatial3DView(
            name="completion (sensor frame)",
            origin="/",
            contents=["/velodyne/points", "/completion/points", "/completion/coarse"],
            overrides={"/completion/coarse": rrb.EntityBehavior(visible=False)},
            spatial_information=SpatialInformation(target_frame="velodyne"),
        ),
        column_shares=[2, 1],
    ),
    collapse_panels=True,
)
blueprint.save(APPLICATION_ID, str(pathlib.Path(__file__).with_name("lidar-mcap.rbl")))

ros2 = rrb.Blueprint(
    rrb.Spatial3DView(
        name="map",
        origin="/",
        contents=["/**"],
        overrides={"/completion/coarse": rrb.EntityBehavior(visible=False)},
        spatial_information=SpatialInformation(target_frame="map", show_axes=True),
    ),
    collapse_panels=True,
)
ros2.save(APPLICATION_ID, str(pathlib.Path(__file__).with_name("lidar-mcap-ros2.rbl")))
