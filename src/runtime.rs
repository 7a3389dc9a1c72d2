//! What the process runs on: libtorch's compute device and thread count, and drlisa's cache folder.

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
    format!(
        "{} (built for libtorch {}, device {device}, {} intra-op threads)",
        env!("CARGO_PKG_VERSION"),
        LIBTORCH_VERSION,
        tch::get_num_threads()
    )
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
