use super::*;
use crate::model::Loadable;
use crate::model::checkpoint::parameter_values;
use crate::model::config::Preset;
use crate::model::synthetic::synthetic_pair;
use crate::model::train::TrainingPair;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn tiny_teacher(dir: &Path) -> PathBuf {
    let config = ModelConfig::preset(Preset::Tiny);
    let network = DiffusionNetwork::new(&config, 7, &Device::flex()).unwrap();
    let path = dir.join("teacher.safetensors");
    let sidecar = Sidecar::teacher(config, None);
    checkpoint::save(&network, &sidecar, &path).unwrap();
    path
}

fn pairs() -> Vec<TrainingPair> {
    (0..2).map(|s| synthetic_pair(s, 10.0, 0.25, 16)).collect()
}

#[test]
fn surrogate_gradient_equals_g_and_the_research_codes_is_zero() {
    let device = training_device();
    let x0: Vec<f32> = (0..12).map(|i| (i as f32 * 0.37).sin() * 4.0).collect();
    let g: Vec<f32> = (0..12).map(|i| (i as f32 * 0.91).cos() - 0.2).collect();
    let x = Tensor::<2>::from_data(TensorData::new(x0.clone(), [4, 3]), &device).require_grad();
    let gt = Tensor::<2>::from_data(TensorData::new(g.clone(), [4, 3]), &device);
    let grads = gradient_surrogate(x.clone(), gt).backward();
    let found = tensor_values(x.grad(&grads).unwrap()).unwrap();
    for (a, b) in found.iter().zip(&g) {
        assert!((a - b).abs() < 1e-6, "{found:?} vs {g:?}");
    }
    // ScoreLiDAR's public surrogate ((ε_θ − ε_φ)·(x_t − x0)).mean() with x_t = x0 + σε:
    // the ε predictions are constants, and x_t − x0 does not depend on x0.
    let x = Tensor::<2>::from_data(TensorData::new(x0, [4, 3]), &device).require_grad();
    let noise = Tensor::<2>::from_data(TensorData::new(vec![0.5f32; 12], [4, 3]), &device);
    let eps_difference = Tensor::<2>::from_data(TensorData::new(g, [4, 3]), &device);
    let x_t = x.clone() + noise * 0.9;
    let public = (eps_difference * (x_t - x.clone())).mean();
    let grads = public.backward();
    let zero = x
        .grad(&grads)
        .map(|t| tensor_values(t).unwrap())
        .unwrap_or_else(|| vec![0.0; 12]);
    assert!(zero.iter().all(|&v| v == 0.0), "{zero:?}");
}

#[test]
fn the_training_sampler_is_the_one_step_completion() {
    let dir = tempfile::tempdir().unwrap();
    let teacher = tiny_teacher(dir.path());
    let model = CompletionModel::load(&teacher).unwrap();
    let pair = &pairs()[0];
    let mut options = SampleOptions::new(1);
    options.cfg_weight = 1.0;
    options.seed = 11;
    let completed = model.complete(&pair.scan, &options).unwrap();
    // complete()'s inputs for this seed: the prepared scan, and y from seed + 1.
    let config = model.config();
    let prepared = model.prepare_scan(&pair.scan, 11).unwrap();
    let x_init = repeat_to_count(&prepared.anchor, config.scene_points);
    let y = standard_normal(x_init.len() * 3, &mut ChaCha8Rng::seed_from_u64(12));
    let condition = model
        .network()
        .condition_encoder
        .encode(&prepared.condition, config, &Device::flex())
        .unwrap();
    let sampled = one_step_sample(
        &model.network().denoiser,
        &x_init,
        &y,
        &condition,
        config,
        model.schedule(),
    )
    .unwrap();
    let sampled = points_from_values(&tensor_values(sampled).unwrap());
    assert_eq!(sampled.len(), completed.len());
    let worst = sampled
        .iter()
        .zip(&completed)
        .flat_map(|(a, b)| (0..3).map(move |k| (a[k] - b[k]).abs()))
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-4, "largest difference {worst} m");
}

