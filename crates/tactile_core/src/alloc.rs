//! Large output buffers that fail with [`TactileError::OutOfMemory`] instead of aborting
//! the process (an abort kills a notebook's kernel). Linux overcommits: an allocation far
//! beyond the memory there is can succeed and then get the process killed while it is
//! written, so the size is also checked against the memory available.
use crate::error::{Result, TactileError};

/// Memory the kernel says is available (MemAvailable + SwapFree), if it says.
pub fn available_bytes() -> Option<u64> {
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

/// Fail if `bytes` (or an overflowed size, `None`) cannot be had.
pub fn ensure(what: &str, bytes: Option<u64>) -> Result<()> {
    let available = available_bytes();
    match bytes {
        Some(b) if available.is_none_or(|a| b <= a) && b <= isize::MAX as u64 => Ok(()),
        _ => Err(TactileError::OutOfMemory { what: what.to_string(), bytes, available }),
    }
}

/// Elements whose all-zero bit pattern is a valid value.
pub trait Zeroable: Copy {}
impl Zeroable for f32 {}
impl Zeroable for f64 {}
impl Zeroable for i64 {}

/// `vec![0; n]`, but an error when the memory is not there.
pub fn zeroed<T: Zeroable>(what: &str, n: usize) -> Result<Vec<T>> {
    let size = std::mem::size_of::<T>();
    ensure(what, bytes_of(&[n], size))?;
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
}
