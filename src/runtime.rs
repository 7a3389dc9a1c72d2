//! What the process runs on: libtorch's compute device and thread count, the allocator's settings, and drlisa's
//! cache folder.

/// The device the forward model runs on: the first CUDA GPU when libtorch sees one, else the CPU.
pub fn device() -> tch::Device {
    tch::Device::cuda_if_available()
}

/// One line for `--version` and benchmark headers, e.g. `libtorch 2.13.0, device cpu (2 threads)`.
pub fn describe() -> String {
    let device = match device() {
        tch::Device::Cuda(i) => format!("cuda:{i} of {}", tch::Cuda::device_count()),
        _ => "cpu".to_string(),
    };
    let malloc = if GLIBC && !allocator_tuned() { ", glibc malloc defaults" } else { "" };
    format!(
        "{} (built for libtorch {}, device {device}, {} intra-op threads{malloc})",
        env!("CARGO_PKG_VERSION"),
        LIBTORCH_VERSION,
        tch::get_num_threads()
    )
}

/// Set to `1`, [`tune_allocator`] leaves glibc's malloc settings alone (to measure what the tuning gains).
pub const MALLOC_DEFAULTS_VAR: &str = "DRLISA_MALLOC_DEFAULTS";

static ALLOCATOR_TUNED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Keeps freed memory in the process for reuse instead of handing it back to the kernel at once (glibc only;
/// the binary calls it first). libtorch allocates every inference batch's activations afresh, up to 23 MB a
/// tensor; with glibc's defaults they come from `mmap` or from heap that was trimmed back to the kernel after
/// the batch before, and each of their pages faults in again: 0.9–2.0 million page faults and 2–5 s of kernel
/// time in 15 scans of the `fast` model. Allocations under 32 MiB served from the heap, and trimming only beyond
/// 512 MiB of free memory, cut that to ≈ 50 000 faults and a scan to about 0.77 of the time (docs/models.md).
/// The price: after a peak, up to 512 MiB of freed memory stays mapped.
pub fn tune_allocator() {
    if std::env::var(MALLOC_DEFAULTS_VAR).is_ok_and(|v| v == "1") {
        return;
    }
    let ok = set_malloc_thresholds(32 << 20, 512 << 20);
    ALLOCATOR_TUNED.store(ok, std::sync::atomic::Ordering::Relaxed);
}

/// Whether this build runs on glibc's malloc, the one [`tune_allocator`] tunes.
const GLIBC: bool = cfg!(all(target_os = "linux", target_env = "gnu"));

/// glibc's `M_MMAP_THRESHOLD` and `M_TRIM_THRESHOLD`, in bytes; whether both took.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn set_malloc_thresholds(mmap: i32, trim: i32) -> bool {
    // SAFETY: mallopt only changes glibc's malloc parameters (under its own lock).
    unsafe { libc::mallopt(libc::M_MMAP_THRESHOLD, mmap) == 1 && libc::mallopt(libc::M_TRIM_THRESHOLD, trim) == 1 }
}

/// Other allocators keep their own settings.
#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn set_malloc_thresholds(_mmap: i32, _trim: i32) -> bool {
    false
}

/// Whether [`tune_allocator`] changed glibc's settings in this process.
pub fn allocator_tuned() -> bool {
    ALLOCATOR_TUNED.load(std::sync::atomic::Ordering::Relaxed)
}

/// The sum of a parallel iterator's values in their order, whatever the thread count and however rayon split
/// the work: rayon's own `sum` adds in the order its threads finish, so the last bits of a result would change
/// from run to run, and a resumed or parallel run would not reproduce an uninterrupted one.
pub fn ordered_sum<I: rayon::iter::IndexedParallelIterator<Item = f64>>(values: I) -> f64 {
    values.collect::<Vec<f64>>().iter().sum()
}

/// The libtorch version tch 0.26 is built against (torch-sys refuses any other).
pub const LIBTORCH_VERSION: &str = "2.13.0";

/// `$DRLISA_CACHE`, else `$XDG_CACHE_HOME/drlisa`, else `~/.cache/drlisa`.
pub fn cache_dir() -> std::path::PathBuf {
    if let Some(p) = std::env::var_os("DRLISA_CACHE") {
        return std::path::PathBuf::from(p);
    }
    let base = std::env::var_os("XDG_CACHE_HOME").map(std::path::PathBuf::from).unwrap_or_else(|| {
        std::path::PathBuf::from(std::env::var_os("HOME").unwrap_or_else(|| ".".into())).join(".cache")
    });
    base.join("drlisa")
}
