//! The `tacdex_core` Python extension: a thin layer that validates, converts and
//! releases the GIL around the Rust core.
use pyo3::prelude::*;

mod arrays;
mod driver;
mod errors;
mod hand;
mod robot;

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    // `add` and `add_class` also append each name to the module's `__all__`.
    m.add_class::<robot::PyRobot>()?;
    m.add_class::<hand::PyHand>()?;
    m.add("FEATURE_KEYS", tactile_core::FEATURE_KEYS.to_vec())?;
    // [driver-register] paxini_driver bindings are registered here.
    driver::register(m)?;
    Ok(())
}
