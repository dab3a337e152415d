//! Hostile input and hostile environments: a table of malformed inputs and odd targets across
//! every command. Each case runs the real binary and asserts the exit status (1, or 2 for a
//! usage error), that stderr names the file or flag and the problem, that nothing panicked,
//! that no output or temp file was left, that it finished within a time bound, and that its
//! peak RSS stayed under 200 MiB.

use std::io::Read;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::util::{bin, run_ok, s};

use craft::prepare;

/// Peak RSS every bad input must stay under.
const MAX_RSS_MIB: f64 = 200.0;

/// What a finished run looked like.
struct Finished {
    code: Option<i32>,
    signal: Option<i32>,
    stdout: String,
    stderr: String,
    rss_mib: f64,
    seconds: f64,
}

/// Runs the binary with a deadline, measuring its peak RSS with `wait4`. The count is an upper
/// bound: the child is spawned with vfork, so its peak starts from the test process's own
/// resident pages before `exec` replaces them.
// Reaped by `wait4` (which also gives the RSS), not by `Child::wait`.
#[allow(clippy::zombie_processes)]
fn run_measured(args: &[String], deadline: Duration) -> Finished {
    let start = Instant::now();
    let mut child = Command::new(bin())
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn lidar-mcap");
    let pid = child.id() as libc::pid_t;
    let mut out = child.stdout.take().unwrap();
    let mut err = child.stderr.take().unwrap();
    let out_reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = out.read_to_string(&mut s);
        s
    });
    let err_reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = err.read_to_string(&mut s);
        s
    });
    let mut status = 0;
    // SAFETY: plain FFI calls on a child we spawned; `rusage` is plain old data.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    loop {
        let done = unsafe { libc::wait4(pid, &mut status, libc::WNOHANG, &mut usage) };
        if done == pid {
            break;
        }
        if start.elapsed() > deadline {
            unsafe { libc::kill(pid, libc::SIGKILL) };
            unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
            panic!("lidar-mcap {args:?} did not finish within {deadline:?} (killed)");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let exit = std::process::ExitStatus::from_raw(status);
    Finished {
        code: exit.code(),
        signal: exit.signal(),
        stdout: out_reader.join().unwrap(),
        stderr: err_reader.join().unwrap(),
        rss_mib: usage.ru_maxrss as f64 / 1024.0,
        seconds: start.elapsed().as_secs_f64(),
    }
}

/// One malformed input.
pub(super) struct Case {
    name: &'static str,
    args: Vec<String>,
    /// 1 for an error, 2 for a usage error.
    code: i32,
    /// Each must appear in stderr (the file or flag, and the problem).
    says: Vec<String>,
    /// Folders that must hold exactly `left` afterwards (no output, no temp file).
    clean: Vec<(PathBuf, Vec<String>)>,
}

/// The arguments of a case, each turned into a `String`.
macro_rules! a {
    ($($e:expr),* $(,)?) => { vec![$(($e).to_string()),*] };
}

pub(super) fn case(name: &'static str, args: Vec<String>, code: i32, says: &[&str]) -> Case {
    Case {
        name,
        args,
        code,
        says: says.iter().map(|a| a.to_string()).collect(),
        clean: Vec::new(),
    }
}

impl Case {
    /// `dir` must hold exactly `left` after the run.
    fn leaves(mut self, dir: &Path, left: &[&str]) -> Self {
        self.clean.push((
            dir.to_path_buf(),
            left.iter().map(|s| s.to_string()).collect(),
        ));
        self
    }
}

