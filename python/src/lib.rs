//! The extension module `lidar_mcap._native`: a shell around `lidar_mcap::python::register`.
use pyo3::prelude::*;

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    lidar_mcap::python::register(m)
}
