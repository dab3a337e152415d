use super::*;
use crate::model::checkpoint::Sidecar;
use crate::model::preprocess::crop_scan;
use crate::model::synthetic::synthetic_pair;
use crate::model::{DiffusionNetwork, ModelConfig, Preset};
use burn::tensor::Device;

/// A tiny teacher with seeded weights, conditioned on `condition_points`.
fn tiny_model(condition_points: Option<usize>) -> CompletionModel {
    let config = ModelConfig {
        condition_points,
        ..ModelConfig::preset(Preset::Tiny)
    };
    let network = DiffusionNetwork::new(&config, 0, &Device::flex()).unwrap();
    CompletionModel::from_parts(network, Sidecar::teacher(config, None), Device::flex())
}

#[test]
fn each_input_names_the_flags_that_compose_it() {
    assert_eq!(RefinerInput::Diffusion.flags(), "--refiner-input diffusion");
    assert_eq!(RefinerInput::Scan.flags(), "--no-diffusion");
    let anchored = |fill_max_distance, agreement| RefinerInput::Anchored {
        fill_distance: 0.1,
        fill_max_distance,
        agreement,
    };
    assert_eq!(anchored(None, None).flags(), "--fill-distance 0.1");
    let agreement = Some(Agreement {
        min_samples: 2,
        voxel: 0.15,
    });
    assert_eq!(
        anchored(Some(0.5), agreement).flags(),
        "--fill-distance 0.1 --fill-max-distance 0.5 --agreement 2 --agreement-voxel 0.15"
    );
}

#[test]
fn pooled_samples_see_the_scan_through_their_own_sample_unless_the_condition_is_dense() {
    let scan = synthetic_pair(0, 10.0, 0.25, 16).scan;
    let mut options = SampleOptions::new(2);
    options.seed = 5;
    let second = SampleOptions {
        seed: sample_seed(5, 1),
        ..options.clone()
    };
    let n = ModelConfig::preset(Preset::Tiny).scene_points;
    // Without a dense condition, the second sample is the plain completion at its seed.
    let plain = tiny_model(None);
    let pooled = diffusion_samples(&plain, &scan, &options, 2).unwrap();
    assert_eq!(pooled[..n], plain.complete(&scan, &options).unwrap()[..]);
    assert_eq!(pooled[n..], plain.complete(&scan, &second).unwrap()[..]);
    // With one, both samples read the first sample's condition: the second is not the
    // plain completion at its seed, which would encode its own.
    let crop = crop_scan(&scan, plain.config()).len();
    let dense = tiny_model(Some(4 * 256));
    assert!(crop > 4 * 256, "the crop has {crop} points");
    let pooled = diffusion_samples(&dense, &scan, &options, 2).unwrap();
    assert_eq!(pooled[..n], dense.complete(&scan, &options).unwrap()[..]);
    assert_ne!(pooled[n..], dense.complete(&scan, &second).unwrap()[..]);
    // A crop smaller than the condition is the condition whole; the scene still starts
    // from the farthest-point sample, not from the crop's first points.
    let whole = tiny_model(Some(crop + 1));
    let sampled = whole.prepare_scan(&scan, 5).unwrap();
    assert_eq!(sampled.condition.len(), crop);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let cropped = crop_scan(&scan, whole.config());
    assert_eq!(
        sampled.anchor,
        farthest_point_sample(&cropped, 256, &mut rng)
    );
    assert_ne!(sampled.anchor[..], cropped[..256]);
}

#[test]
fn unseen_points_keep_only_what_is_far_from_the_scan() {
    let scan = vec![[10.0f32, 0.0, 0.0], [11.0, 0.0, 0.0]];
    let coarse = vec![
        [10.1f32, 0.0, 0.0],
        [10.5, 0.6, 0.0],
        [13.0, 0.0, 0.0],
        [10.0, 0.0, 0.5],
    ];
    let far = unseen_points(&coarse, &scan, 0.5, None).unwrap();
    // 0.5 exactly counts as unseen (the `<` of the metrics: within means closer than).
    assert_eq!(
        far,
        vec![[10.5, 0.6, 0.0], [13.0, 0.0, 0.0], [10.0, 0.0, 0.5]]
    );
    assert_eq!(
        RefinerInput::Anchored {
            fill_distance: 0.5,
            fill_max_distance: None,
            agreement: None,
        }
        .name(),
        "scan+diffusion"
    );
    assert!(!RefinerInput::Scan.uses_diffusion());
    // With a limit, only the unseen points near the scan fill it (strict `<` again).
    assert_eq!(
        unseen_points(&coarse, &scan, 0.5, Some(0.6)).unwrap(),
        vec![[10.0, 0.0, 0.5]],
        "0.6 away is not within 0.6"
    );
    let given = refiner_input(
        RefinerInput::Anchored {
            fill_distance: 0.5,
            fill_max_distance: Some(1.0),
            agreement: None,
        },
        &coarse,
        1,
        &scan,
        2,
        0,
    )
    .unwrap();
    assert_eq!(given[2..], [[10.5, 0.6, 0.0], [10.0, 0.0, 0.5]]);
}

