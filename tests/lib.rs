//! End-to-end tests of the HUGS factory: real processes, real files, read back by pyarrow and DuckDB.
//!
//! Helpers shared by the tests: where the built binaries and the set-up's Python live.

use std::path::PathBuf;

/// A binary of this workspace, built by `cargo build --workspace --bins` (scripts/test.sh does).
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test binary path");
    // target/<profile>/deps/<test> → target/<profile>/<name>
    let dir = exe.parent().and_then(|d| d.parent()).expect("target dir");
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} not built: run `cargo build --workspace --bins` first (scripts/test.sh does)",
        path.display()
    );
    path
}

/// The Python of `.deps/venv` (numpy, pyarrow, duckdb), installed by scripts/setup.sh.
pub fn python() -> PathBuf {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../.deps/venv/bin/python");
    assert!(p.exists(), "{} missing: run scripts/setup.sh", p.display());
    p
}
