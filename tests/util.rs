//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The binary under test: this build's, or the one `LIDAR_MCAP_BIN` names (to run the
/// tests against another build, e.g. an older commit's, as evidence that a test can fail).
pub fn bin() -> &'static str {
    static BIN: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    BIN.get_or_init(|| {
        std::env::var("LIDAR_MCAP_BIN")
            .unwrap_or_else(|_| env!("CARGO_BIN_EXE_lidar-mcap").to_string())
    })
}

/// `../shared/data/semantickitti-real`, read in place (never copied: licence).
pub fn real_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/semantickitti-real")
}

pub fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures")
}

/// Runs the binary with `args`, returning the output (whatever the exit code).
pub fn run(args: &[&str]) -> Output {
    Command::new(bin())
        .args(args)
        .output()
        .expect("spawn lidar-mcap")
}

/// Runs and asserts success, returning stdout.
pub fn run_ok(args: &[&str]) -> String {
    let out = run(args);
    assert!(
        out.status.success(),
        "lidar-mcap {:?} failed:\n{}",
        args,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Runs and asserts failure, returning stderr.
pub fn run_err(args: &[&str]) -> String {
    let out = run(args);
    assert!(
        !out.status.success(),
        "lidar-mcap {args:?} unexpectedly succeeded"
    );
    String::from_utf8_lossy(&out.stderr).into_owned()
}

pub fn tempdir() -> tempfile::TempDir {
    tempfile::tempdir().expect("temp dir")
}

pub fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// (topic, schema name, log_time, publish_time, sequence, data) of a message.
pub type Message = (String, String, u64, u64, u32, Vec<u8>);

/// Every message of an MCAP file.
pub fn messages(path: &Path) -> Vec<Message> {
    let bytes = std::fs::read(path).expect("read mcap");
    mcap::MessageStream::new(&bytes)
        .expect("mcap stream")
        .map(|m| {
            let m = m.expect("message");
            let schema = m
                .channel
                .schema
                .as_ref()
                .map(|s| s.name.clone())
                .unwrap_or_default();
            (
                m.channel.topic.clone(),
                schema,
                m.log_time,
                m.publish_time,
                m.sequence,
                m.data.into_owned(),
            )
        })
        .collect()
}

/// Copies a folder tree (for tests that corrupt a copy of a fixture).
pub fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_tree(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), &target).unwrap();
        }
    }
}

/// No file other than `allowed` exists in `dir` (no half-written output, no temp leftovers).
pub fn assert_only(dir: &Path, allowed: &[&str]) {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    let mut allowed: Vec<String> = allowed.iter().map(|s| s.to_string()).collect();
    allowed.sort();
    assert_eq!(names, allowed, "unexpected files in {}", dir.display());
}

/// The simulated SemanticKITTI fixture ingested and mapped in a fresh temp folder:
/// (folder, ingested MCAP, map MCAP).
pub fn ingested_and_mapped() -> (tempfile::TempDir, PathBuf, PathBuf) {
    let dir = tempdir();
    let scans = dir.path().join("sim.mcap");
    let map = dir.path().join("map.mcap");
    ingest_fixture(&scans, &[]);
    run_ok(&["map", s(&scans), s(&map)]);
    (dir, scans, map)
}

/// `ingest` of the simulated SemanticKITTI fixture's sequence 00 into `out`, with `extra` flags.
pub fn ingest_fixture(out: &Path, extra: &[&str]) {
    let root = fixtures().join("semantickitti-sim");
    let mut args = vec!["ingest", "semantickitti", s(&root), "--sequence", "00"];
    args.extend_from_slice(extra);
    args.extend(["-o", s(out)]);
    run_ok(&args);
}