#[test]
fn agreement_keeps_the_fill_of_enough_samples_once_per_voxel() {
    let scan = vec![[10.0f32, 0.0, 0.0]];
    // Two samples of three points: both put a point near (12, 0, 0); each has a stray of
    // its own; the first has one point on the scan, which is not fill.
    let coarse = vec![
        [12.01f32, 0.01, 0.01],
        [15.05, 0.05, 0.05],
        [10.01, 0.0, 0.0],
        [12.05, 0.05, 0.05],
        [12.03, 0.03, 0.03],
        [8.05, 3.05, 0.05],
    ];
    let anchored = |min_samples| RefinerInput::Anchored {
        fill_distance: 0.1,
        fill_max_distance: None,
        agreement: Some(Agreement {
            min_samples,
            voxel: DEFAULT_AGREEMENT_VOXEL,
        }),
    };
    let given = refiner_input(anchored(2), &coarse, 2, &scan, 1, 0).unwrap();
    // The scan's point, then the agreed voxel once, at the centroid of its three points.
    assert_eq!(given.len(), 2);
    assert_eq!(given[0], scan[0]);
    assert!((given[1][0] - 12.03).abs() < 1e-5 && (given[1][1] - 0.03).abs() < 1e-5);
    // One sample's agreement is every fill voxel once: three of them.
    let every = refiner_input(anchored(1), &coarse, 2, &scan, 1, 0).unwrap();
    assert_eq!(every.len(), 1 + 3);
    // More agreeing samples than pooled is an error, not an empty fill.
    let err = refiner_input(anchored(3), &coarse, 2, &scan, 1, 0).unwrap_err();
    assert!(err.to_string().contains("1 to 2"), "{err}");
    // Samples of unequal size cannot be told apart.
    assert!(refiner_input(anchored(1), &coarse[..5], 2, &scan, 1, 0).is_err());
    // An empty scene fills nothing.
    assert_eq!(
        refiner_input(anchored(2), &[], 2, &scan, 1, 0)
            .unwrap()
            .len(),
        1
    );
}

/// The occupancy stage belongs to the refined diffusion completion: handed one with the
/// refiner alone (the `--no-diffusion` baseline), `complete_scan` leaves it out, although on
/// the same points it would have added some.
#[test]
fn the_occupancy_stage_never_runs_on_the_refiner_alone() {
    use crate::model::occupancy::FillSettings;
    use crate::stages::complete::{NamedOccupancy, NamedRefiner};
    let refiner = NamedRefiner::embedded()
        .unwrap()
        .expect("an embedded refiner");
    let occupancy = NamedOccupancy::embedded()
        .unwrap()
        .expect("an embedded network");
    let scan = synthetic_pair(2, 20.0, 0.25, 16).scan;
    let fill = FillSettings {
        threshold: 0.05,
        clearance: 0.1,
        prune_threshold: 0.0,
        prune_distance: 0.2,
    };
    let stage = OccupancyStage {
        model: &occupancy.model,
        fill,
    };
    let options = PipelineOptions {
        input: RefinerInput::Scan,
        ..PipelineOptions::default()
    };
    let sample = SampleOptions::without_diffusion(0, Default::default());
    let run = |stage| complete_scan(None, Some(&refiner.model), stage, &scan, &sample, &options);
    let (with, without) = (run(Some(stage)).unwrap(), run(None).unwrap());
    assert_eq!(
        (with.occupancy_points, with.occupancy_pruned_points),
        (0, 0)
    );
    assert_eq!(with.points, without.points);
    let mut points = without.points;
    let (added, _) = occupancy.model.apply(&scan, &mut points, fill).unwrap();
    assert!(added > 0, "the stage would have filled these points");
    assert!(!OccupancyStage::runs_with(false, true) && !OccupancyStage::runs_with(true, false));
}

#[test]
fn the_prepared_first_step_equals_a_step_that_builds_its_own_hierarchy() {
    use crate::model::{Condition, Start, sampler};
    let scan = synthetic_pair(0, 10.0, 0.25, 16).scan;
    let model = tiny_model(None);
    let mut options = SampleOptions::new(3);
    options.seed = 7;
    assert!(
        options.weight_at(options.timesteps[0]) != 1.0,
        "a guided first step"
    );
    let prepared = model.prepare(&scan, 7).unwrap();
    let sampled = model.sample(&prepared, &options).unwrap();
    // Every step, the first included, on a hierarchy of its own points.
    let start = Start::new(
        &model.prepare_scan(&scan, 7).unwrap().anchor,
        model.config(),
        7,
    );
    let unconditional = Condition::unconditional(model.config(), &Device::flex());
    let y = sampler::dpm_solver_pp(
        &model.schedule,
        &options.timesteps,
        options.solver,
        start.y.clone(),
        9,
        |y, t| {
            let w = options.weight_at(t);
            model.guided_epsilon(
                &start.absolute(y),
                t,
                &prepared.condition,
                &unconditional,
                w,
            )
        },
    )
    .unwrap();
    assert_eq!(sampled, start.absolute(&y));
    // Another seed's sample starts from its own sample of the crop, as a fresh preparation.
    let other = SampleOptions {
        seed: 8,
        ..options.clone()
    };
    let fresh = model.prepare(&scan, 8).unwrap();
    assert_eq!(
        model.sample(&prepared, &other).unwrap(),
        model.sample(&fresh, &other).unwrap()
    );
}