#[test]
fn distilling_a_tiny_teacher_runs_saves_and_reloads_as_a_student() {
    let dir = tempfile::tempdir().unwrap();
    let teacher = tiny_teacher(dir.path());
    let output = dir.path().join("student.safetensors");
    let mut config = DistillConfig::new(4, &output);
    config.run.checkpoint_every = 2;
    config.run.learning_rate = 1e-3;
    config.artifacts.loss_csv = Some(dir.path().join("losses.csv"));
    config.artifacts.loss_plot = Some(dir.path().join("losses.png"));
    let mut distiller = Distiller::new(&teacher, config).unwrap();
    let initial = parameter_values(&distiller.student);
    let pairs = pairs();
    for i in 0..4 {
        let pair = &pairs[i % pairs.len()];
        let losses = distiller.step(&pair.scan, &pair.ground_truth).unwrap();
        eprintln!("{losses}");
        assert_eq!(losses.step, i + 1);
        assert!(losses.auxiliary.is_finite() && losses.kl.is_finite());
        assert!(losses.scene_wise.is_finite() && losses.scene_wise > 0.0);
        let point = losses.point_wise.unwrap();
        assert!(point.is_finite() && point > 0.0);
        // tiny: 2048 scene points → at most 68 key points.
        assert!(losses.keypoints > 0 && losses.keypoints <= 68);
        assert!(losses.total_student.is_finite());
    }
    assert!(distiller.is_finished());
    let pair = &pairs[0];
    assert!(distiller.step(&pair.scan, &pair.ground_truth).is_err());
    assert_ne!(parameter_values(&distiller.student), initial);

    // The checkpoint loads as a student and samples in 1, 2, 4 and 8 steps.
    let student = CompletionModel::load(&output).unwrap();
    assert_eq!(student.role(), ModelRole::Student);
    assert_eq!(student.sidecar().training.as_ref().unwrap().step, 4);
    for steps in [1, 2, 4, 8] {
        let mut options = SampleOptions::new(steps);
        options.cfg_weight = 2.0;
        let completed = student.complete(&pair.scan, &options).unwrap();
        assert_eq!(completed.len(), student.config().scene_points);
        assert!(completed.iter().flatten().all(|v| v.is_finite()));
    }
    let one = distiller.student_sample(&pair.scan, 1, 3).unwrap();
    let mut options = SampleOptions::new(1);
    options.cfg_weight = 1.0;
    options.seed = 3;
    assert_eq!(one, student.complete(&pair.scan, &options).unwrap());
    // The condition encoder stayed the teacher's.
    let teacher_model = CompletionModel::load(&teacher).unwrap();
    assert_eq!(
        parameter_values(&student.network().condition_encoder),
        parameter_values(&teacher_model.network().condition_encoder)
    );
    let csv = std::fs::read_to_string(dir.path().join("losses.csv")).unwrap();
    assert_eq!(csv.lines().count(), 5);
    assert!(
        std::fs::metadata(dir.path().join("losses.png"))
            .unwrap()
            .len()
            > 1000
    );
    assert!(auxiliary_path(&output).exists());
    assert_eq!(read_state(&output).unwrap().step, 4);
    // A student is not a teacher.
    assert!(
        Distiller::new(
            &output,
            DistillConfig::new(4, dir.path().join("x.safetensors"))
        )
        .is_err()
    );
}

#[test]
fn the_kl_term_alone_changes_the_student() {
    let dir = tempfile::tempdir().unwrap();
    let teacher = tiny_teacher(dir.path());
    let mut config = DistillConfig::new(2, dir.path().join("student.safetensors"));
    config.structural = false;
    config.run.learning_rate = 1e-2;
    config.run.checkpoint_every = 0;
    let mut distiller = Distiller::new(&teacher, config).unwrap();
    let initial = parameter_values(&distiller.student.denoiser);
    let pair = &pairs()[0];
    for _ in 0..2 {
        let losses = distiller.step(&pair.scan, &pair.ground_truth).unwrap();
        assert_eq!(losses.point_wise, None);
        assert_eq!(losses.keypoints, 0);
        assert!(losses.kl > 0.0);
        assert_eq!(losses.total_student, losses.kl);
    }
    let after = parameter_values(&distiller.student.denoiser);
    let change = initial
        .iter()
        .zip(&after)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(change > 1e-7, "largest weight change {change}");
}

