//! Records where scripts/setup.sh unpacked CoACD's library (`.deps/coacd/coacd/lib_coacd.so`, from
//! the PyPI wheel), so that the library is found at run time without `LD_LIBRARY_PATH`.

fn main() {
    println!("cargo:rerun-if-env-changed=HUGS_DEPS_DIR");
    let deps = std::env::var("HUGS_DEPS_DIR").unwrap_or_else(|_| ".deps".into());
    let path = std::path::Path::new(&deps).join("coacd").join("coacd").join("lib_coacd.so");
    let path = std::path::absolute(&path).unwrap_or(path);
    println!("cargo:rustc-env=HUGS_COACD_BUILT_LIB={}", path.display());
}
