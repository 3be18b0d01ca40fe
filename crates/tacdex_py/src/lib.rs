//! The `tacdex_core` Python extension: a thin layer that validates, converts and
//! releases the GIL around the Rust core.
use pyo3::prelude::*;

mod arrays;
mod driver;
mod driver_results;
mod errors;
mod hand;
mod robot;

/// How many times this process has read the kernel's memory figure (/proc/meminfo) for the
/// MemoryError checks: only requests above 64 MiB read it. For tests.
#[pyfunction]
fn _memory_queries() -> u64 {
    tactile_core::alloc::memory_queries()
}

/// (available, usable): the memory the MemoryError checks see (MemAvailable + SwapFree,
/// capped by the cgroup's room) and what one request may take of it (less the margin), in
/// bytes; None where the kernel does not say. For tests. Reads the kernel's figure.
#[pyfunction]
fn _memory_figures() -> Option<(u64, u64)> {
    tactile_core::alloc::available_bytes().map(|a| (a, tactile_core::alloc::usable_bytes(a)))
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    // `add` and `add_class` also append each name to the module's `__all__`.
    m.add_class::<robot::PyRobot>()?;
    m.add_class::<hand::PyHand>()?;
    m.add("FEATURE_KEYS", tactile_core::FEATURE_KEYS.to_vec())?;
    m.add_function(wrap_pyfunction!(_memory_queries, m)?)?;
    m.add_function(wrap_pyfunction!(_memory_figures, m)?)?;
    // [driver-register] the sensor (paxini_protocol) and log (tacdex_log) bindings.
    driver::register(m)?;
    Ok(())
}
