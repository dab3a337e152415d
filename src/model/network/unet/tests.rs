use super::*;
use crate::model::config::Preset;
use crate::model::network::{SparseConv, VoxelNorm};
use burn::module::{Param, ParamId};
use rand::{Rng, SeedableRng};

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_into_vec_as::<f32>().unwrap()
}

/// Compares autodiff gradients of `loss(params, input)` with central finite differences at
/// a few random coordinates of each argument.
fn check_gradients(
    params: usize,
    inputs: usize,
    seed: u64,
    loss: impl Fn(Tensor<1>, Tensor<1>) -> Tensor<1>,
) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let p: Vec<f32> = (0..params).map(|_| rng.random_range(-1.0..1.0)).collect();
    let x: Vec<f32> = (0..inputs).map(|_| rng.random_range(-1.0..1.0)).collect();
    let ad = Device::flex().autodiff();
    let pt = Tensor::<1>::from_data(TensorData::new(p.clone(), [params]), &ad).require_grad();
    let xt = Tensor::<1>::from_data(TensorData::new(x.clone(), [inputs]), &ad).require_grad();
    let grads = loss(pt.clone(), xt.clone()).backward();
    let gp = values(pt.grad(&grads).expect("parameter gradient"));
    let gx = values(xt.grad(&grads).expect("input gradient"));
    let plain = Device::flex();
    let eval = |p: &[f32], x: &[f32]| -> f64 {
        let pt = Tensor::<1>::from_data(TensorData::new(p.to_vec(), [params]), &plain);
        let xt = Tensor::<1>::from_data(TensorData::new(x.to_vec(), [inputs]), &plain);
        loss(pt, xt).into_scalar::<f32>() as f64
    };
    let eps = 1e-3f32;
    for (which, analytic, len) in [(0, &gp, params), (1, &gx, inputs)] {
        for _ in 0..10 {
            let i = rng.random_range(0..len);
            let (mut plus_p, mut minus_p, mut plus_x, mut minus_x) =
                (p.clone(), p.clone(), x.clone(), x.clone());
            if which == 0 {
                plus_p[i] += eps;
                minus_p[i] -= eps;
            } else {
                plus_x[i] += eps;
                minus_x[i] -= eps;
            }
            let numeric = (eval(&plus_p, &plus_x) - eval(&minus_p, &minus_x)) / (2.0 * eps as f64);
            let a = analytic[i] as f64;
            assert!(
                (numeric - a).abs() <= 2e-2 * (1.0 + a.abs()),
                "{} {i}: autodiff {a} vs finite difference {numeric}",
                if which == 0 { "parameter" } else { "input" }
            );
        }
    }
}

fn random_hierarchy(
    points: usize,
    config: &ModelConfig,
    device: &Device,
    seed: u64,
) -> SparseHierarchy {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let cloud: Vec<Point> = (0..points)
        .map(|_| {
            [
                rng.random_range(-1.5..1.5),
                rng.random_range(-1.5..1.5),
                rng.random_range(-0.5..0.5),
            ]
        })
        .collect();
    SparseHierarchy::new(&cloud, config, device).unwrap()
}

/// A weighted sum, so every output element gets a distinct gradient.
fn weighted_sum(out: Tensor<2>) -> Tensor<1> {
    let [n, c] = out.dims();
    let weights: Vec<f32> = (0..n * c)
        .map(|i| ((i * 7919) % 13) as f32 / 13.0 - 0.4)
        .collect();
    let w = Tensor::<2>::from_data(TensorData::new(weights, [n, c]), &out.device());
    (out * w).sum()
}

#[test]
fn sparse_conv_gradients_match_finite_differences() {
    let config = ModelConfig::preset(Preset::Tiny);
    for (offsets, level_from, level_to) in [(27, 0, 0), (8, 0, 1), (8, 1, 0)] {
        let (cin, cout) = (3, 2);
        let loss = |p: Tensor<1>, x: Tensor<1>| {
            let device = p.device();
            let h = random_hierarchy(120, &config, &device, 5);
            let conv = SparseConv {
                weight: Param::initialized(ParamId::new(), p.reshape([offsets, cin, cout])),
            };
            let n_in = h.voxels[level_from];
            let x = x.reshape([n_in, cin]);
            let out = match (offsets, level_from, level_to) {
                (27, l, _) => conv.forward(x, &h.submanifold[l]),
                (_, 0, 1) => conv.forward(x, &h.down[0]),
                _ => conv.forward_transposed(x, &h.down[0]),
            };
            weighted_sum(out)
        };
        let n_in = random_hierarchy(120, &config, &Device::flex(), 5).voxels[level_from];
        check_gradients(offsets * cin * cout, n_in * cin, 2, loss);
    }
}

