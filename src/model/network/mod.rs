//! The networks' building blocks and the LiDiff-style denoiser, one definition of each.
//!
//! | file | what it holds |
//! | --- | --- |
//! | `voxels.rs` | voxel sets, the 27-offset kernel maps, downsampling tables |
//! | `sparse_conv/` | the layers: sparse convolution, dense, norm, conv / resample / residual blocks |
//! | `cpu.rs` | the inference path: `Rows`, the sparse convolution on per-map tap pairs (register-blocked small GEMMs), row-tiled GEMM |
//! | `hierarchy.rs` | [`SparseHierarchy`]: every stride's voxels and kernel maps for one cloud |
//! | `condition.rs` | the condition encoder on the scan and the nearest-voxel lookup ([`Condition`]) |
//! | `unet/` | the sparse UNet ([`SparseEncoder`], [`UpStage`]), timestep modulation, [`Denoiser`], [`DiffusionNetwork`] |
//!
//! The refiner (`model::refine`) is built from the same encoder and blocks.

pub mod condition;
pub mod cpu;
pub mod hierarchy;
pub mod sparse_conv;
pub mod unet;
pub mod voxels;

pub use condition::{Condition, ConditionEncoder, condition_cell};
pub use cpu::with_reference_convolution;
pub use hierarchy::{INPUT_FEATURES, SparseHierarchy};
pub use sparse_conv::{
    ConvBlock, Dense, ResampleBlock, ResidualBlock, SparseConv, VoxelNorm, constant_param,
    normal_param,
};
pub use unet::{
    Denoiser, DiffusionNetwork, DownStage, Modulation, SparseEncoder, UpStage, residual_stack,
    timestep_embedding,
};
pub use voxels::{
    CENTER_OFFSET, KernelMap, OffsetPairs, VoxelLookup, VoxelSet, downsample_table, index_tensor,
    kernel_offsets, submanifold_table,
};
