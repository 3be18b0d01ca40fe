//! Large output buffers that fail with [`TactileError::OutOfMemory`] instead of aborting
//! the process (an abort kills a notebook's kernel). Linux overcommits: an allocation far
//! beyond the memory there is can succeed and then get the process killed while it is
//! written, so a large size is also checked against the memory available.
//!
//! Asking the kernel (reading /proc/meminfo) costs about 10 us, more than a whole one-frame
//! `featurize` (issue 34), so only requests above [`QUERY_THRESHOLD`] ask it; smaller ones
//! are left to the allocator (a null return is still an error, not an abort). Callers that
//! allocate several buffers check their total once with [`ensure`] and then allocate each
//! with [`zeroed_prechecked`], so a call asks the kernel at most once.
use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::{Result, TactileError};

/// Requests up to this many bytes are not checked against the kernel's figure.
pub const QUERY_THRESHOLD: u64 = 64 << 20;

static QUERIES: AtomicU64 = AtomicU64::new(0);

/// How many times this process has read the kernel's memory figure (for tests: a small
/// call must not read it).
pub fn memory_queries() -> u64 {
    QUERIES.load(Ordering::Relaxed)
}

/// Memory the kernel says is available (MemAvailable + SwapFree), if it says.
pub fn available_bytes() -> Option<u64> {
    QUERIES.fetch_add(1, Ordering::Relaxed);
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let field = |name: &str| -> Option<u64> {
        let line = text.lines().find(|l| l.starts_with(name))?;
        line.split_whitespace().nth(1)?.parse::<u64>().ok().map(|kb| kb * 1024)
    };
    Some(field("MemAvailable:")? + field("SwapFree:").unwrap_or(0))
}

/// Bytes for `counts` elements of `size` bytes each; `None` on overflow.
pub fn bytes_of(counts: &[usize], size: usize) -> Option<u64> {
    counts.iter().try_fold(size as u64, |acc, &n| acc.checked_mul(n as u64))
}

/// Fail if `bytes` (or an overflowed size, `None`) cannot be had. The kernel is asked only
/// when `bytes` is above [`QUERY_THRESHOLD`].
pub fn ensure(what: &str, bytes: Option<u64>) -> Result<()> {
    match bytes {
        Some(b) if b <= QUERY_THRESHOLD => Ok(()),
        Some(b) if b <= isize::MAX as u64 => {
            let available = available_bytes();
            if available.is_none_or(|a| b <= a) {
                Ok(())
            } else {
                Err(TactileError::OutOfMemory { what: what.to_string(), bytes, available })
            }
        }
        _ => Err(TactileError::OutOfMemory { what: what.to_string(), bytes, available: available_bytes() }),
    }
}

/// Elements whose all-zero bit pattern is a valid value.
pub trait Zeroable: Copy {}
impl Zeroable for f32 {}
impl Zeroable for f64 {}
impl Zeroable for i64 {}

/// `vec![0; n]`, but an error when the memory is not there.
pub fn zeroed<T: Zeroable>(what: &str, n: usize) -> Result<Vec<T>> {
    ensure(what, bytes_of(&[n], std::mem::size_of::<T>()))?;
    zeroed_prechecked(what, n)
}

/// `zeroed` for a buffer whose size the caller has already passed to [`ensure`] (e.g. in
/// the total of several buffers): it does not ask the kernel again. A failed allocation
/// is still an error.
pub fn zeroed_prechecked<T: Zeroable>(what: &str, n: usize) -> Result<Vec<T>> {
    let size = std::mem::size_of::<T>();
    if n == 0 || size == 0 {
        return Ok(Vec::new());
    }
    let oom = || TactileError::OutOfMemory { what: what.to_string(), bytes: bytes_of(&[n], size), available: available_bytes() };
    let layout = std::alloc::Layout::array::<T>(n).map_err(|_| oom())?;
    // SAFETY: a non-zero layout; a null return is handled; the block comes from the global
    // allocator with exactly the layout `Vec<T>` uses for capacity n, and zero bytes are a
    // valid T (`Zeroable`), so the n elements are initialised.
    unsafe {
        let p = std::alloc::alloc_zeroed(layout) as *mut T;
        if p.is_null() {
            return Err(oom());
        }
        Ok(Vec::from_raw_parts(p, n, n))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn huge_requests_are_errors() {
        let e = zeroed::<f64>("test buffer", usize::MAX / 4).unwrap_err();
        assert!(matches!(e, TactileError::OutOfMemory { .. }));
        assert!(e.to_string().contains("test buffer"), "{e}");
        assert!(ensure("x", None).is_err());
        assert_eq!(zeroed::<f32>("small", 5).unwrap(), vec![0.0; 5]);
    }

    #[test]
    fn only_large_requests_ask_the_kernel() {
        // Other tests run in parallel threads and may ask too: count only lower bounds
        // that a regression would break (no query for many small requests).
        let before = memory_queries();
        for _ in 0..1000 {
            ensure("small", Some(QUERY_THRESHOLD)).unwrap();
            zeroed::<f32>("small", 1024).unwrap();
        }
        let small = memory_queries() - before;
        assert!(small < 1000, "{small} kernel queries for 2000 small requests");
        let before = memory_queries();
        let e = ensure("huge", Some(isize::MAX as u64)).unwrap_err();
        assert!(memory_queries() > before, "a huge request must be checked against the kernel");
        assert!(e.to_string().contains("huge"), "{e}");
    }
}
