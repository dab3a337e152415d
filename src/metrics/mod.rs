//! Completion metrics.
pub mod nearest;
pub use nearest::{chamfer, chamfer_distances, nearest_distances, ChamferDistances, NeighbourIndex};
