//! Stages: streaming transforms from input topics to output topics.

pub mod complete;
pub mod copy;
pub mod distill;
pub mod eval;
pub mod info;
pub mod ingest;
pub mod map;
pub mod pairs;
pub mod scans;