#[test]
fn resuming_reproduces_an_uninterrupted_run() {
    let dir = tempfile::tempdir().unwrap();
    let teacher = tiny_teacher(dir.path());
    let pairs = pairs();
    // One iteration per scan, cycling: the scan follows from the iteration number.
    let run_until = |distiller: &mut Distiller, until: usize| {
        while distiller.completed_steps() < until {
            let pair = &pairs[distiller.completed_steps() % pairs.len()];
            distiller.step(&pair.scan, &pair.ground_truth).unwrap();
        }
    };
    let mut straight = DistillConfig::new(4, dir.path().join("straight.safetensors"));
    straight.run.learning_rate = 1e-3;
    straight.run.checkpoint_every = 2;
    let mut straight_run = Distiller::new(&teacher, straight.clone()).unwrap();
    run_until(&mut straight_run, 4);

    let mut half = straight.clone();
    half.artifacts.output = dir.path().join("half.safetensors");
    half.artifacts.loss_csv = Some(dir.path().join("half.csv"));
    let mut stopped = Distiller::new(&teacher, half.clone()).unwrap();
    run_until(&mut stopped, 3);
    // Interrupted after iteration 3: the checkpoint on disk is iteration 2's.
    drop(stopped);
    let mut resumed = half.clone();
    resumed.artifacts.resume = Some(half.artifacts.output.clone());
    let mut resumed_run = Distiller::new(&teacher, resumed).unwrap();
    assert_eq!(resumed_run.first_step(), 2);
    run_until(&mut resumed_run, 4);
    assert_eq!(
        parameter_values(&straight_run.student),
        parameter_values(&resumed_run.student)
    );
    assert_eq!(
        parameter_values(&straight_run.auxiliary),
        parameter_values(&resumed_run.auxiliary)
    );
    // The resumed log keeps rows 1-2 and continues; row 3 of the interrupted run is gone.
    let csv = std::fs::read_to_string(dir.path().join("half.csv")).unwrap();
    let steps: Vec<&str> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap())
        .collect();
    assert_eq!(steps, vec!["1", "2", "3", "4"]);
    assert_eq!(resumed_run.history().len(), 4);
    // A finished run cannot be resumed.
    let mut again = half.clone();
    again.artifacts.resume = Some(half.artifacts.output.clone());
    assert!(Distiller::new(&teacher, again).is_err());
}

/// `--teacher-cfg`: the KL term is taken against the guided teacher score, so the first
/// iteration (student = auxiliary = teacher) already has a KL gradient, and the student's
/// sidecar records W, which makes it sample without guidance by default.
#[test]
fn a_guided_teacher_score_drives_the_student_and_is_recorded() {
    let dir = tempfile::tempdir().unwrap();
    let teacher = tiny_teacher(dir.path());
    let pair = &pairs()[0];
    let kl_at = |w: f32, name: &str| {
        let output = dir.path().join(name);
        let mut config = DistillConfig::new(1, &output);
        config.teacher_cfg = w;
        config.run.checkpoint_every = 0;
        let mut distiller = Distiller::new(&teacher, config).unwrap();
        let losses = distiller.step(&pair.scan, &pair.ground_truth).unwrap();
        (losses.kl, CompletionModel::load(&output).unwrap())
    };
    let (unguided, plain) = kl_at(1.0, "plain.safetensors");
    let (guided, student) = kl_at(3.0, "guided.safetensors");
    // Identical networks: the only KL of the unguided run comes from the auxiliary model's
    // one step, the guided run adds (W − 1)(ε_c − ε_u).
    assert!(
        guided > 10.0 * unguided.max(1e-12),
        "{guided} vs {unguided}"
    );
    assert_eq!(plain.sidecar().teacher_cfg, Some(1.0));
    assert_eq!(student.sidecar().teacher_cfg, Some(3.0));
    let defaults = |m: &CompletionModel| {
        m.sample_options(None, None, None, 0, crate::model::Solver::default())
            .unwrap()
            .cfg_weight
    };
    assert_eq!(defaults(&plain), 2.0);
    assert_eq!(defaults(&student), 1.0);
    let teacher = CompletionModel::load(&teacher).unwrap();
    assert_eq!(defaults(&teacher), 4.0);
    // A teacher samples with any count up to its diffusion steps, and no more.
    let steps = teacher.config().diffusion_steps;
    assert_eq!(teacher.timesteps(steps).unwrap().len(), steps);
    let err = teacher.timesteps(steps + 1).unwrap_err().to_string();
    assert!(err.contains("at most"), "{err}");
    assert!(student.timesteps(3).is_err() && student.timesteps(8).is_ok());
}

