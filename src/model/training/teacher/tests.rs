//! Teacher training: learning, exact resumption, fine-tuning.

use super::*;
use crate::model::Loadable;
use crate::model::config::Preset;
use crate::model::synthetic::synthetic_pair;
use crate::model::training::RunConfig;
use crate::model::{CompletionModel, SampleOptions, tensor_values};
use burn::module::Module;

/// Mean MSE(ε̂, ε) over fixed examples, on a network without autodiff.
fn evaluation_mse(network: &DiffusionNetwork, pairs: &[TrainingPair], config: &ModelConfig) -> f64 {
    let device = Device::flex();
    let network = network.valid();
    let schedule = NoiseSchedule::from_config(config);
    let mut sampler = TrainingSampler::new(pairs, config, 1234);
    let mut total = 0.0;
    let count = 12;
    for i in 0..count {
        let mut example = sampler.draw(i).unwrap();
        example.conditioned = true;
        // Timesteps 200..999: below that σ is centimetres and ε is mostly unpredictable.
        example.timestep = 200 + i * 72;
        let condition = network
            .condition_encoder
            .encode(&example.scan, config, &device)
            .unwrap();
        let eps = network
            .denoiser
            .forward(
                &example.noisy(&schedule),
                example.timestep,
                &condition,
                config,
            )
            .unwrap();
        let eps = tensor_values(eps).unwrap();
        total += eps
            .iter()
            .zip(&example.noise)
            .map(|(a, b)| ((a - b) as f64).powi(2))
            .sum::<f64>()
            / eps.len() as f64;
    }
    total / count as f64
}

#[test]
fn training_the_tiny_preset_lowers_the_denoising_loss() {
    let config = ModelConfig::preset(Preset::Tiny);
    let pairs: Vec<TrainingPair> = (0..3).map(|s| synthetic_pair(s, 12.0, 0.2, 16)).collect();
    let dir = tempfile::tempdir().unwrap();
    let output = dir.path().join("tiny.safetensors");
    let mut opts = TrainOptions::new(RunConfig::teacher(400), &output);
    opts.run.learning_rate = 5e-3;
    opts.run.warmup_steps = 20;
    opts.run.checkpoint_every = 0;
    opts.artifacts.loss_csv = Some(dir.path().join("loss.csv"));
    opts.artifacts.loss_plot = Some(dir.path().join("loss.png"));
    let before = evaluation_mse(
        &DiffusionNetwork::new(&config, opts.run.seed, &Device::flex()).unwrap(),
        &pairs,
        &config,
    );
    let mut steps = 0;
    let summary = train(&config, &pairs, &opts, &mut |p| steps = p.step).unwrap();
    assert_eq!(steps, 400);
    let model = CompletionModel::load(&output).unwrap();
    let after = evaluation_mse(model.network(), &pairs, &config);
    eprintln!(
        "training loss {:.3} -> {:.3}; held-out MSE {before:.3} -> {after:.3}",
        summary.initial_loss, summary.final_loss
    );
    assert!(
        summary.final_loss < 0.6 * summary.initial_loss,
        "{summary:?}"
    );
    assert!(after < 0.9 * before, "MSE {before} -> {after}");
    assert!(
        after < 0.97,
        "the model must beat predicting zero noise (MSE 1): {after}"
    );
    let csv = std::fs::read_to_string(dir.path().join("loss.csv")).unwrap();
    assert_eq!(csv.lines().count(), 401);
    assert!(
        std::fs::metadata(dir.path().join("loss.png"))
            .unwrap()
            .len()
            > 1000
    );
    // The trained model completes a scan deterministically.
    let mut sample = SampleOptions::new(4);
    sample.cfg_weight = 2.0;
    let a = model.complete(&pairs[0].scan, &sample).unwrap();
    assert_eq!(a.len(), config.scene_points);
    assert_eq!(a, model.complete(&pairs[0].scan, &sample).unwrap());
}

#[test]
fn resuming_reproduces_an_uninterrupted_run() {
    let config = ModelConfig::preset(Preset::Tiny);
    let pairs: Vec<TrainingPair> = (0..2).map(|s| synthetic_pair(s, 10.0, 0.25, 16)).collect();
    let dir = tempfile::tempdir().unwrap();
    let straight = dir.path().join("straight.safetensors");
    let copy = dir.path().join("copy.safetensors");
    let mut opts = TrainOptions::new(RunConfig::teacher(6), &straight);
    opts.run.warmup_steps = 0;
    opts.run.checkpoint_every = 3;
    // The step-3 checkpoint exists once step 4 runs: keep a copy of it.
    train(&config, &pairs, &opts, &mut |p| {
        if p.step == 4 {
            std::fs::copy(&straight, &copy).unwrap();
            std::fs::copy(
                checkpoint::sidecar_path(&straight),
                checkpoint::sidecar_path(&copy),
            )
            .unwrap();
            std::fs::copy(
                checkpoint::optimizer_path(&straight),
                checkpoint::optimizer_path(&copy),
            )
            .unwrap();
        }
    })
    .unwrap();
    let mut resumed = opts.clone();
    resumed.artifacts.output = dir.path().join("resumed.safetensors");
    resumed.artifacts.resume = Some(copy.clone());
    let summary = train(&config, &pairs, &resumed, &mut |_| {}).unwrap();
    assert_eq!((summary.first_step, summary.final_step), (3, 6));
    let a = CompletionModel::load(&straight).unwrap();
    let b = CompletionModel::load(&resumed.artifacts.output).unwrap();
    assert_eq!(b.sidecar().training.as_ref().unwrap().step, 6);
    // Same seed and steps, with the Adam state carried over: identical weights.
    let (wa, wb) = (
        checkpoint::parameter_values(a.network()),
        checkpoint::parameter_values(b.network()),
    );
    assert_eq!(wa.len(), wb.len());
    let initial =
        checkpoint::parameter_values(&DiffusionNetwork::new(&config, 0, &Device::flex()).unwrap());
    assert_ne!(wa, initial, "training must change the weights");
    assert_eq!(wa, wb);
    // Resuming a finished run is refused.
    let mut again = resumed.clone();
    again.artifacts.resume = Some(resumed.artifacts.output.clone());
    assert!(train(&config, &pairs, &again, &mut |_| {}).is_err());
}