fn names_in(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

mod craft;
mod readers;
mod stages;

#[test]
fn malformed_inputs_fail_cleanly_with_bounded_time_and_memory() {
    let (_tmp, k) = craft::Crafted::new();
    let mut cases = readers::cases(&k);
    cases.extend(stages::cases(&k));
    let cases: Vec<Case> = cases.into_iter().map(|c| c.leaves(&k.out, &[])).collect();
    assert!(cases.len() >= 40, "{} cases", cases.len());

    let mut failures = Vec::new();
    let mut worst = (0.0f64, "");
    for c in &cases {
        let r = run_measured(&c.args, Duration::from_secs(60));
        let mut problems = Vec::new();
        if r.code != Some(c.code) {
            problems.push(format!(
                "exit {:?} (signal {:?}), expected {}",
                r.code, r.signal, c.code
            ));
        }
        for want in &c.says {
            if !r.stderr.contains(want.as_str()) {
                problems.push(format!("stderr lacks {want:?}"));
            }
        }
        if r.stderr.contains("panicked") || r.stderr.contains("RUST_BACKTRACE") {
            problems.push("panic text".into());
        }
        if r.rss_mib > MAX_RSS_MIB {
            problems.push(format!("peak RSS {:.0} MiB", r.rss_mib));
        }
        for (dir, left) in &c.clean {
            let names = names_in(dir);
            if &names != left {
                problems.push(format!("left {names:?} in {}", dir.display()));
                for n in names {
                    let _ = std::fs::remove_dir_all(dir.join(&n));
                    let _ = std::fs::remove_file(dir.join(&n));
                }
            }
        }
        if r.rss_mib > worst.0 {
            worst = (r.rss_mib, c.name);
        }
        if !problems.is_empty() {
            failures.push(format!(
                "{}: {}\n  args {:?}\n  stderr: {}\n  stdout: {}",
                c.name,
                problems.join("; "),
                c.args,
                r.stderr.trim(),
                r.stdout.trim()
            ));
        }
        eprintln!("{:5.1} s {:6.1} MiB  {}", r.seconds, r.rss_mib, c.name);
    }
    eprintln!(
        "{} cases, worst peak RSS {:.1} MiB ({})",
        cases.len(),
        worst.0,
        worst.1
    );
    assert!(
        failures.is_empty(),
        "{} of {} cases failed:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );

    // The inputs that were named as outputs are untouched.
    assert_eq!(std::fs::read(&k.own_poses_file).unwrap(), k.poses_before);
    assert_eq!(std::fs::read(&k.own_map).unwrap(), k.own_map_before);
}

#[test]
fn stdout_errors_exit_0_on_a_closed_pipe_and_1_on_a_full_disk() {
    let (_tmp, inp) = prepare();
    // A reader that closes the pipe after 10 bytes.
    let mut child = Command::new(bin())
        .args(["info", "--json", s(&inp.map)])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut first = [0u8; 10];
    child
        .stdout
        .as_mut()
        .unwrap()
        .read_exact(&mut first)
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(!String::from_utf8_lossy(&out.stderr).contains("panicked"));

    for args in [
        vec!["info", s(&inp.map)],
        vec!["info", "--json", s(&inp.map)],
        vec!["info", "--messages", s(&inp.map)],
        vec!["info", "--check", s(&inp.map)],
        vec![
            "eval",
            s(&inp.map),
            "--prediction",
            "/velodyne/points",
            "--json",
        ],
    ] {
        let full = std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/full")
            .unwrap();
        let out = Command::new(bin())
            .args(&args)
            .stdout(full)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
        assert!(
            err.contains("standard output") && !err.contains("panicked"),
            "{err}"
        );
    }
}

#[test]
fn files_without_a_summary_section_are_read_in_one_pass() {
    let (_tmp, inp) = prepare();
    // Rewrite the ingested file unindexed: no summary, no statistics.
    let unindexed = inp.dir.join("unindexed.mcap");
    {
        let bytes = std::fs::read(&inp.sim).unwrap();
        let mut w = mcap::WriteOptions::new()
            .emit_summary_records(false)
            .emit_summary_offsets(false)
            .emit_statistics(false)
            .use_chunks(false)
            .create(std::io::BufWriter::new(
                std::fs::File::create(&unindexed).unwrap(),
            ))
            .unwrap();
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            w.write(&m.unwrap()).unwrap();
        }
        w.finish().unwrap();
    }
    assert!(summary_of_opt(&unindexed).is_none_or(|s| s.stats.is_none()));
    let text = run_ok(&["info", s(&unindexed)]);
    assert!(text.contains("read from the data section"), "{text}");
    let json: serde_json::Value =
        serde_json::from_str(&run_ok(&["info", "--json", s(&unindexed)])).unwrap();
    let indexed: serde_json::Value =
        serde_json::from_str(&run_ok(&["info", "--json", s(&inp.sim)])).unwrap();
    assert_eq!(json["messages"], indexed["messages"]);
    assert_eq!(json["indexed"], false);
    // The stages stream it all the same.
    let map = inp.dir.join("unindexed-map.mcap");
    run_ok(&["map", s(&unindexed), s(&map)]);
    assert!(map.is_file());
}

fn summary_of_opt(path: &Path) -> Option<mcap::Summary> {
    let bytes = std::fs::read(path).unwrap();
    mcap::Summary::read(&bytes).ok().flatten()
}

#[test]
fn killing_a_stage_leaves_the_destination_untouched_and_a_rerun_succeeds() {
    let (_tmp, inp) = prepare();
    let out_dir = inp.dir.join("kill");
    std::fs::create_dir_all(&out_dir).unwrap();
    for (stage, args) in [
        (
            "complete",
            vec![
                "complete",
                s(&inp.map),
                "DEST",
                "--steps",
                "8",
                "--no-refine",
            ],
        ),
        ("map", vec!["map", s(&inp.sim), "DEST"]),
    ] {
        let dest = out_dir.join(format!("{stage}.mcap"));
        std::fs::write(&dest, b"the old file").unwrap();
        let args: Vec<&str> = args
            .iter()
            .map(|a| if *a == "DEST" { s(&dest) } else { a })
            .collect();
        let mut child = Command::new(bin())
            .args(&args)
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        // Kill it once its temporary output exists (it is writing).
        let start = Instant::now();
        while !names_in(&out_dir).iter().any(|n| n.contains(".partial")) {
            assert!(
                start.elapsed() < Duration::from_secs(60),
                "{stage}: no temp file appeared"
            );
            std::thread::sleep(Duration::from_millis(2));
        }
        child.kill().unwrap();
        child.wait().unwrap();
        assert_eq!(
            std::fs::read(&dest).unwrap(),
            b"the old file",
            "{stage}: destination replaced"
        );
        // A new destination does not appear either, and the leftover does not block a rerun.
        let fresh = out_dir.join(format!("{stage}-fresh.mcap"));
        assert!(!fresh.exists());
        let rerun: Vec<&str> = args
            .iter()
            .map(|a| if *a == s(&dest) { s(&fresh) } else { a })
            .collect();
        run_ok(&rerun);
        let rerun_dest: Vec<&str> = args.to_vec();
        run_ok(&rerun_dest);
        assert_ne!(std::fs::read(&dest).unwrap(), b"the old file");
    }
}

#[test]
fn eval_after_a_limited_complete_reports_the_uncompleted_scans_in_one_line() {
    let (_tmp, inp) = prepare();
    let completed = inp.dir.join("limited.mcap");
    run_ok(&[
        "complete",
        s(&inp.map),
        s(&completed),
        "--steps",
        "1",
        "--limit",
        "2",
        "--no-refine",
    ]);
    for extra in [vec![], vec!["--max-scans", "2"], vec!["--max-frames", "2"]] {
        let mut args = vec!["eval", s(&completed)];
        args.extend(&extra);
        let text = run_ok(&args);
        assert!(
            !text.lines().any(|l| l.starts_with("skipped ")),
            "{extra:?}: no scan is listed as skipped: {text}"
        );
        let mut json_args = args.clone();
        json_args.push("--json");
        let json: serde_json::Value = serde_json::from_str(&run_ok(&json_args)).unwrap();
        assert_eq!(json["summary"]["frames"], 2, "{extra:?}");
        assert_eq!(json["summary"]["skipped"], 0, "{extra:?}");
        // Without a limit the two scans the fixture has beyond the completed ones are counted
        // once; with --max-scans 2 they were never asked for.
        let expected = if extra.is_empty() { 2 } else { 0 };
        assert_eq!(json["summary"]["no_prediction"], expected, "{extra:?}");
    }
}

/// Inputs the fuzzer found (`fuzz/`): records of a few hundred bytes declaring a 4 GiB string,
/// which `mcap`'s parser reserved up front (under a 1.5 GB address-space limit the build before
/// the fix aborted, status 134), and an attachment that ends before its CRC, on which the
/// parser panicked (status 101). Now each is an error naming the record.
#[test]
fn fuzzer_findings_are_errors_not_aborts() {
    let tmp = crate::util::tempdir();
    let dir = tmp.path();
    for name in [
        "mcap_summary-4gib-string.mcap",
        "mcap_stream-4gib-string.mcap",
    ] {
        let input = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fuzz_regressions")
            .join(name);
        for command in ["info", "map"] {
            let output = dir.join("out.mcap");
            let script = format!(
                "ulimit -v 1500000; exec {} {command} {} {}",
                bin(),
                s(&input),
                if command == "map" { s(&output) } else { "" }
            );
            let out = Command::new("bash")
                .arg("-c")
                .arg(&script)
                .output()
                .unwrap();
            let err = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(1), "{name} {command}: {err}");
            assert!(
                err.contains(name) && err.contains("runs past the record"),
                "{err}"
            );
            assert!(!output.exists());
        }
    }
}
