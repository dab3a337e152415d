//! The simulator's benchmark (`lidar-mcap bench simulate`).

use crate::bench::{BenchRow, time_runs};
use crate::error::{Error, Result};

use super::{DEFAULT_AZIMUTH_STEPS, SimulateOptions, Simulation, simulate};

fn thread_pool(threads: usize) -> Result<rayon::ThreadPool> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| Error::invalid(format!("cannot start a {threads}-thread pool: {e}")))
}

/// CPU seconds this process has used (user + system, all threads), from `/proc/self/stat`
/// (Linux, 100 ticks per second). The benchmark machines are shared: CPU time says what a run
/// cost even when other processes stretch its wall-clock time.
fn process_cpu_secs() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let fields: Vec<&str> = stat.rsplit_once(')')?.1.split_whitespace().collect();
    let user: f64 = fields.get(11)?.parse().ok()?;
    let system: f64 = fields.get(12)?.parse().ok()?;
    Some((user + system) / 100.0)
}

fn cpu_note(cpu_secs: Option<f64>, per: usize) -> String {
    match cpu_secs {
        Some(cpu) => format!("CPU {:.4} s each (all threads)", cpu / per.max(1) as f64),
        None => "CPU time not available".to_string(),
    }
}

/// Benchmarks the simulator at full resolution (64 × 2083 rays): scene generation, one sweep on
/// one and two threads, and `simulate` end to end (writing SemanticKITTI files to a temporary
/// folder) on one and two threads. Wall-clock medians; the notes add CPU time per sweep.
pub fn benchmark(runs: usize) -> Result<Vec<BenchRow>> {
    let runs = runs.max(1);
    let frames = 50;
    let mut rows = Vec::new();
    let (scene_runs, simulation) = time_runs(runs.min(3), || {
        Simulation::new(7, frames, DEFAULT_AZIMUTH_STEPS, 0.1)
    });
    let simulation = simulation.ok_or_else(|| Error::invalid("no benchmark run"))??;
    rows.push(BenchRow::new(
        "sim: scene generation (50-frame street)",
        "s",
        scene_runs,
        format!("{} primitives in the static Bvhs", simulation.scene_parts()),
    ));
    // The first scan of a stretch builds its static hierarchies; keep that out of the timings.
    simulation.scan(0)?;
    for threads in [1, 2] {
        let pool = thread_pool(threads)?;
        let mut points = 0;
        let mut index = 0;
        let cpu_start = process_cpu_secs();
        let (seconds, _) = time_runs(runs, || {
            let scan = pool.install(|| simulation.scan(index % frames));
            index += 1;
            points = scan.map(|s| s.points.len()).unwrap_or(0);
        });
        let cpu = process_cpu_secs()
            .zip(cpu_start)
            .map(|(end, start)| end - start);
        rows.push(BenchRow::new(
            format!("sim: one sweep (ray casting + sensor model), {threads} thread(s)"),
            "s",
            seconds,
            format!(
                "{} rays, {points} points; {}; target <= 0.03 s on 2 threads",
                simulation.sensor().rays(),
                cpu_note(cpu, runs)
            ),
        ));
    }
    let out_dir = tempfile::tempdir().map_err(|source| Error::io(std::env::temp_dir(), source))?;
    let scans = 20;
    for threads in [1, 2] {
        let pool = thread_pool(threads)?;
        let options = SimulateOptions {
            out_dir: out_dir.path().to_path_buf(),
            frames: scans,
            ..SimulateOptions::default()
        };
        let mut per_scan = Vec::new();
        let mut throughput = Vec::new();
        let cpu_start = process_cpu_secs();
        let repeats = runs.min(3);
        for _ in 0..repeats {
            let summary = pool.install(|| simulate(&options, &mut |_, _| {}))?;
            per_scan.push(summary.seconds_per_scan);
            throughput.push(summary.frames as f64 / summary.total_secs);
        }
        let cpu = process_cpu_secs()
            .zip(cpu_start)
            .map(|(end, start)| end - start);
        rows.push(BenchRow::new(
            format!("sim: end to end per scan (sweep + write .bin/.label), {threads} thread(s)"),
            "s",
            per_scan,
            format!(
                "{} incl. scene generation; target <= 0.1 s on 1 thread (the sensor's 10 Hz)",
                cpu_note(cpu, repeats * scans)
            ),
        ));
        rows.push(BenchRow::new(
            format!("sim: simulate throughput incl. scene generation, {threads} thread(s)"),
            "scans/s",
            throughput,
            format!("{scans} scans per run, SemanticKITTI layout"),
        ));
    }
    Ok(rows)
}
