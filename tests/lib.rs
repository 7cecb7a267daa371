//! End-to-end tests of the HUGS factory: real processes, real files, read back by pyarrow and DuckDB.
//!
//! Helpers shared by the tests: where the built binaries and the set-up's Python live.

use std::path::PathBuf;
use std::process::Child;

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

/// Runs a Python script (with `args`) in `.deps/venv` and returns its stdout, trimmed; panics with
/// its stderr when it fails.
pub fn python_check(script: &str, args: &[&std::path::Path]) -> String {
    let out =
        std::process::Command::new(python()).arg("-c").arg(script).args(args).output().expect("python runs");
    assert!(out.status.success(), "python failed:\n{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).trim().to_string()
}

/// Compares two runs' datasets with pyarrow: the same rows with the same values, except the
/// columns that say where and how fast a row was made (`worker_id`, `optimize_time_s` and the CPU
/// seconds per stage). Prints
/// `same <rows>`, or `differ …` with the columns that differ.
const SAME_DATASET: &str = r#"
import sys, pyarrow.parquet as pq
def load(d):
    t = pq.read_table(d + '/grasps').drop_columns(
        ['worker_id', 'optimize_time_s', 'prior_cpu_s', 'optimize_cpu_s', 'filter_cpu_s'])
    return t.sort_by([('scene_id', 'ascending'), ('attempt_index', 'ascending')])
a, b = load(sys.argv[1]), load(sys.argv[2])
if a.equals(b):
    print('same', a.num_rows)
else:
    print('differ', a.num_rows, b.num_rows, [c for c in a.column_names if c in b.column_names and not a[c].equals(b[c])])
"#;

/// Asserts that the run directories `a` and `b` hold the same dataset of `rows` rows (see
/// [`SAME_DATASET`]).
pub fn assert_same_dataset(a: &std::path::Path, b: &std::path::Path, rows: usize) {
    let verdict = python_check(SAME_DATASET, &[a, b]);
    assert_eq!(verdict, format!("same {rows}"), "{} vs {}", a.display(), b.display());
}

/// A process a test started; killed (by its PID) and reaped when dropped, so a failing test leaves
/// no server behind.
pub struct Proc(pub Option<Child>);

impl Drop for Proc {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}