#[test]
fn norm_dense_and_residual_gradients_match_finite_differences() {
    let config = ModelConfig::preset(Preset::Tiny);
    let n = random_hierarchy(120, &config, &Device::flex(), 5).voxels[0];
    // Normalisation: scale and shift as parameters.
    check_gradients(6, n * 3, 3, |p, x| {
        let norm = VoxelNorm {
            gamma: Param::initialized(ParamId::new(), p.clone().narrow(0, 0, 3)),
            beta: Param::initialized(ParamId::new(), p.narrow(0, 3, 3)),
        };
        weighted_sum(norm.forward(x.reshape([n, 3])))
    });
    // Dense layer.
    check_gradients(3 * 4 + 4, n * 3, 4, |p, x| {
        let dense = Dense {
            weight: Param::initialized(ParamId::new(), p.clone().narrow(0, 0, 12).reshape([3, 4])),
            bias: Param::initialized(ParamId::new(), p.narrow(0, 12, 4)),
        };
        weighted_sum(dense.forward(x.reshape([n, 3])))
    });
    // Residual block with a projection: gradients w.r.t. its input, through both convs,
    // norms and ReLUs (its weights are fixed by the seed).
    check_gradients(1, n * 3, 5, |p, x| {
        let device = x.device();
        let h = random_hierarchy(120, &config, &device, 5);
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let block = ResidualBlock::new(3, 4, &mut rng, &device);
        weighted_sum(block.forward(x.reshape([n, 3]), &h.submanifold[0])) + p.sum() * 0.0
    });
}

#[test]
fn denoiser_output_has_one_noise_vector_per_point_and_is_deterministic() {
    let config = ModelConfig::preset(Preset::Tiny);
    let device = Device::flex();
    let network = DiffusionNetwork::new(&config, 3, &device).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let scan: Vec<Point> = (0..200)
        .map(|_| {
            [
                rng.random_range(-8.0..8.0),
                rng.random_range(-8.0..8.0),
                -1.7,
            ]
        })
        .collect();
    let x_t: Vec<Point> = (0..900)
        .map(|_| {
            [
                rng.random_range(-8.0..8.0),
                rng.random_range(-8.0..8.0),
                rng.random_range(-2.0..1.0),
            ]
        })
        .collect();
    let condition = network
        .condition_encoder
        .encode(&scan, &config, &device)
        .unwrap();
    let a = values(
        network
            .denoiser
            .forward(&x_t, 500, &condition, &config)
            .unwrap(),
    );
    assert_eq!(a.len(), 900 * 3);
    assert!(a.iter().all(|v| v.is_finite()));
    let again = DiffusionNetwork::new(&config, 3, &device).unwrap();
    let condition = again
        .condition_encoder
        .encode(&scan, &config, &device)
        .unwrap();
    let b = values(
        again
            .denoiser
            .forward(&x_t, 500, &condition, &config)
            .unwrap(),
    );
    assert_eq!(a, b);
    let unconditional = Condition::unconditional(&config, &device);
    let c = values(
        network
            .denoiser
            .forward(&x_t, 500, &unconditional, &config)
            .unwrap(),
    );
    assert_ne!(a, c, "the condition must change the prediction");
}