/// `--guided-regression` from a student: the student's conditional prediction moves towards
/// the frozen model's guided one (the loss falls on a fixed example), and the result is a
/// student that records W.
#[test]
fn guided_regression_turns_a_guided_student_into_a_guidance_free_one() {
    let dir = tempfile::tempdir().unwrap();
    let teacher = tiny_teacher(dir.path());
    // A student to start from: one plain distillation iteration.
    let first = dir.path().join("first.safetensors");
    let mut config = DistillConfig::new(1, &first);
    config.run.checkpoint_every = 0;
    let pair = &pairs()[0];
    Distiller::new(&teacher, config)
        .unwrap()
        .step(&pair.scan, &pair.ground_truth)
        .unwrap();
    // Plain distillation refuses a student as the frozen model; guidance regression takes it.
    let plain = DistillConfig::new(1, dir.path().join("x.safetensors"));
    assert!(Distiller::new(&first, plain).is_err());
    let output = dir.path().join("free.safetensors");
    let mut config = DistillConfig::new(12, &output);
    config.guided_regression = true;
    config.teacher_cfg = 2.0;
    config.student_init = Some(first.clone());
    config.run.learning_rate = 3e-2;
    config.run.checkpoint_every = 0;
    let mut distiller = Distiller::new(&first, config).unwrap();
    let mut losses = Vec::new();
    for _ in 0..12 {
        let row = distiller.step(&pair.scan, &pair.ground_truth).unwrap();
        assert_eq!(row.guidance, Some(row.total_student));
        assert!(row.total_student.is_finite());
        losses.push(row.total_student);
    }
    let start: f64 = losses[..4].iter().sum();
    let end: f64 = losses[8..].iter().sum();
    assert!(end < start, "guidance loss did not fall: {losses:?}");
    let free = CompletionModel::load(&output).unwrap();
    assert_eq!(free.role(), ModelRole::Student);
    assert_eq!(free.sidecar().teacher_cfg, Some(2.0));
}

/// `--coverage-weight`: the term is logged and in the total, and it moves the student's sample
/// towards the ground truth it did not reach, which the one-sided scene-wise term never asks.
#[test]
fn the_coverage_term_pulls_the_student_towards_missed_ground_truth() {
    let dir = tempfile::tempdir().unwrap();
    let teacher = tiny_teacher(dir.path());
    let pair = &pairs()[0];
    let run = |weight: f32, name: &str| {
        let mut config = DistillConfig::new(6, dir.path().join(name));
        config.coverage_weight = weight;
        config.run.learning_rate = 1e-2;
        config.run.checkpoint_every = 0;
        let mut distiller = Distiller::new(&teacher, config).unwrap();
        let mut last = None;
        for _ in 0..6 {
            last = Some(distiller.step(&pair.scan, &pair.ground_truth).unwrap());
        }
        let sample = distiller.student_sample(&pair.scan, 1, 0).unwrap();
        let tree = crate::spatial::KdTree::new(&sample);
        let missed = coverage_loss(&sample, &tree, &pair.ground_truth, COVERAGE_HUBER).value;
        (missed, last.unwrap())
    };
    let (off, plain) = run(0.0, "plain.safetensors");
    let (on, covered) = run(50.0, "covered.safetensors");
    assert_eq!(plain.coverage, None);
    let coverage = covered.coverage.unwrap();
    let expected = covered.kl
        + 0.5 * covered.scene_wise
        + 0.01 * covered.point_wise.unwrap()
        + 50.0 * coverage;
    assert!((covered.total_student - expected).abs() < 1e-6 * expected);
    assert!(
        on < 0.9 * off,
        "coverage of the sample {on} with the term, {off} without"
    );
}

