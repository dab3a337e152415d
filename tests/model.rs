//! `train`, `distill` and `complete --model` through the binary, on the tiny preset.

use crate::util::*;

#[test]
fn train_resume_distill_and_complete_with_the_student() {
    let dir = tempdir();
    let ingest = dir.path().join("sim.mcap");
    let map = dir.path().join("map.mcap");
    let root = fixtures().join("semantickitti-sim");
    run_ok(&["ingest", "semantickitti", s(&root), "-o", s(&ingest)]);
    run_ok(&["map", s(&ingest), s(&map)]);

    let teacher = dir.path().join("teacher.safetensors");
    run_ok(&[
        "train",
        "--data",
        s(&map),
        "--preset",
        "tiny",
        "--steps",
        "4",
        "--checkpoint-every",
        "2",
        "-o",
        s(&teacher),
    ]);
    let csv = std::fs::read_to_string(dir.path().join("teacher.loss.csv")).unwrap();
    assert_eq!(csv.lines().count(), 5, "{csv}");
    // Resume to 6 steps: the log continues where it stopped.
    run_ok(&[
        "train",
        "--data",
        s(&map),
        "--preset",
        "tiny",
        "--steps",
        "6",
        "--resume",
        s(&teacher),
        "-o",
        s(&teacher),
    ]);
    let sidecar: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("teacher.json")).unwrap())
            .unwrap();
    assert_eq!(sidecar["role"], "teacher");
    assert_eq!(sidecar["training"]["step"], 6);
    let err = run_err(&[
        "train",
        "--data",
        s(&map),
        "--preset",
        "lite",
        "--steps",
        "8",
        "--resume",
        s(&teacher),
        "-o",
        s(&teacher),
    ]);
    assert!(err.contains("different configuration"), "{err}");
    // Fine-tuning from it: a fresh run of 2 steps (its own log), refused beside --resume and
    // for another preset.
    let tuned = dir.path().join("tuned.safetensors");
    let fine_tune = |preset| {
        vec![
            "train",
            "--data",
            s(&map),
            "--preset",
            preset,
            "--steps",
            "2",
            "--init",
            s(&teacher),
            "-o",
            s(&tuned),
        ]
    };
    run_ok(&fine_tune("tiny"));
    let sidecar: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("tuned.json")).unwrap())
            .unwrap();
    assert_eq!(sidecar["training"]["step"], 2);
    let csv = std::fs::read_to_string(dir.path().join("tuned.loss.csv")).unwrap();
    assert_eq!(csv.lines().count(), 3, "{csv}");
    let err = run_err(&fine_tune("lite"));
    assert!(err.contains("different configuration"), "{err}");
    let mut with_resume = fine_tune("tiny");
    with_resume.extend(["--resume", s(&teacher)]);
    let err = run_err(&with_resume);
    assert!(err.contains("--resume"), "{err}");
    // Fine-tuned to condition on 4x the tiny preset's 256 scan points: the sidecar and the
    // completion record say so, and fewer than the scene starts from is refused.
    let mut denser = fine_tune("tiny");
    denser.extend(["--condition-points", "1024"]);
    run_ok(&denser);
    let sidecar: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("tuned.json")).unwrap())
            .unwrap();
    assert_eq!(sidecar["config"]["condition_points"], 1024);
    let dense_out = dir.path().join("dense.mcap");
    run_ok(&[
        "complete",
        s(&map),
        s(&dense_out),
        "--model",
        s(&tuned),
        "--steps",
        "2",
        "--samples",
        "2",
        "--limit",
        "1",
        "--no-refine",
    ]);
    let json: serde_json::Value =
        serde_json::from_str(&run_ok(&["info", s(&dense_out), "--json"])).unwrap();
    let record = &json["metadata"]["lidar-mcap.completion"];
    assert_eq!(record["condition_points"], "1024", "{record}");
    assert_eq!(record["scan_points"], "256", "{record}");
    let mut sparser = fine_tune("tiny");
    sparser.extend(["--condition-points", "100"]);
    let err = run_err(&sparser);
    assert!(err.contains("condition_points"), "{err}");

    let student = dir.path().join("student.safetensors");
    let trace = dir.path().join("trace.mcap");
    run_ok(&[
        "distill",
        s(&map),
        "--teacher",
        s(&teacher),
        "-o",
        s(&student),
        "--steps",
        "3",
        "--trace",
        s(&trace),
        "--trace-every",
        "2",
        "--coverage-weight",
        "0.5",
    ]);
    let sidecar: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("student.json")).unwrap())
            .unwrap();
    assert_eq!(sidecar["role"], "student");
    let msgs = messages(&trace);
    let losses: Vec<_> = msgs.iter().filter(|m| m.0 == "/distill/losses").collect();
    assert_eq!(losses.len(), 3);
    let first: serde_json::Value = serde_json::from_slice(&losses[0].5).unwrap();
    assert!(
        first["kl"].is_number()
            && first["scene_wise"].as_f64().unwrap() > 0.0
            && first["coverage"].as_f64().unwrap() > 0.0,
        "{first}"
    );
    assert_eq!(
        msgs.iter()
            .filter(|m| m.0 == "/distill/student_points")
            .count(),
        2,
        "iterations 0 and 2"
    );

    let out = dir.path().join("completed.mcap");
    let err = run_err(&[
        "complete",
        s(&map),
        s(&out),
        "--model",
        s(&student),
        "--steps",
        "3",
    ]);
    assert!(err.contains("1, 2, 4 or 8 steps"), "{err}");
    run_ok(&[
        "complete",
        s(&map),
        s(&out),
        "--model",
        s(&student),
        "--steps",
        "1",
        "--cfg",
        "1",
    ]);
    let json: serde_json::Value =
        serde_json::from_str(&run_ok(&["info", s(&out), "--json"])).unwrap();
    assert_eq!(json["metadata"]["lidar-mcap.completion"]["role"], "student");
    assert_eq!(
        json["metadata"]["lidar-mcap.completion"]["timesteps"],
        "999"
    );
}
