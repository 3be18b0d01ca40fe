//! The `tacdex_core` Python extension: a thin layer that validates, converts and
//! releases the GIL around the Rust core.
use pyo3::prelude::*;
use pyo3::types::PyList;

mod arrays;
mod driver;
mod errors;
mod hand;
mod robot;

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("__all__", PyList::new(m.py(), ["Robot", "Hand", "FEATURE_KEYS", "__version__"])?)?;
    m.add_class::<robot::PyRobot>()?;
    m.add_class::<hand::PyHand>()?;
    m.add("FEATURE_KEYS", tactile_core::FEATURE_KEYS.to_vec())?;
    // [driver-register] paxini_driver bindings are registered here.
    driver::register(m)?;
    Ok(())
}