/// A log row reads back as written with and without the coverage column, and a log of the
/// format before it (11 fields) still reads, without coverage.
#[test]
fn loss_rows_round_trip_with_and_without_coverage() {
    use crate::model::training::LossRow;
    let path = Path::new("student.distill.csv");
    for coverage in [None, Some(0.25)] {
        let row = DistillLosses {
            step: 3,
            auxiliary: 0.5,
            kl: 1e-5,
            scene_wise: 0.1,
            point_wise: Some(0.2),
            total_student: 0.3,
            auxiliary_timestep: 10,
            student_timestep: 20,
            keypoints: 5,
            seconds: 1.5,
            guidance: None,
            coverage,
        };
        assert_eq!(
            DistillLosses::from_csv(&row.to_csv(), path, 2).unwrap(),
            row
        );
    }
    let previous = "3,0.5,0.00001,0.1,0.2,0.3,10,20,5,1.5000,";
    assert_eq!(
        DistillLosses::from_csv(previous, path, 2).unwrap().coverage,
        None
    );
    assert!(DistillLosses::from_csv("3,0.5", path, 2).is_err());
}

/// `--guidance-interval`: outside the interval the target is the frozen model's conditional
/// prediction, so a student that starts as the frozen model has nothing to learn at a
/// timestep outside it (loss 0, weights unchanged) and something at one inside it.
#[test]
fn guided_regression_learns_only_inside_its_interval() {
    let dir = tempfile::tempdir().unwrap();
    let teacher = tiny_teacher(dir.path());
    let pair = &pairs()[0];
    let regression = |interval: &str, steps: usize, seed: u64| {
        let name = format!("{interval}-{seed}.safetensors");
        let mut config = DistillConfig::new(steps, dir.path().join(name));
        config.guided_regression = true;
        config.teacher_cfg = 3.0;
        config.guidance_interval = Some(interval.parse().unwrap());
        config.run.learning_rate = 3e-2;
        config.run.seed = seed;
        config.run.checkpoint_every = 0;
        Distiller::new(&teacher, config).unwrap()
    };
    // The 8 sampling timesteps are 999 down to 125: 0..=124 guides none of them.
    let mut idle = regression("0..=124", 4, 0);
    let before = parameter_values(&idle.student);
    for _ in 0..4 {
        let row = idle.step(&pair.scan, &pair.ground_truth).unwrap();
        assert!(row.total_student < 1e-8, "{}", row.total_student);
    }
    let after = parameter_values(&idle.student);
    let moved = before
        .iter()
        .zip(&after)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(moved < 1e-6, "an idle regression moved a weight by {moved}");

    // 0..=500 guides 500, 375, 250 and 125 and not 999, 874, 749, 624: a fresh student's first
    // iteration learns nothing at the latter, something at the former.
    let mut seen = (false, false);
    for seed in 0..12 {
        let row = regression("0..=500", 1, seed)
            .step(&pair.scan, &pair.ground_truth)
            .unwrap();
        if row.student_timestep > 500 {
            assert!(
                row.total_student < 1e-8,
                "t = {}: {}",
                row.student_timestep,
                row.total_student
            );
            seen.0 = true;
        } else {
            assert!(
                row.total_student > 1e-6,
                "t = {}: {}",
                row.student_timestep,
                row.total_student
            );
            seen.1 = true;
        }
    }
    assert_eq!(seen, (true, true), "12 seeds drew timesteps on both sides");

    let mut guided = regression("0..=999", 12, 0);
    let losses: Vec<f64> = (0..12)
        .map(|_| {
            guided
                .step(&pair.scan, &pair.ground_truth)
                .unwrap()
                .total_student
        })
        .collect();
    assert!(losses.iter().all(|&l| l > 1e-6), "{losses:?}");
    let start: f64 = losses[..4].iter().sum();
    let end: f64 = losses[8..].iter().sum();
    assert!(end < start, "guidance loss did not fall: {losses:?}");
}

/// A guidance interval is a setting of guided regression only.
#[test]
fn a_guidance_interval_needs_guided_regression() {
    let mut config = DistillConfig::new(1, PathBuf::from("s.safetensors"));
    config.guidance_interval = Some("0..=375".parse().unwrap());
    let err = config.validate().unwrap_err().to_string();
    assert!(err.contains("guided regression"), "{err}");
    config.guided_regression = true;
    assert!(config.validate().is_ok());
}
