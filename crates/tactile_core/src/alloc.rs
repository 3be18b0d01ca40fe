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
//!
//! A request may take what is available less a margin ([`usable_bytes`], issue 35): all of
//! MemAvailable is not there to take (part of the page cache it counts stays, the process
//! grows as the outputs reach numpy, other processes go on), and a request that takes all of
//! it gets the process killed while it is written. In a container the figure is also capped
//! by the room under its cgroup's limit: MemAvailable is the host's.
use std::path::Path;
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

/// The margin [`usable_bytes`] keeps: this share of what is available, and at least
/// [`MARGIN_MIN`].
pub const MARGIN_DIVISOR: u64 = 8;
pub const MARGIN_MIN: u64 = 512 << 20;

/// Memory the kernel says is available (MemAvailable + SwapFree), capped by the room under
/// this process's cgroup memory limits where it has any; None where the kernel does not say.
pub fn available_bytes() -> Option<u64> {
    QUERIES.fetch_add(1, Ordering::Relaxed);
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let field = |name: &str| -> Option<u64> {
        let line = text.lines().find(|l| l.starts_with(name))?;
        line.split_whitespace().nth(1)?.parse::<u64>().ok().map(|kb| kb * 1024)
    };
    let meminfo = field("MemAvailable:")? + field("SwapFree:").unwrap_or(0);
    let groups = std::fs::read_to_string("/proc/self/cgroup").unwrap_or_default();
    Some(cgroup_room(&groups, Path::new("/sys/fs/cgroup")).map_or(meminfo, |room| room.min(meminfo)))
}

/// What one request may take of `available`: all but the margin (see the module notes).
pub fn usable_bytes(available: u64) -> u64 {
    available.saturating_sub((available / MARGIN_DIVISOR).max(MARGIN_MIN))
}

/// The room under the memory limits of the cgroup `groups` (/proc/self/cgroup's text) names
/// and of its ancestors, in the hierarchy mounted at `mount`: each limit less what its group
/// uses, less the page cache the kernel can drop for it (inactive files). cgroup v1's memory
/// controller where the process has one, else v2. None where no group has a limit.
fn cgroup_room(groups: &str, mount: &Path) -> Option<u64> {
    let v1 = groups.lines().find_map(|l| {
        let mut fields = l.splitn(3, ':').skip(1);
        let controllers = fields.next()?;
        controllers.split(',').any(|c| c == "memory").then(|| fields.next()).flatten()
    });
    let (root, group, limit_file, usage_file, dropped_key) = match v1 {
        Some(group) => (mount.join("memory"), group, "memory.limit_in_bytes", "memory.usage_in_bytes", "total_inactive_file"),
        None => (mount.to_path_buf(), groups.lines().find_map(|l| l.strip_prefix("0::"))?, "memory.max", "memory.current", "inactive_file"),
    };
    let number = |text: &str| text.trim().parse::<u64>().ok(); // v2's "max" is no limit
    let mut room: Option<u64> = None;
    // Up to the root of what is mounted: a group outside this container's view is not there.
    for dir in Path::new(group.trim()).ancestors() {
        let dir = root.join(dir.strip_prefix("/").unwrap_or(dir));
        let read = |file: &str| std::fs::read_to_string(dir.join(file)).ok();
        let (Some(limit), Some(usage)) = (read(limit_file).and_then(|t| number(&t)), read(usage_file).and_then(|t| number(&t))) else {
            continue;
        };
        let dropped = read("memory.stat")
            .and_then(|stat| stat.lines().find_map(|l| number(l.strip_prefix(dropped_key)?.strip_prefix(' ')?)))
            .unwrap_or(0);
        let here = limit.saturating_sub(usage.saturating_sub(dropped));
        room = Some(room.map_or(here, |r| r.min(here)));
    }
    room
}

/// Bytes for `counts` elements of `size` bytes each; `None` on overflow.
pub fn bytes_of(counts: &[usize], size: usize) -> Option<u64> {
    counts.iter().try_fold(size as u64, |acc, &n| acc.checked_mul(n as u64))
}

/// Fail if `bytes` (or an overflowed size, `None`) cannot be had: more than
/// [`usable_bytes`] of what is available. The kernel is asked only when `bytes` is above
/// [`QUERY_THRESHOLD`].
pub fn ensure(what: &str, bytes: Option<u64>) -> Result<()> {
    match bytes {
        Some(b) if b <= QUERY_THRESHOLD => Ok(()),
        Some(b) if b <= isize::MAX as u64 => {
            let available = available_bytes();
            if available.is_none_or(|a| b <= usable_bytes(a)) {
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
    fn a_margin_is_kept() {
        const GIB: u64 = 1 << 30;
        // issue 35: 21.5 GiB of 22 GiB available passed, and the process was killed
        assert!(usable_bytes(22 * GIB) < 21 * GIB);
        assert_eq!(usable_bytes(16 * GIB), 14 * GIB);
        assert_eq!(usable_bytes(2 * GIB), 2 * GIB - MARGIN_MIN);
        assert_eq!(usable_bytes(MARGIN_MIN / 2), 0);
    }

    #[test]
    fn the_cgroup_limit_caps_what_is_available() {
        let tmp = std::env::temp_dir().join(format!("tactile_core_cgroup_{}", std::process::id()));
        let write = |path: &str, text: &str| {
            let p = tmp.join(path);
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(p, text).unwrap();
        };
        // v2: a 4 GiB limit on the parent, none ("max") on the process's own group
        write("memory.max", "max\n");
        write("lab/memory.max", "4294967296\n");
        write("lab/memory.current", "1073741824\n");
        write("lab/memory.stat", "anon 1\ninactive_file 536870912\nactive_file 2\n");
        write("lab/job/memory.max", "max\n");
        write("lab/job/memory.current", "1000\n");
        // 4 GiB less (1 GiB used less 0.5 GiB of droppable cache)
        assert_eq!(cgroup_room("0::/lab/job\n", &tmp), Some((4 << 30) - (1 << 29)));
        assert_eq!(cgroup_room("0::/\n", &tmp), None);
        // v1's memory controller, where there is one: its own files and names
        write("memory/memory.limit_in_bytes", "9223372036854771712\n");
        write("memory/memory.usage_in_bytes", "0\n");
        write("memory/box/memory.limit_in_bytes", "2147483648\n");
        write("memory/box/memory.usage_in_bytes", "1073741824\n");
        write("memory/box/memory.stat", "inactive_file 5\ntotal_inactive_file 268435456\n");
        assert_eq!(cgroup_room("5:cpu:/box\n4:memory,hugetlb:/box\n0::/lab/job\n", &tmp), Some((1 << 30) + (1 << 28)));
        std::fs::remove_dir_all(&tmp).unwrap();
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
