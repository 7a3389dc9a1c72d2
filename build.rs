//! Give every binary and test of this package an rpath to libtorch, so that they run without
//! `LD_LIBRARY_PATH` (torch-sys only passes `-rpath` to its own C++ step).
fn main() {
    if let Ok(lib) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}");
    }
}
