//! Behaviour pinned across restructurings: the same inputs and seeds give byte-identical files.
//! The hashes were recorded with the binary of commit e4aa659, before the training code moved
//! into `model::training` and every output went through `atomic::AtomicFile`; a change here
//! is a change of behaviour and must be deliberate.
//!
//! Deliberate changes so far: issues 26 and 29 changed the map's and the completion's
//! metadata records (`lidar-mcap.map` gained `leave_one_out` and `voxel_filter`,
//! `lidar-mcap.completion` `coarse_source`; the code that makes the clouds of these runs did
//! not change). Issue 26's second round gave the embedded student new sampling defaults (2
//! samples, 4 steps, guidance at t ≤ 375), so the completion below names the old ones
//! (`--samples 1 --guidance-interval all`), and its record gained `guidance_interval`,
//! `guided_steps` and `samples`: every message is the previous binary's, byte for byte (checked
//! with `info --messages`), and only the record changed the file's hash. Before that, the completion's hash, twice. First when inference moved to its
//! own path (issue 15: plain rows and a register-tiled sparse convolution, the same network
//! with its sums in another order; `inference_path_equals_burn_path_on_lite_and_lidiff_presets`
//! holds the two to 1e-5 relative). Then when the convolution became register-blocked small
//! GEMMs over per-map tap pairs and the network's voxels were numbered in Morton order (the
//! same sums again in another order). Fused and unfused multiply-adds round differently, so
//! the completion's bytes are pinned for CPUs with FMA (AVX2 + FMA or AVX-512) only: the
//! kernel's AVX-512 and AVX2 builds give the same bits (`every_register_width_gives_the_same_
//! bits`), and the first hash, recorded on an AVX-512 machine, came out the same on an AVX2
//! one, dense layers (the `gemm` crate, which picks its own kernels per CPU) included. That
//! last part is one observation, not a guarantee: a CPU whose `gemm` kernels sum in another
//! order would fail here with every other test passing.

use sha2::{Digest, Sha256};

use crate::util::*;

fn sha256(path: &std::path::Path) -> String {
    Sha256::digest(std::fs::read(path).unwrap())
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

#[test]
fn simulate_ingest_map_and_unrefined_complete_give_the_recorded_bytes() {
    let dir = tempdir();
    let d = |name: &str| dir.path().join(name);
    let sim = d("sim");
    run_ok(&[
        "simulate",
        s(&sim),
        "--layout",
        "semantickitti",
        "--sequence",
        "00",
        "--frames",
        "3",
        "--azimuth-steps",
        "360",
        "--seed",
        "5",
    ]);
    let seq = sim.join("sequences/00");
    for (file, hash) in [
        (
            "calib.txt",
            "1bb615b4535ac73053be176ac1650fcfe7678ae8225d8999e5a822aa71655682",
        ),
        (
            "labels/000001.label",
            "2bbf6e8ef1ae18ac4a704c087620870901a3acc97ff656dfd0dea1af1ea8ad24",
        ),
        (
            "poses.txt",
            "a835d8ed015ef03e91ee8b03bf66148116ce6f86a0aacbbd90d8cfe5e8d5aa85",
        ),
        (
            "times.txt",
            "a6e9da312821de462a665ffb78af6ae8152260e33885919e1c50c38235283c86",
        ),
        (
            "velodyne/000000.bin",
            "2f711e83dedd934e18cbb4a1971a064307222201c58551ad17b2fd295fc5d2a6",
        ),
        (
            "velodyne/000002.bin",
            "a7d28539e565d2c0e9f1c663cf73958c842dffbd681dfa235fb231500108300e",
        ),
    ] {
        assert_eq!(sha256(&seq.join(file)), hash, "simulate: {file}");
    }
    let sk = fixtures().join("semantickitti-sim");
    let k360 = fixtures().join("kitti360-sim");
    run_ok(&[
        "ingest",
        "semantickitti",
        s(&sk),
        "--sequence",
        "00",
        "-o",
        s(&d("sk.mcap")),
    ]);
    run_ok(&[
        "ingest",
        "kitti360",
        s(&k360),
        "--sequence",
        "0000",
        "-o",
        s(&d("k360.mcap")),
    ]);
    run_ok(&["map", s(&d("sk.mcap")), s(&d("sk-map.mcap"))]);
    run_ok(&["map", s(&d("k360.mcap")), s(&d("k360-map.mcap"))]);
    run_ok(&[
        "complete",
        s(&d("sk-map.mcap")),
        s(&d("sk-c1.mcap")),
        "--steps",
        "1",
        "--seed",
        "3",
        "--no-refine",
        "--samples",
        "1",
        "--guidance-interval",
        "all",
    ]);
    for (file, hash) in [
        (
            "sk.mcap",
            "2383a504088d6f67458699e3128dddf608b0a8bacad1b5dee21013e16efdcb42",
        ),
        (
            "k360.mcap",
            "e990c91a71743d4790fc043da3556cdfbc0978f3c4d903eeb30331d8bb5bb75a",
        ),
        (
            "sk-map.mcap",
            "7a7a15996b6887d9212e69a1758d33e1a69e24fd9deb6b6715c3349bba83e630",
        ),
        (
            "k360-map.mcap",
            "223d13db445052284b59781b55ac58a7735f7077de3143e626ab9c5776bbea3d",
        ),
    ] {
        assert_eq!(sha256(&d(file)), hash, "{file}");
    }
    let completion = sha256(&d("sk-c1.mcap"));
    if fma() {
        assert_eq!(
            completion, "54b1fb2f26ad273fd7012247dc17dad932a3ef4871d3fbadbabff536eb8d7cd1",
            "sk-c1.mcap"
        );
    } else {
        eprintln!("no FMA: the completion's bytes are not pinned for this CPU ({completion})");
    }
}

/// Whether the convolution kernel takes a fused multiply-add path on this CPU.
fn fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
            || (std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma"))
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}
