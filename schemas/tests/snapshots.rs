//! Pins each Arrow schema: a change to a file layout must be deliberate. Regenerate with
//! `UPDATE_SNAPSHOTS=1 cargo test -p hugs-schemas --test snapshots` and review the diff.

use std::path::PathBuf;

fn check(name: &str, schema: arrow_schema::Schema) {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("snapshots").join(format!("{name}.txt"));
    let text = hugs_schemas::schema_to_text(&schema);
    if std::env::var_os("UPDATE_SNAPSHOTS").is_some() {
        std::fs::create_dir_all(path.parent().expect("snapshot dir")).expect("create snapshot dir");
        std::fs::write(&path, &text).expect("write snapshot");
        return;
    }
    let want = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e}; run with UPDATE_SNAPSHOTS=1 to create it", path.display()));
    assert_eq!(
        text, want,
        "schema `{name}` changed; if deliberate, bump SCHEMA_VERSION and update the snapshot"
    );
}

#[test]
fn scene_schema_snapshot() {
    check("scenes", hugs_schemas::scene_schema());
}

#[test]
fn grasp_schema_snapshot() {
    check("grasps", hugs_schemas::grasp_schema());
}

#[test]
fn stats_schema_snapshot() {
    check("stats", hugs_schemas::stats_schema());
}
