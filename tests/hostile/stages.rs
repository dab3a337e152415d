//! Hostile cases of the stages and tools after `map`: `complete`, `eval`, `metrics`, `simulate`,
//! the training commands, and every numeric flag's range.

use super::craft::Crafted;
use super::{Case, case};
use crate::util::s;

/// The cases of complete, eval, metrics, simulate, training and the ranges.
pub(super) fn cases(f: &Crafted) -> Vec<Case> {
    vec![
        // complete
        case(
            "complete: output is the input",
            a!["complete", s(&f.own_map), s(&f.own_map), "--steps", "1"],
            1,
            &["own-map.mcap", "is the input"],
        ),
        case(
            "complete: --limit 0",
            a!["complete", &f.map, &f.o_, "--limit", "0"],
            2,
            &["--limit", "must be at least 1"],
        ),
        case(
            "complete: run on its own output",
            a!["complete", s(&f.completed), &f.o_, "--steps", "1"],
            1,
            &["completed.mcap", "already has a /completion/points"],
        ),
        case(
            "complete: --no-diffusion with --steps",
            a!["complete", &f.map, &f.o_, "--no-diffusion", "--steps", "2"],
            2,
            &["--no-diffusion", "--steps"],
        ),
        case(
            "complete: --no-diffusion with --model",
            a![
                "complete",
                &f.map,
                &f.o_,
                "--no-diffusion",
                "--model",
                "/dev/zero"
            ],
            2,
            &["--no-diffusion", "--model"],
        ),
        case(
            "complete: --fill-distance 0",
            a!["complete", &f.map, &f.o_, "--fill-distance", "0"],
            2,
            &["--fill-distance", "above 0"],
        ),
        case(
            "complete: --fill-distance NaN",
            a!["complete", &f.map, &f.o_, "--fill-distance", "NaN"],
            2,
            &["--fill-distance", "not finite"],
        ),
        case(
            "eval: --unseen-distance 0",
            a![
                "eval",
                &f.map,
                "--prediction",
                "/velodyne/points",
                "--unseen-distance",
                "0"
            ],
            2,
            &["--unseen-distance", "above 0"],
        ),
        case(
            "eval: --unseen-distance 1e9",
            a![
                "eval",
                &f.map,
                "--prediction",
                "/velodyne/points",
                "--unseen-distance",
                "1e9"
            ],
            2,
            &["--unseen-distance", "at most 50"],
        ),
        case(
            "eval: --scan-topic the file does not have",
            a![
                "eval",
                &f.map,
                "--prediction",
                "/velodyne/points",
                "--scan-topic",
                "/lidar_top",
                "--write",
                &f.o_
            ],
            1,
            &["--scan-topic /lidar_top", "no such topic"],
        ),
        case(
            "eval: the same --prediction twice",
            a![
                "eval",
                &f.map,
                "--prediction",
                "/velodyne/points,/velodyne/points"
            ],
            1,
            &["--prediction /velodyne/points", "twice"],
        ),
        case(
            "map: --leave-one-out on a file without scans",
            a![
                "map",
                &f.sim,
                &f.o_,
                "--leave-one-out",
                "--topic",
                "/nothing"
            ],
            1,
            &["/nothing"],
        ),
        case(
            "complete: --cfg inf",
            a!["complete", &f.map, &f.o_, "--cfg", "inf"],
            2,
            &["--cfg", "not finite"],
        ),
        case(
            "complete: the model is /dev/zero",
            a!["complete", &f.map, &f.o_, "--model", "/dev/zero"],
            1,
            &["/dev/zero", "character device"],
        ),
        case(
            "complete: chunk declares 2^60 bytes",
            a!["complete", s(&f.lying_chunk), &f.o_, "--steps", "1"],
            1,
            &["lying-chunk.mcap"],
        ),
        case(
            "complete: NaN point",
            a!["complete", s(&f.nan_points), &f.o_, "--steps", "1"],
            1,
            &["point 0"],
        ),
        // eval
        case(
            "eval: the same topic on both sides",
            a![
                "eval",
                &f.map,
                "--prediction",
                "/velodyne/points",
                "--ground-truth",
                "/velodyne/points"
            ],
            1,
            &["both /velodyne/points"],
        ),
        case(
            "eval: --write onto its input",
            a![
                "eval",
                s(&f.own_map),
                "--prediction",
                "/velodyne/points",
                "--write",
                s(&f.own_map)
            ],
            1,
            &["own-map.mcap", "is the input"],
        ),
        case(
            "eval: --csv /dev/null",
            a![
                "eval",
                &f.map,
                "--prediction",
                "/velodyne/points",
                "--csv",
                "/dev/null"
            ],
            1,
            &["/dev/null", "not a regular file"],
        ),
        case(
            "eval: chunk declares 2^60 bytes",
            a![
                "eval",
                s(&f.lying_chunk),
                "--prediction",
                "/velodyne/points"
            ],
            1,
            &["lying-chunk.mcap"],
        ),
        // metrics
        case(
            "metrics: 2 GiB .bin",
            a!["metrics", s(&f.big_bin), &f.good_bin],
            1,
            &["big.bin", "more than any scan"],
        ),
        case(
            "metrics: size not a multiple of 16",
            a!["metrics", s(&f.odd_bin), &f.good_bin],
            1,
            &["odd.bin", "multiple of 16"],
        ),
        case(
            "metrics: NaN in the prediction",
            a!["metrics", s(&f.nan_bin), &f.good_bin],
            1,
            &["nan.bin", "non-finite"],
        ),
        case(
            "metrics: a link to /dev/zero",
            a!["metrics", &f.good_bin, s(&f.zero_bin)],
            1,
            &["zero.bin", "character device"],
        ),
        case(
            "metrics: a FIFO",
            a!["metrics", s(&f.fifo_bin), &f.good_bin],
            1,
            &["fifo.bin", "FIFO"],
        ),
        // simulate
        case(
            "simulate: --dense-truth-spacing 0",
            a![
                "simulate",
                &f.o("sim-a"),
                "--frames",
                "2",
                "--dense-truth",
                "--dense-truth-spacing",
                "0"
            ],
            2,
            &["--dense-truth-spacing"],
        ),
        case(
            "simulate: --dense-truth-spacing NaN",
            a![
                "simulate",
                &f.o("sim-b"),
                "--frames",
                "2",
                "--dense-truth",
                "--dense-truth-spacing",
                "NaN"
            ],
            2,
            &["--dense-truth-spacing"],
        ),
        case(
            "simulate: --dense-truth-spacing tiny",
            a![
                "simulate",
                &f.o("sim-c"),
                "--frames",
                "2",
                "--dense-truth",
                "--dense-truth-spacing",
                "1e-6"
            ],
            2,
            &["--dense-truth-spacing", "minimum"],
        ),
        // training commands
        case(
            "train: --lr inf",
            a!["train", &f.map, "-o", &f.o("t.safetensors"), "--lr", "inf"],
            2,
            &["--learning-rate", "not finite"],
        ),
        case(
            "train: a FIFO input",
            a![
                "train",
                s(&f.fifo),
                "-o",
                &f.o("t.safetensors"),
                "--preset",
                "tiny"
            ],
            1,
            &["fifo.mcap", "FIFO"],
        ),
        case(
            "train: unknown preset",
            a![
                "train",
                &f.map,
                "-o",
                &f.o("t.safetensors"),
                "--preset",
                "huge"
            ],
            2,
            &["--preset", "huge"],
        ),
        case(
            "distill: missing teacher",
            a![
                "distill",
                &f.map,
                "--teacher",
                &f.o("none.safetensors"),
                "-o",
                &f.o("s.safetensors")
            ],
            1,
            &["none"],
        ),
        case(
            "distill: --keypoint-fraction 2",
            a![
                "distill",
                &f.map,
                "--teacher",
                "x",
                "-o",
                &f.o("s.safetensors"),
                "--keypoint-fraction",
                "2"
            ],
            2,
            &["--keypoint-fraction"],
        ),
        case(
            "train-refiner: --offset-bound -1",
            a![
                "train-refiner",
                s(&f.completed),
                "-o",
                &f.o("r.safetensors"),
                "--offset-bound=-1"
            ],
            2,
            &["--offset-bound"],
        ),
        case(
            "plot-log: a FIFO",
            a!["plot-log", s(&f.fifo), "-o", &f.o("p.png")],
            1,
            &["fifo.mcap", "FIFO"],
        ),
        case(
            "bench eval: a link to /dev/zero",
            a!["bench", "eval", s(&f.zero_bin), &f.good_bin, "--runs", "1"],
            1,
            &["zero.bin", "character device"],
        ),
        // Every numeric flag has a range its parser enforces (issue 29): one value out of
        // range per newly ranged flag, each a usage error naming the flag and the range. The
        // values are ones that earlier builds ran quickly (or refused with exit 1).
        case(
            "map: --radius 2000",
            a!["map", &f.sim, &f.o_, "--radius", "2000"],
            2,
            &["--radius", "at most 1000"],
        ),
        case(
            "map: --voxel-size 1e-4",
            a!["map", &f.sim, &f.o_, "--voxel-size", "1e-4"],
            2,
            &["--voxel-size", "0.001 m minimum"],
        ),
        case(
            "map: --cell-size 1e-6",
            a!["map", &f.sim, &f.o_, "--cell-size", "1e-6"],
            2,
            &["--cell-size", "0.001 m minimum"],
        ),
        case(
            "simulate: --frames 0",
            a!["simulate", &f.o("sim-d"), "--frames", "0"],
            2,
            &["--frames", "1..=100000"],
        ),
        case(
            "simulate: --azimuth-steps 0",
            a![
                "simulate",
                &f.o("sim-e"),
                "--frames",
                "1",
                "--azimuth-steps",
                "0"
            ],
            2,
            &["--azimuth-steps", "1..=100000"],
        ),
        case(
            "bench eval: --runs 0",
            a!["bench", "eval", &f.good_bin, &f.good_bin, "--runs", "0"],
            2,
            &["--runs", "1..=1000"],
        ),
        case(
            "complete: --steps 0",
            a!["complete", &f.map, &f.o_, "--steps", "0"],
            2,
            &["--steps", "1..=100000"],
        ),
        case(
            "complete: --cfg 1e30",
            a![
                "complete",
                &f.map,
                &f.o_,
                "--cfg",
                "1e30",
                "--limit",
                "1",
                "--no-refine"
            ],
            2,
            &["--cfg", "between 0 and 20"],
        ),
        case(
            "complete: --accumulate --map-voxel-size 1e-4",
            a![
                "complete",
                &f.map,
                &f.o_,
                "--accumulate",
                "--map-voxel-size",
                "1e-4",
                "--limit",
                "1",
                "--no-refine"
            ],
            2,
            &["--map-voxel-size", "0.001 m minimum"],
        ),
        case(
            "distill: --curvature-k 2",
            a![
                "distill",
                &f.map,
                "--teacher",
                "x",
                "-o",
                &f.o("s.safetensors"),
                "--curvature-k",
                "2"
            ],
            2,
            &["--curvature-k", "3..=10000"],
        ),
        case(
            "distill: --max-keypoints 0",
            a![
                "distill",
                &f.map,
                "--teacher",
                "x",
                "-o",
                &f.o("s.safetensors"),
                "--max-keypoints",
                "0"
            ],
            2,
            &["--max-keypoints", "1..=100000"],
        ),
        case(
            "distill: --trace-every 0",
            a![
                "distill",
                &f.map,
                "--teacher",
                "x",
                "-o",
                &f.o("s.safetensors"),
                "--trace-every",
                "0"
            ],
            2,
            &["--trace-every", "must be at least 1"],
        ),
        case(
            "eval: --max-scans 0",
            a![
                "eval",
                &f.map,
                "--prediction",
                "/velodyne/points",
                "--max-scans",
                "0"
            ],
            2,
            &["--max-scans", "must be at least 1"],
        ),
        case(
            "eval: --emd-points 0",
            a![
                "eval",
                &f.map,
                "--prediction",
                "/velodyne/points",
                "--emd-points",
                "0"
            ],
            2,
            &["--emd-points", "1..=16384"],
        ),
        case(
            "metrics: --emd-points 0",
            a!["metrics", &f.good_bin, &f.good_bin, "--emd-points", "0"],
            2,
            &["--emd-points", "1..=16384"],
        ),
        case(
            "train: --steps 0",
            a![
                "train",
                &f.map,
                "-o",
                &f.o("t.safetensors"),
                "--preset",
                "tiny",
                "--steps",
                "0"
            ],
            2,
            &["--steps", "must be at least 1"],
        ),
        case(
            "train-refiner: --offset-bound 100",
            a![
                "train-refiner",
                s(&f.completed),
                "-o",
                &f.o("r.safetensors"),
                "--preset",
                "tiny",
                "--steps",
                "1",
                "--offset-bound",
                "100"
            ],
            2,
            &["--offset-bound", "at most 50"],
        ),
    ]
}
