use super::*;
use crate::model::network::VoxelSet;
use burn::module::ParamId;
use burn::tensor::module::{conv_transpose3d, conv3d};
use burn::tensor::ops::{ConvOptions, ConvTransposeOptions};
use rand::{Rng, SeedableRng};

const GRID: usize = 6;

/// Random occupied voxels of a GRID³ block and random features on them.
fn sparse_block(channels: usize, seed: u64) -> (VoxelSet, Vec<f32>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut keys = Vec::new();
    for x in 0..GRID as i32 {
        for y in 0..GRID as i32 {
            for z in 0..GRID as i32 {
                if rng.random_bool(0.4) {
                    keys.push([x, y, z]);
                }
            }
        }
    }
    let (set, _) = VoxelSet::from_keys(keys);
    let features = (0..set.len() * channels)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    (set, features)
}

/// Scatters sparse features into a dense `[1, C, G, G, G]` grid.
fn densify(set: &VoxelSet, features: &[f32], channels: usize, grid: usize) -> Vec<f32> {
    let mut dense = vec![0.0; channels * grid * grid * grid];
    for (i, k) in set.keys.iter().enumerate() {
        for c in 0..channels {
            let (x, y, z) = (k[0] as usize, k[1] as usize, k[2] as usize);
            dense[((c * grid + x) * grid + y) * grid + z] = features[i * channels + c];
        }
    }
    dense
}

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_into_vec_as::<f32>().unwrap()
}

fn conv_with(
    weight: Vec<f32>,
    offsets: usize,
    cin: usize,
    cout: usize,
    device: &Device,
) -> SparseConv {
    let w = Tensor::<3>::from_data(TensorData::new(weight, [offsets, cin, cout]), device);
    SparseConv {
        weight: Param::initialized(ParamId::new(), w),
    }
}

/// Dense weight `[out, in, 2|3, 2|3, 2|3]` (or `[in, out, ...]` when transposed) from
/// per-offset `[in, out]` matrices.
fn dense_weight(
    weight: &[f32],
    offsets: usize,
    cin: usize,
    cout: usize,
    transposed: bool,
) -> Vec<f32> {
    let k = if offsets == 27 { 3 } else { 2 };
    let mut dense = vec![0.0; cin * cout * offsets];
    for (o, (kx, ky, kz)) in (0..offsets)
        .map(|o| (o / (k * k), (o / k) % k, o % k))
        .enumerate()
    {
        for c in 0..cin {
            for d in 0..cout {
                let spatial = (kx * k + ky) * k + kz;
                let index = if transposed {
                    (c * cout + d) * offsets + spatial
                } else {
                    (d * cin + c) * offsets + spatial
                };
                dense[index] = weight[(o * cin + c) * cout + d];
            }
        }
    }
    dense
}

#[test]
fn submanifold_conv_equals_dense_conv3d_at_occupied_voxels() {
    let device = Device::flex();
    let (cin, cout) = (3, 4);
    let (set, features) = sparse_block(cin, 11);
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let weight: Vec<f32> = (0..27 * cin * cout)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let map = KernelMap::submanifold(&set, &device);
    let conv = conv_with(weight.clone(), 27, cin, cout, &device);
    let x = Tensor::<2>::from_data(TensorData::new(features.clone(), [set.len(), cin]), &device);
    let sparse = values(conv.forward(x, &map));

    let g = GRID;
    let dense_x = Tensor::<5>::from_data(
        TensorData::new(densify(&set, &features, cin, g), [1, cin, g, g, g]),
        &device,
    );
    let w = Tensor::<5>::from_data(
        TensorData::new(
            dense_weight(&weight, 27, cin, cout, false),
            [cout, cin, 3, 3, 3],
        ),
        &device,
    );
    let dense = values(conv3d(
        dense_x,
        w,
        None,
        ConvOptions::new([1, 1, 1], [1, 1, 1], [1, 1, 1], 1),
    ));
    for (i, k) in set.keys.iter().enumerate() {
        for d in 0..cout {
            let (x, y, z) = (k[0] as usize, k[1] as usize, k[2] as usize);
            let expected = dense[((d * g + x) * g + y) * g + z];
            let got = sparse[i * cout + d];
            assert!(
                (expected - got).abs() < 1e-4,
                "voxel {k:?} channel {d}: {got} vs {expected}"
            );
        }
    }
}

#[test]
fn down_and_transposed_up_conv_equal_dense_strided_convs() {
    let device = Device::flex();
    let (cin, cout) = (3, 2);
    let (set, features) = sparse_block(cin, 21);
    let (coarse, parent_of, slots) = set.coarsen();
    let down_map = KernelMap::downsample(&parent_of, &slots, coarse.len(), &device);
    let mut rng = ChaCha8Rng::seed_from_u64(22);
    let weight: Vec<f32> = (0..8 * cin * cout)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let conv = conv_with(weight.clone(), 8, cin, cout, &device);
    let g = GRID;
    let h = GRID / 2;

    // Down: fine → coarse.
    let x = Tensor::<2>::from_data(TensorData::new(features.clone(), [set.len(), cin]), &device);
    let sparse = values(conv.forward(x, &down_map));
    let dense_x = Tensor::<5>::from_data(
        TensorData::new(densify(&set, &features, cin, g), [1, cin, g, g, g]),
        &device,
    );
    let w = Tensor::<5>::from_data(
        TensorData::new(
            dense_weight(&weight, 8, cin, cout, false),
            [cout, cin, 2, 2, 2],
        ),
        &device,
    );
    let dense = values(conv3d(
        dense_x,
        w,
        None,
        ConvOptions::new([2, 2, 2], [0, 0, 0], [1, 1, 1], 1),
    ));
    for (i, k) in coarse.keys.iter().enumerate() {
        for d in 0..cout {
            let (x, y, z) = (k[0] as usize, k[1] as usize, k[2] as usize);
            let expected = dense[((d * h + x) * h + y) * h + z];
            assert!((expected - sparse[i * cout + d]).abs() < 1e-4);
        }
    }

    // Up: coarse → fine, with the transposed map.
    let coarse_features: Vec<f32> = (0..coarse.len() * cin)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let x = Tensor::<2>::from_data(
        TensorData::new(coarse_features.clone(), [coarse.len(), cin]),
        &device,
    );
    let sparse = values(conv.forward_transposed(x, &down_map));
    let dense_x = Tensor::<5>::from_data(
        TensorData::new(
            densify(&coarse, &coarse_features, cin, h),
            [1, cin, h, h, h],
        ),
        &device,
    );
    let w = Tensor::<5>::from_data(
        TensorData::new(
            dense_weight(&weight, 8, cin, cout, true),
            [cin, cout, 2, 2, 2],
        ),
        &device,
    );
    let options = ConvTransposeOptions::new([2, 2, 2], [0, 0, 0], [0, 0, 0], [1, 1, 1], 1);
    let dense = values(conv_transpose3d(dense_x, w, None, options));
    for (i, k) in set.keys.iter().enumerate() {
        for d in 0..cout {
            let (x, y, z) = (k[0] as usize, k[1] as usize, k[2] as usize);
            let expected = dense[((d * g + x) * g + y) * g + z];
            assert!((expected - sparse[i * cout + d]).abs() < 1e-4);
        }
    }
}