#[test]
fn fine_tuning_starts_from_the_given_weights_with_a_fresh_run() {
    let config = ModelConfig::preset(Preset::Tiny);
    let pairs: Vec<TrainingPair> = (0..2).map(|s| synthetic_pair(s, 10.0, 0.25, 16)).collect();
    let dir = tempfile::tempdir().unwrap();
    let first = dir.path().join("first.safetensors");
    let mut opts = TrainOptions::new(RunConfig::teacher(3), &first);
    opts.run.warmup_steps = 0;
    opts.run.learning_rate = 1e-2;
    train(&config, &pairs, &opts, &mut |_| {}).unwrap();
    let mut tuned = opts.clone();
    tuned.artifacts.output = dir.path().join("tuned.safetensors");
    tuned.run.steps = 1;
    tuned.run.learning_rate = 1e-12;
    let summary = train_from(&config, &pairs, &tuned, Some(&first), &mut |_| {}).unwrap();
    assert_eq!((summary.first_step, summary.final_step), (0, 1));
    let start = checkpoint::parameter_values(CompletionModel::load(&first).unwrap().network());
    let end = CompletionModel::load(&tuned.artifacts.output).unwrap();
    assert_eq!(end.sidecar().training.as_ref().unwrap().step, 1);
    let end = checkpoint::parameter_values(end.network());
    let seeded =
        checkpoint::parameter_values(&DiffusionNetwork::new(&config, 0, &Device::flex()).unwrap());
    let largest = |a: &[f32], b: &[f32]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max)
    };
    assert!(largest(&start, &end) < 1e-6, "moved from the init");
    assert!(
        largest(&seeded, &end) > 1e-3,
        "started from the seed instead"
    );
    // A model of another configuration is refused.
    let mut other = config.clone();
    other.regularization_weight = 1.0;
    let err = train_from(&other, &pairs, &tuned, Some(&first), &mut |_| {}).unwrap_err();
    assert!(err.to_string().contains("different configuration"), "{err}");
}

#[test]
fn fine_tuning_may_condition_on_a_denser_sample_but_resuming_may_not() {
    let config = ModelConfig::preset(Preset::Tiny);
    let pairs: Vec<TrainingPair> = (0..2).map(|s| synthetic_pair(s, 10.0, 0.25, 16)).collect();
    let dir = tempfile::tempdir().unwrap();
    let first = dir.path().join("first.safetensors");
    let opts = TrainOptions::new(RunConfig::teacher(2), &first);
    train(&config, &pairs, &opts, &mut |_| {}).unwrap();
    let denser = ModelConfig {
        condition_points: Some(4 * config.scan_points),
        ..config.clone()
    };
    let mut tuned = opts.clone();
    tuned.artifacts.output = dir.path().join("dense.safetensors");
    train_from(&denser, &pairs, &tuned, Some(&first), &mut |_| {}).unwrap();
    let model = CompletionModel::load(&tuned.artifacts.output).unwrap();
    assert_eq!(model.config(), &denser, "the sidecar keeps the new count");
    let scan = &pairs[0].scan;
    assert_eq!(
        model.prepare_scan(scan, 0).unwrap().condition.len(),
        4 * config.scan_points
    );
    let completed = model.complete(scan, &SampleOptions::new(2)).unwrap();
    assert_eq!(completed.len(), config.scene_points);
    // The same weights conditioned on the plain sample complete differently.
    let mut sidecar = model.sidecar().clone();
    sidecar.config.condition_points = None;
    let plain = CompletionModel::from_parts(model.network().clone(), sidecar, Device::flex());
    assert_ne!(
        plain.complete(scan, &SampleOptions::new(2)).unwrap(),
        completed
    );
    // A run resumed with another condition is refused: its examples would change mid-run.
    let mut resumed = opts.clone();
    resumed.artifacts.resume = Some(first.clone());
    resumed.run.steps = 3;
    let err = train_from(&denser, &pairs, &resumed, None, &mut |_| {}).unwrap_err();
    assert!(err.to_string().contains("different configuration"), "{err}");
}