/// The inference path (plain rows, the tiled convolution kernel) against burn's path on
/// the same module tree: the condition encoder and the denoiser at a high- and a
/// low-noise timestep, for the shipped `lite` sizes and LiDiff's own.
#[test]
fn inference_path_equals_burn_path_on_lite_and_lidiff_presets() {
    use crate::model::diffusion::NoiseSchedule;
    use crate::model::network::with_reference_convolution;
    use crate::model::preprocess::{crop_scan, farthest_point_sample, resample_to_count};
    use crate::model::synthetic::synthetic_pair;
    let device = Device::flex();
    let pair = synthetic_pair(1, 25.0, 0.1, 24);
    let relative = |a: &[f32], b: &[f32]| {
        assert_eq!(a.len(), b.len());
        let scale = b.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-6);
        a.iter().zip(b).fold(0f32, |m, (x, y)| m.max((x - y).abs())) / scale
    };
    for preset in [Preset::Lite, Preset::Lidiff] {
        let config = ModelConfig::preset(preset);
        let schedule = NoiseSchedule::from_config(&config);
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let network = DiffusionNetwork::new(&config, 4, &device).unwrap();
        let scan = farthest_point_sample(&crop_scan(&pair.scan, &config), 1500, &mut rng);
        let encode = || {
            network
                .condition_encoder
                .encode(&scan, &config, &device)
                .unwrap()
        };
        let condition = encode();
        let reference_condition = with_reference_convolution(encode);
        let error = relative(
            &values(condition.features.clone()),
            &values(reference_condition.features.clone()),
        );
        assert!(error < 1e-5, "{preset} condition: {error:e}");
        for timestep in [900, 50] {
            let sigma = schedule.sigma(timestep) as f32;
            let x_t: Vec<Point> = resample_to_count(&pair.ground_truth, 6000, &mut rng)
                .into_iter()
                .map(|p| p.map(|v| v + sigma * rng.random_range(-1.0..1.0f32)))
                .collect();
            let forward = || {
                values(
                    network
                        .denoiser
                        .forward(&x_t, timestep, &reference_condition, &config)
                        .unwrap(),
                )
            };
            let fast = forward();
            let reference = with_reference_convolution(forward);
            let error = relative(&fast, &reference);
            assert!(
                error < 1e-5,
                "{preset} denoiser at t = {timestep}: {error:e}"
            );
        }
    }
}

#[test]
fn level_lookup_that_reuses_single_children_equals_a_search_of_every_level() {
    use crate::model::preprocess::{crop_scan, farthest_point_sample, resample_to_count};
    use crate::model::synthetic::synthetic_pair;
    let device = Device::flex();
    let config = ModelConfig::preset(Preset::Lite);
    let pair = synthetic_pair(3, 25.0, 0.1, 24);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let network = DiffusionNetwork::new(&config, 4, &device).unwrap();
    let scan = farthest_point_sample(&crop_scan(&pair.scan, &config), 1500, &mut rng);
    let condition = network
        .condition_encoder
        .encode(&scan, &config, &device)
        .unwrap();
    for sigma in [1.0f32, 0.05] {
        let x_t: Vec<Point> = resample_to_count(&pair.ground_truth, 8000, &mut rng)
            .into_iter()
            .map(|p| p.map(|v| v + sigma * rng.random_range(-1.0..1.0f32)))
            .collect();
        let h = SparseHierarchy::new(&x_t, &config, &device).unwrap();
        // The fixture must hold both kinds of coarse voxel for the reuse to be tested.
        let single: usize = h
            .down
            .iter()
            .map(|d| d.only_children().iter().flatten().count())
            .sum();
        let coarse: usize = h.voxels[1..].iter().sum();
        assert!(single > 0 && single < coarse, "{single} of {coarse}");
        // Offsets compared as bits, so that a zero's sign counts.
        let bits = |levels: Vec<(Vec<usize>, Vec<f32>)>| -> Vec<(Vec<usize>, Vec<u32>)> {
            levels
                .into_iter()
                .map(|(r, o)| (r, o.iter().map(|v| v.to_bits()).collect()))
                .collect()
        };
        let searched: Vec<_> = h.centers.iter().map(|c| condition.nearest(c)).collect();
        assert!(
            bits(condition.nearest_levels(&h)) == bits(searched),
            "sigma {sigma}"
        );
    }
    let dropped = Condition::unconditional(&config, &device);
    let h = random_hierarchy(500, &config, &device, 1);
    let zeros: Vec<_> = h.centers.iter().map(|c| dropped.nearest(c)).collect();
    assert!(dropped.nearest_levels(&h) == zeros);
}
