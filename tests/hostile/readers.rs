//! Hostile cases of the commands that read datasets and MCAP files: `ingest`, `info` and
//! `info --check`, `map`, and ROS 2 logs.

use super::craft::{Crafted, ingest};
use super::{Case, case};
use crate::util::{fixtures, s};

/// The cases of ingest, info, map and ROS 2 logs.
pub(super) fn cases(f: &Crafted) -> Vec<Case> {
    vec![
        // ingest
        case(
            "ingest: .bin size not a multiple of 16",
            ingest(&f.odd, &f.o_),
            1,
            &["000000.bin", "not a multiple of 16"],
        ),
        case(
            "ingest: 2 GiB .bin refused by its size",
            ingest(&f.huge, &f.o_),
            1,
            &["000000.bin", "more than any scan"],
        ),
        case(
            "ingest: .bin is a link to /dev/zero",
            ingest(&f.zero, &f.o_),
            1,
            &["000000.bin", "character device"],
        ),
        case(
            "ingest: coordinate 1e30",
            ingest(&f.far, &f.o_),
            1,
            &["000000.bin", "point 0", "beyond"],
        ),
        case(
            "ingest: NaN coordinate",
            ingest(&f.nan, &f.o_),
            1,
            &["000000.bin", "non-finite"],
        ),
        case(
            "ingest: garbage in poses.txt",
            ingest(&f.poses, &f.o_),
            1,
            &["poses.txt:1", "12 numbers"],
        ),
        case(
            "ingest: calib.txt without Tr",
            ingest(&f.calib, &f.o_),
            1,
            &["calib.txt", "Tr"],
        ),
        case(
            "ingest: SemanticKITTI times go backwards",
            ingest(&f.back, &f.o_),
            1,
            &["times.txt", "backwards"],
        ),
        case(
            "ingest: two SemanticKITTI scans with the same time",
            ingest(&f.same, &f.o_),
            1,
            &["times.txt:3", "the same time as the scan before"],
        ),
        case(
            "ingest: KITTI-360 timestamps go backwards",
            a![
                "ingest",
                "kitti360",
                s(&f.k360_back),
                "--sequence",
                "0000",
                "-o",
                f.o_
            ],
            1,
            &["timestamps.txt", "backwards"],
        ),
        case(
            "ingest: output is the dataset's poses.txt",
            ingest(&f.own_poses, s(&f.own_poses_file)),
            1,
            &["poses.txt", "is the input"],
        ),
        case(
            "ingest: output is /dev/null",
            ingest(&fixtures().join("semantickitti-sim"), "/dev/null"),
            1,
            &["/dev/null", "not a regular file"],
        ),
        case(
            "ingest: --frames past the last scan",
            {
                let mut v = ingest(&fixtures().join("semantickitti-sim"), &f.o_);
                v.extend(["--frames".to_string(), "2..9".to_string()]);
                v
            },
            1,
            &["frames 4..9 are past the last scan (4 scans)"],
        ),
        case(
            "ingest: a scan missing inside the --frames range",
            {
                let mut v = ingest(&f.gap, &f.o_);
                v.extend(["--frames".to_string(), "0..3".to_string()]);
                v
            },
            1,
            &["frames 1 of --frames 0..3 have no .bin file"],
        ),
        case(
            "ingest: KITTI-360 --frames past the last scan",
            a![
                "ingest",
                "kitti360",
                s(&fixtures().join("kitti360-sim")),
                "--sequence",
                "0000",
                "-o",
                f.o_,
                "--frames",
                "0..999"
            ],
            1,
            &["..999 are past the last scan ("],
        ),
        case(
            "ingest: a label file that is a directory, with --allow-missing-labels",
            {
                let mut v = ingest(&f.label_dir, &f.o_);
                v.push("--allow-missing-labels".to_string());
                v
            },
            1,
            &["000000.label", "not a regular file"],
        ),
        case(
            "ingest: --epoch-nanos so late that the times overflow",
            {
                let mut v = ingest(&fixtures().join("semantickitti-sim"), &f.o_);
                v.extend(["--epoch-nanos".to_string(), u64::MAX.to_string()]);
                v
            },
            1,
            &["times.txt", "past u64 nanoseconds"],
        ),
        case(
            "ingest: backwards frame range",
            a![
                "ingest",
                "semantickitti",
                "x",
                "--frames",
                "5..2",
                "-o",
                "y"
            ],
            2,
            &["--frames"],
        ),
        // info
        case(
            "info: bad header magic",
            a!["info", s(&f.bad_magic)],
            1,
            &["bad-magic.mcap", "magic"],
        ),
        case(
            "info: bad summary CRC",
            a!["info", s(&f.bad_crc)],
            1,
            &["bad-crc.mcap", "CRC"],
        ),
        case(
            "info: metadata record declares 2^60 bytes",
            a!["info", s(&f.lying_metadata)],
            1,
            &["lying-metadata.mcap"],
        ),
        case(
            "info: a FIFO",
            a!["info", s(&f.fifo)],
            1,
            &["fifo.mcap", "FIFO"],
        ),
        case(
            "info: a directory",
            a!["info", s(f.d())],
            1,
            &["not a regular file"],
        ),
        // info --check: each problem named with its record and byte
        case(
            "info --check: bad header magic",
            a!["info", "--check", s(&f.bad_magic)],
            1,
            &["error: ", "bad-magic.mcap: file at byte 0: no MCAP magic"],
        ),
        case(
            "info --check: bad summary CRC",
            a!["info", "--check", s(&f.bad_crc)],
            1,
            &["bad-crc.mcap: footer at byte", "summary CRC mismatch"],
        ),
        case(
            "info --check: a flipped byte in a chunk's compressed data",
            a!["info", "--check", s(&f.flipped)],
            1,
            &[
                "flipped-chunk.mcap: chunk at byte",
                &format!(
                    "chunk at byte {}",
                    f.summary.chunk_indexes[0].chunk_start_offset
                ),
            ],
        ),
        case(
            "info --check: a chunk that declares 2^60 bytes",
            a!["info", "--check", s(&f.lying_chunk)],
            1,
            &[
                "lying-chunk.mcap: chunk at byte",
                "past the end of the file",
            ],
        ),
        case(
            "info --check: a metadata record that declares 2^60 bytes",
            a!["info", "--check", s(&f.lying_metadata)],
            1,
            &[
                "lying-metadata.mcap: metadata at byte",
                "past the end of the file",
            ],
        ),
        case(
            "info --check: a file cut in half",
            a!["info", "--check", s(&f.truncated)],
            1,
            &["truncated.mcap: ", "truncated?"],
        ),
        case(
            "info --check: 64 MiB of zeros after the magic",
            a!["info", "--check", s(&f.zeros)],
            1,
            &["zeros.mcap: record at byte 8", "opcode 0x00"],
        ),
        case(
            "info --check: a FIFO",
            a!["info", "--check", s(&f.fifo)],
            1,
            &["fifo.mcap", "FIFO"],
        ),
        case(
            "info --messages: a flipped byte in a chunk",
            a!["info", "--messages", s(&f.flipped)],
            1,
            &["flipped-chunk.mcap", "not a readable MCAP file"],
        ),
        case(
            "info --messages: a file cut in half",
            a!["info", "--messages", s(&f.truncated)],
            1,
            &["truncated.mcap"],
        ),
        case(
            "info --messages with --json",
            a!["info", "--messages", "--json", s(&f.inp.map)],
            2,
            &["--messages", "--json"],
        ),
        case(
            "info --check with --json",
            a!["info", "--check", "--json", s(&f.inp.map)],
            2,
            &["--check", "--json"],
        ),
        case(
            "ingest: --zstd-level 100",
            a![
                "ingest",
                "semantickitti",
                s(&fixtures().join("semantickitti-sim")),
                "--sequence",
                "00",
                "--zstd-level",
                "100",
                "-o",
                &f.o_
            ],
            2,
            &["--zstd-level", "1..=22"],
        ),
        // map
        case(
            "map: --min-scans 0",
            a!["map", &f.sim, &f.o_, "--min-scans", "0"],
            2,
            &["--min-scans", "0"],
        ),
        case(
            "map: --max-map-message-points 0",
            a!["map", &f.sim, &f.o_, "--max-map-message-points", "0"],
            2,
            &["--max-map-message-points", "1..=113025455"],
        ),
        case(
            "map: --max-map-message-points past a protobuf bytes field",
            a![
                "map",
                &f.sim,
                &f.o_,
                "--max-map-message-points",
                "200000000"
            ],
            2,
            &["--max-map-message-points", "1..=113025455"],
        ),
        case(
            "map: two scans with the same timestamp",
            a!["map", s(&f.repeated), &f.o_],
            1,
            &["/velodyne/points: messages 0 and 1 have the same timestamp"],
        ),
        case(
            "complete: two scans with the same timestamp",
            a!["complete", s(&f.repeated), &f.o_, "--steps", "1"],
            1,
            &["/velodyne/points: messages 0 and 1 have the same timestamp"],
        ),
        case(
            "complete --accumulate: two scans with the same timestamp",
            a![
                "complete",
                s(&f.repeated),
                &f.o_,
                "--steps",
                "1",
                "--accumulate"
            ],
            1,
            &["/velodyne/points: messages 0 and 1 have the same timestamp"],
        ),
        case(
            "eval: two scans with the same timestamp",
            a![
                "eval",
                s(&f.repeated),
                "--prediction",
                "/velodyne/points",
                "--ground-truth",
                "/tf"
            ],
            1,
            &["same timestamp"],
        ),
        case(
            "map: --radius inf",
            a!["map", &f.sim, &f.o_, "--radius", "inf"],
            2,
            &["--radius", "not finite"],
        ),
        case(
            "map: --voxel-size 0",
            a!["map", &f.sim, &f.o_, "--voxel-size", "0"],
            2,
            &["--voxel-size", "above 0"],
        ),
        case(
            "map: --cell-size NaN",
            a!["map", &f.sim, &f.o_, "--cell-size", "NaN"],
            2,
            &["--cell-size"],
        ),
        case(
            "map: --min-z above --max-z",
            a!["map", &f.sim, &f.o_, "--min-z", "2", "--max-z", "1"],
            1,
            &["--max-z", "--min-z"],
        ),
        case(
            "map: output is the input",
            a!["map", s(&f.own_map), s(&f.own_map)],
            1,
            &["own-map.mcap", "is the input"],
        ),
        case(
            "map: run on its own output",
            a!["map", &f.map, &f.o_],
            1,
            &["map.mcap", "already has a /", "this stage's output"],
        ),
        case(
            "map: chunk declares 2^60 bytes",
            a!["map", s(&f.lying_chunk), &f.o_],
            1,
            &["lying-chunk.mcap"],
        ),
        case(
            "map: magic and 64 MiB of zeros",
            a!["map", s(&f.zeros), &f.o_],
            1,
            &["zeros.mcap", "opcode 0x00"],
        ),
        case(
            "map: NaN point",
            a!["map", s(&f.nan_points), &f.o_],
            1,
            &["/velodyne/points message 0", "point 0"],
        ),
        case(
            "map: NaN transform",
            a!["map", s(&f.nan_tf), &f.o_],
            1,
            &["/tf", "not a pose"],
        ),
        case(
            "map: a FIFO",
            a!["map", s(&f.fifo), &f.o_],
            1,
            &["fifo.mcap", "FIFO"],
        ),
        case(
            "map: output is /dev/full",
            a!["map", &f.sim, "/dev/full"],
            1,
            &["/dev/full", "not a regular file"],
        ),
        // ROS 2 logs
        case(
            "map: truncated PointCloud2 CDR",
            a!["map", s(&f.ros2_truncated), &f.o_, "--topic", "/points"],
            1,
            &["/points message 0", "CDR"],
        ),
        case(
            "map: PointCloud2 point_step 0",
            a!["map", s(&f.ros2_step0), &f.o_, "--topic", "/points"],
            1,
            &["/points message 0", "point_step is 0"],
        ),
        case(
            "map: PointCloud2 field past point_step",
            a!["map", s(&f.ros2_field), &f.o_, "--topic", "/points"],
            1,
            &[
                "/points message 0",
                "field z",
                "does not fit in point_step 12",
            ],
        ),
        case(
            "map: no tf2 transform reaches the cloud's frame",
            a!["map", s(&f.ros2_no_tf), &f.o_, "--topic", "/points"],
            1,
            &["/points message 0", "\"velodyne\"", "--world-frame"],
        ),
        case(
            "map: --world-frame not in the tree",
            a![
                "map",
                s(&f.ros2_good),
                &f.o_,
                "--topic",
                "/points",
                "--world-frame",
                "odom"
            ],
            1,
            &["--world-frame \"odom\"", "map → base_link → velodyne"],
        ),
        case(
            "complete: truncated PointCloud2 CDR",
            a![
                "complete",
                s(&f.ros2_truncated),
                &f.o_,
                "--topic",
                "/points",
                "--steps",
                "1"
            ],
            1,
            &["/points message 0", "CDR"],
        ),
        case(
            "complete --accumulate: no tf2 transform reaches the cloud's frame",
            a![
                "complete",
                s(&f.ros2_no_tf),
                &f.o_,
                "--topic",
                "/points",
                "--steps",
                "1",
                "--accumulate"
            ],
            1,
            &["/points message 0", "\"velodyne\""],
        ),
        case(
            "eval: truncated PointCloud2 CDR",
            a![
                "eval",
                s(&f.ros2_truncated),
                "--prediction",
                "/points",
                "--ground-truth",
                "/points2"
            ],
            1,
            &["/points message 0", "CDR"],
        ),
    ]
}
