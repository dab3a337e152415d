//! Training runs over MCAP files, the glue between [`crate::mcap_io`] and
//! [`crate::model::training`]: the examples `train`, `distill` and `train-refiner` read, and the
//! distillation loop with its viewer trace. Unlike the stages, a run's output is a model, not an
//! MCAP file derived from its input.

pub mod distill;
pub mod examples;

pub use distill::{TraceOptions, run_distill};
pub use examples::{load_occupancy_examples, load_refiner_examples, load_training_pairs};
