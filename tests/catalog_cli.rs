//! `hugs scenes build` as a user runs it; the catalog read back by pyarrow and DuckDB.

use std::process::Command;

use hugs_e2e::{bin, python};

/// `hugs scenes build --objects <objects> --out <out>`, run to its end.
fn scenes_build(objects: impl AsRef<std::ffi::OsStr>, out: &std::path::Path) -> std::process::Output {
    Command::new(bin("hugs"))
        .args(["scenes", "build", "--objects"])
        .arg(objects)
        .arg("--out")
        .arg(out)
        .output()
        .expect("hugs runs")
}

#[test]
fn builtin_catalog_builds_and_reads_in_pyarrow_and_duckdb() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("run/scenes.parquet");
    let res = scenes_build("builtin", &out);
    let stdout = String::from_utf8_lossy(&res.stdout);
    assert!(res.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&res.stderr));
    assert!(stdout.contains("objects: 48\n"), "{stdout}");
    assert!(stdout.contains("skipped objects: 0\n"), "{stdout}");
    let scenes: usize = stdout
        .lines()
        .find_map(|l| l.strip_prefix("scenes: "))
        .and_then(|n| n.trim().parse().ok())
        .expect("summary has a scene count");
    assert!(scenes >= 48 * 12, "{scenes}");
    // The built-in objects were written next to the catalog.
    let entries: Vec<String> = std::fs::read_dir(dir.path().join("run/objects"))
        .expect("objects dir")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(entries.iter().filter(|n| n.ends_with(".obj")).count(), 48);
    assert_eq!(entries.iter().filter(|n| n.ends_with(".pieces")).count(), 48, "each object's convex pieces");
    assert!(stdout.contains("solids (objects, convex pieces):\n"), "{stdout}");

    let script = r#"
import sys, pyarrow.parquet as pq, duckdb
path = sys.argv[1]
t = pq.read_table(path)
names = t.schema.names
assert names == ["scene_id", "object_id", "mesh_path", "pose_index", "pose_probability", "position",
                 "quaternion_wxyz", "half_diagonal_m", "scale_factor", "mass_kg", "pieces_source", "pieces",
                 "pieces_volume_ratio", "pieces_hausdorff_m"], names
assert t.schema.metadata[b"hugs.schema_version"] == sys.argv[2].encode()
con = duckdb.connect()
n, ids, scales, zmin, maxmass = con.execute(
    f"select count(*), count(distinct scene_id), count(distinct half_diagonal_m), "
    f"min(position[3]), max(mass_kg) from '{path}'").fetchone()
assert n == ids, (n, ids)
assert scales == 12, scales
assert maxmass <= 0.5 + 1e-12, maxmass
(minpieces, worst, sources), = con.execute(
    f"select min(pieces), max(pieces_hausdorff_m / half_diagonal_m), string_agg(distinct pieces_source, ',' order by pieces_source) from '{path}'").fetchall()
assert minpieces >= 1 and worst <= 0.03, (minpieces, worst)
assert sources == "coacd,hull", sources
print(n)
"#;
    let py = Command::new(python())
        .arg("-c")
        .arg(script)
        .arg(&out)
        .arg(hugs_schemas::SCHEMA_VERSION.to_string())
        .output()
        .expect("python runs");
    assert!(py.status.success(), "{}", String::from_utf8_lossy(&py.stderr));
    let rows: usize = String::from_utf8_lossy(&py.stdout).trim().parse().expect("row count");
    assert_eq!(rows, scenes);
}

#[test]
fn bad_object_sources_fail_with_a_message_that_names_them() {
    let dir = tempfile::tempdir().expect("tempdir");
    let missing = dir.path().join("no-such-dir");
    let res = scenes_build(&missing, &dir.path().join("s.parquet"));
    assert!(!res.status.success());
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(err.contains("no-such-dir"), "{err}");

    // A directory of only broken meshes: an error listing each with its reason, no catalog written.
    let meshes = dir.path().join("meshes");
    std::fs::create_dir_all(&meshes).expect("mkdir");
    std::fs::write(meshes.join("empty.obj"), "").expect("write");
    std::fs::write(meshes.join("tri.obj"), "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n").expect("write");
    let out = dir.path().join("s.parquet");
    let res = scenes_build(&meshes, &out);
    assert!(!res.status.success());
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(
        err.contains("empty.obj: empty mesh (0 vertices, 0 faces)\n")
            && err
                .contains("tri.obj: degenerate mesh encloses no volume (a flat open surface of 1 triangles"),
        "{err}"
    );
    assert!(!out.exists());

    // One good mesh beside them: a catalog, whose summary still counts (and names) what was skipped.
    let cube = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nv 0 0 1\nv 1 0 1\nv 0 1 1\nv 1 1 1\n\
                f 1 3 2\nf 2 3 4\nf 5 6 7\nf 6 8 7\nf 1 2 5\nf 2 6 5\nf 3 7 4\nf 4 7 8\nf 1 5 3\nf 3 5 7\nf 2 4 6\nf 4 8 6\n";
    std::fs::write(meshes.join("cube.obj"), cube).expect("write");
    std::fs::write(meshes.join("readme.txt"), "hello").expect("write");
    let res = scenes_build(&meshes, &out);
    let stdout = String::from_utf8_lossy(&res.stdout);
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    assert!(stdout.contains("skipped objects: 2\n"), "{stdout}");
    assert!(stdout.contains("ignored files (not .obj, .stl or .ply): 1\n"), "{stdout}");
    let res = Command::new(bin("hugs")).args(["scenes", "summary"]).arg(&out).output().expect("hugs runs");
    let summary = String::from_utf8_lossy(&res.stdout);
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    assert!(summary.contains("objects: 1\nskipped objects: 2\n"), "{summary}");
    assert!(summary.contains("empty.obj: empty mesh"), "{summary}");
}
