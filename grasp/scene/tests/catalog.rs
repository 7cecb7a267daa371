//! Catalog building from the built-in set, a mesh directory with bad files, and a DGN_2k fixture.

use std::path::{Path, PathBuf};

use hugs_scene::{
    CatalogOptions, Mesh, ObjectSource, PieceSource, PreparedObject, build_catalog, builtin_objects, cuboid,
    density,
};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

fn world_vertices(row: &hugs_schemas::SceneRow) -> Vec<Vector3<f64>> {
    let mesh = Mesh::load(Path::new(&row.mesh_path)).expect("mesh file of the scene loads");
    let q = UnitQuaternion::from_quaternion(Quaternion::new(
        row.quaternion[0],
        row.quaternion[1],
        row.quaternion[2],
        row.quaternion[3],
    ));
    let p = Vector3::from(row.position);
    mesh.vertices.iter().map(|v| q * (v * row.scale_factor) + p).collect()
}

#[test]
fn builtin_catalog_scenes_rest_on_the_table_at_exact_scales() {
    let dir = tempfile::tempdir().expect("tempdir");
    let opts = CatalogOptions::new(dir.path().join("objects"));
    let cat = build_catalog(&ObjectSource::Builtin(12), &opts).expect("catalog");
    assert!(cat.skipped.is_empty(), "{:?}", cat.skipped);
    assert_eq!(cat.objects.len(), 12);
    let poses: usize = cat.objects.iter().map(|o| o.poses).sum();
    assert_eq!(cat.scenes.len(), poses * 12);
    // Ids are unique and the order is deterministic.
    let again = build_catalog(&ObjectSource::Builtin(12), &opts).expect("catalog");
    assert_eq!(cat.scenes, again.scenes);
    let mut ids: Vec<_> = cat.scenes.iter().map(|s| s.scene_id.clone()).collect();
    ids.dedup();
    assert_eq!(ids.len(), cat.scenes.len());

    for row in &cat.scenes {
        let w = world_vertices(row);
        let lo = w.iter().fold(Vector3::repeat(f64::INFINITY), |a, v| a.inf(v));
        let hi = w.iter().fold(Vector3::repeat(f64::NEG_INFINITY), |a, v| a.sup(v));
        let half = 0.5 * (hi - lo).norm();
        assert!((half - row.half_diagonal).abs() < 1e-9, "{}: half-diagonal {half}", row.scene_id);
        assert!(lo.z.abs() < 1e-12, "{}: rests at z = {}", row.scene_id, lo.z);
        let obj = PreparedObject::load(&row.object_id, Path::new(&row.mesh_path), 6).expect("object");
        let q = UnitQuaternion::from_quaternion(Quaternion::from(nalgebra::Vector4::new(
            row.quaternion[1],
            row.quaternion[2],
            row.quaternion[3],
            row.quaternion[0],
        )));
        let com = q * (obj.com * row.scale_factor) + Vector3::from(row.position);
        assert!(
            com.x.abs() < 1e-12 && com.y.abs() < 1e-12,
            "{}: centre of mass over the origin",
            row.scene_id
        );
        let volume = obj.volume * row.scale_factor.powi(3);
        let want = (density(row.half_diagonal) * volume).min(0.5);
        assert!((row.mass - want).abs() < 1e-12, "{}: mass {} vs {want}", row.scene_id, row.mass);
        assert!(row.pose_probability > 0.0 && row.pose_probability <= 1.0);
    }
}

#[test]
fn density_rule_gives_the_design_masses() {
    // docs/design.md §7: d(0.06) = 700 kg/m³, mass grows about linearly with scale.
    assert!((density(0.06) - 700.0).abs() < 1e-9);
    assert!((density(0.03) - 2800.0).abs() < 1e-9);
    assert!((density(0.30) - 28.0).abs() < 1e-9);
}

fn write(path: &Path, text: &str) {
    std::fs::create_dir_all(path.parent().expect("parent")).expect("mkdir");
    std::fs::write(path, text).expect("write");
}

fn obj_text(m: &Mesh) -> String {
    let mut s = String::new();
    for v in &m.vertices {
        s += &format!("v {} {} {}\n", v.x, v.y, v.z);
    }
    for f in &m.faces {
        s += &format!("f {} {} {}\n", f[0] + 1, f[1] + 1, f[2] + 1);
    }
    s
}

#[test]
fn a_directory_with_bad_meshes_skips_them_with_reasons_and_keeps_the_rest() {
    let dir = tempfile::tempdir().expect("tempdir");
    let src = dir.path().join("meshes");
    let good = cuboid(0.1, 0.05, 0.02);
    write(&src.join("good_box.obj"), &obj_text(&good));
    // A cube with one face wound backwards: repaired, kept.
    let mut flipped = cuboid(0.05, 0.05, 0.05);
    flipped.faces[4].swap(1, 2);
    write(&src.join("sub/flipped.obj"), &obj_text(&flipped));
    // An ASCII STL of the good box.
    let mut stl = String::from("solid b\n");
    for f in &good.faces {
        stl += "facet normal 0 0 0\nouter loop\n";
        for &i in f {
            let v = good.vertices[i as usize];
            stl += &format!("vertex {} {} {}\n", v.x, v.y, v.z);
        }
        stl += "endloop\nendfacet\n";
    }
    stl += "endsolid b\n";
    write(&src.join("box_stl.stl"), &stl);
    // A PLY of the good box.
    let mut ply = format!(
        "ply\nformat ascii 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nelement face {}\nproperty list uchar int vertex_indices\nend_header\n",
        good.vertices.len(),
        good.faces.len()
    );
    for v in &good.vertices {
        ply += &format!("{} {} {}\n", v.x, v.y, v.z);
    }
    for f in &good.faces {
        ply += &format!("3 {} {} {}\n", f[0], f[1], f[2]);
    }
    write(&src.join("box_ply.ply"), &ply);
    // Bad ones.
    write(&src.join("empty.obj"), "");
    let mut nan = obj_text(&good);
    nan = nan.replacen("v ", "v NaN 0 0\nv ", 1);
    write(&src.join("nan.obj"), &nan.replace("f 1 ", "f 9 ").replacen("f 9 ", "f 1 ", 11));
    let mut open = good.clone();
    open.faces.truncate(11);
    write(&src.join("open.obj"), &obj_text(&open));
    write(&src.join("garbage.stl"), "\u{1}\u{2} this is not an STL file at all");

    write(&src.join("notes.txt"), "not a mesh");
    write(&src.join("good_box.mtl"), "newmtl a");
    // An L of two boxes as two OBJ groups: the file's own convex parts.
    let part = |lo: [f64; 3], size: [f64; 3]| {
        let mut b = cuboid(size[0], size[1], size[2]);
        for v in &mut b.vertices {
            *v += nalgebra::Vector3::new(lo[0] + size[0] / 2.0, lo[1] + size[1] / 2.0, lo[2] + size[2] / 2.0);
        }
        b
    };
    let (a, b) = (part([0.0, 0.0, 0.0], [0.08, 0.02, 0.02]), part([0.0, 0.02, 0.0], [0.02, 0.06, 0.02]));
    let mut ell = String::from("o long\n");
    ell += &obj_text(&a);
    ell += "o short\n";
    ell += &obj_text(&b)
        .lines()
        .map(|l| match l.strip_prefix("f ") {
            Some(f) => format!(
                "f {}\n",
                f.split(' ')
                    .map(|i| (i.parse::<u32>().expect("index") + 8).to_string())
                    .collect::<Vec<_>>()
                    .join(" ")
            ),
            None => format!("{l}\n"),
        })
        .collect::<String>();
    write(&src.join("ell.obj"), &ell);

    let opts = CatalogOptions::new(dir.path().join("objects"));
    let cat = build_catalog(&ObjectSource::Dir(src.clone()), &opts).expect("catalog");
    let kept: Vec<_> = cat.objects.iter().map(|o| o.id.as_str()).collect();
    assert_eq!(
        kept,
        ["box_ply", "box_stl", "ell", "good_box", "open", "sub_flipped"],
        "skipped: {:?}",
        cat.skipped
    );
    let report = |id: &str| cat.objects.iter().find(|o| o.id == id).expect("kept");
    assert_eq!(report("sub_flipped").repairs.flipped_faces, 1);
    assert_eq!(report("sub_flipped").source, PieceSource::Hull);
    // The open box is remeshed into a solid, and says so.
    assert_eq!(report("open").repairs.remeshed, Some((1, 0)));
    assert_eq!(report("open").source, PieceSource::Remeshed);
    assert!(
        report("open").repairs.describe().starts_with("remeshed into a solid (open with 1 hole)"),
        "{}",
        report("open").repairs.describe()
    );
    assert_eq!((report("ell").source, report("ell").pieces), (PieceSource::Parts, 2));
    // Every kept object is in objects/ with its pieces, and its rows name them.
    for o in &cat.objects {
        let pieces = dir.path().join("objects").join(format!("{}.pieces", o.id));
        assert_eq!(std::fs::read_dir(&pieces).expect("pieces written").count(), o.pieces, "{}", o.id);
        let row = cat.scenes.iter().find(|s| s.object_id == o.id).expect("rows");
        assert_eq!(row.solid.pieces as usize, o.pieces);
        assert_eq!(row.solid.source, o.source.as_str());
        assert_eq!(Path::new(&row.mesh_path), dir.path().join("objects").join(format!("{}.obj", o.id)));
    }
    let open_row = cat.scenes.iter().find(|s| s.object_id == "open").expect("open rows");
    assert_eq!(open_row.solid.volume_ratio, None, "an open surface encloses no volume");
    // Skipped objects are named by their file, once; the reason is the problem in words.
    let reason = |file: &str| {
        let path = src.join(file).display().to_string();
        let s = cat
            .skipped
            .iter()
            .find(|s| s.object == path)
            .unwrap_or_else(|| panic!("{file} not skipped: {:?}", cat.skipped));
        assert!(!s.reason.contains(file), "the reason repeats the name: {}", s.reason);
        s.reason.clone()
    };
    assert_eq!(reason("empty.obj"), "empty mesh (0 vertices, 0 faces)");
    assert!(reason("nan.obj").starts_with("vertex 0 has a non-finite coordinate"), "{}", reason("nan.obj"));
    assert!(
        reason("garbage.stl").starts_with("not a valid STL file: truncated"),
        "{}",
        reason("garbage.stl")
    );
    assert_eq!(cat.skipped.len(), 3);
    // Files that are no mesh are listed, a mesh's material is not.
    assert_eq!(cat.ignored, [src.join("notes.txt")]);

    // Objects read from the objects folder itself are not rewritten.
    let own = dir.path().join("own");
    write(&own.join("good_box.obj"), &obj_text(&good));
    let before = std::fs::read_to_string(own.join("good_box.obj")).expect("read");
    let cat_own =
        build_catalog(&ObjectSource::Dir(own.clone()), &CatalogOptions::new(own.clone())).expect("catalog");
    assert_eq!(cat_own.objects.len(), 1);
    assert_eq!(std::fs::read_to_string(own.join("good_box.obj")).expect("read"), before);
    assert!(own.join("good_box.pieces/piece_000.obj").is_file());
    let again =
        build_catalog(&ObjectSource::Dir(own.clone()), &CatalogOptions::new(own.clone())).expect("catalog");
    assert_eq!(
        (again.objects.len(), again.ignored.len()),
        (1, 0),
        "its pieces folder is not read as objects"
    );

    // With repair off the open box is refused, with advice that fits.
    let mut strict = CatalogOptions::new(dir.path().join("strict"));
    strict.preparation.repair = false;
    let cat_strict = build_catalog(&ObjectSource::Dir(src.clone()), &strict).expect("catalog");
    let open = cat_strict.skipped.iter().find(|s| s.object.ends_with("open.obj")).expect("open refused");
    assert_eq!(
        open.reason,
        "not watertight: open with 1 hole (3 boundary edges); without --no-repair it is remeshed into a solid (or close it in a mesh editor)"
    );
    // The same box read from OBJ, STL and PLY gives the same scenes.
    let of = |id: &str| {
        cat.scenes.iter().filter(|s| s.object_id == id).map(|s| s.scale_factor).collect::<Vec<_>>()
    };
    let (a, b) = (of("good_box"), of("box_stl"));
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        assert!((x - y).abs() < 1e-6 * x, "{x} vs {y}");
    }
}

fn python() -> PathBuf {
    let p = PathBuf::from(env!("HUGS_DEPS_DIR")).join("venv/bin/python");
    assert!(p.exists(), "{} missing: run scripts/setup.sh", p.display());
    p
}

#[test]
fn dgn2k_fixture_imports_its_poses_and_reports_broken_objects() {
    let dir = tempfile::tempdir().expect("tempdir");
    let root = dir.path().join("DGN_2k");
    let pd = root.join("processed_data");
    // Object A: simplified mesh + two scene files (pose 0: identity, pose 1: on its side).
    let a = cuboid(0.1, 0.06, 0.02);
    write(&pd.join("core-bottle-a/mesh/simplified.obj"), &obj_text(&a));
    write(
        &pd.join("core-bottle-a/info/simplified.json"),
        r#"{"scale": 0.1, "obb": [0.1, 0.06, 0.02], "gravity_center": [0, 0, 0], "mass": 0.1, "density": 1000}"#,
    );
    // Object B: only convex pieces, no scene files.
    write(&pd.join("core-mug-b/urdf/meshes/convex_piece_0.obj"), &obj_text(&cuboid(0.04, 0.04, 0.04)));
    write(
        &pd.join("core-mug-b/info/simplified.json"),
        r#"{"scale": 0.1, "obb": [1, 1, 1], "gravity_center": [0, 0, 0], "mass": 0.1, "density": 1000}"#,
    );
    // Object C: info lacks keys.
    write(&pd.join("core-bad-c/mesh/simplified.obj"), &obj_text(&a));
    write(&pd.join("core-bad-c/info/simplified.json"), r#"{"scale": 0.1}"#);
    let cfg = root.join("scene_cfg/core-bottle-a/tabletop_ur10e");
    std::fs::create_dir_all(&cfg).expect("mkdir");
    let script = format!(
        r#"
import numpy as np
s = 0.5 ** 0.5
for i, pose in enumerate([[0, 0, 0.01, 1, 0, 0, 0], [0, 0, 0.03, s, s, 0, 0]]):
    d = {{"scene": {{"core-bottle-a": {{"type": "rigid_object", "name": "core-bottle-a",
          "pose": np.array(pose, dtype=np.float64), "scale": np.array([0.1]),
          "file_path": "processed_data/core-bottle-a/mesh/simplified.obj"}},
          "table": {{"type": "plane"}}}}, "task": {{}}}}
    np.save("{cfg}/scale010_pose{{:03d}}_0.npy".format(i), d, allow_pickle=True)
"#,
        cfg = cfg.display()
    );
    let out = std::process::Command::new(python()).arg("-c").arg(&script).output().expect("python runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));

    let opts = CatalogOptions::new(dir.path().join("objects"));
    let cat = build_catalog(&ObjectSource::Dgn2k(root.clone()), &opts).expect("catalog");
    let ids: Vec<_> = cat.objects.iter().map(|o| o.id.as_str()).collect();
    assert_eq!(ids, ["core-bottle-a", "core-mug-b"], "{:?}", cat.skipped);
    assert_eq!(cat.skipped.len(), 1);
    assert!(
        cat.skipped[0].reason.contains("simplified.json") && cat.skipped[0].reason.contains("gravity_center")
    );
    let a_rows: Vec<_> = cat.scenes.iter().filter(|s| s.object_id == "core-bottle-a").collect();
    assert_eq!(a_rows.len(), 2 * 12);
    // Pose 1 is a quarter turn about x: the quaternion comes from the file.
    let r = a_rows.iter().find(|s| s.pose_index == 1).expect("pose 1");
    let s = 0.5f64.sqrt();
    assert!((r.quaternion[0] - s).abs() < 1e-12 && (r.quaternion[1] - s).abs() < 1e-12, "{:?}", r.quaternion);
    // Pose 0 rests on the big face, a stable pose with its probability.
    let r0 = a_rows.iter().find(|s| s.pose_index == 0).expect("pose 0");
    assert!(r0.pose_probability > 0.3, "{}", r0.pose_probability);
    // Object B was written out as the union of its pieces.
    let b = cat.scenes.iter().find(|s| s.object_id == "core-mug-b").expect("b");
    assert!(b.mesh_path.ends_with("objects/core-mug-b.obj"), "{}", b.mesh_path);
    // ... with its pieces next to it, where the lift test finds them.
    assert!(dir.path().join("objects/core-mug-b.pieces/convex_piece_0.obj").is_file());
}

#[test]
fn the_pieces_of_concave_built_in_objects_stay_close_to_their_meshes() {
    // Volume over the mesh's and Hausdorff distance over the bounding-box diagonal, per object.
    let mut table = Vec::new();
    for obj in builtin_objects()
        .into_iter()
        .filter(|o| o.id.starts_with("mug") || o.id.starts_with("torus") || o.id == "vase_bulb")
    {
        let prepared =
            PreparedObject::new(&obj.id, format!("{}.obj", obj.id).into(), obj.mesh, 6).expect("prepared");
        let (lo, hi) = prepared.mesh.bounds();
        let diag = (hi - lo).norm();
        let ratio = prepared.volume_ratio.expect("closed mesh");
        let hausdorff = prepared.hausdorff / diag;
        table.push(format!(
            "{}: {:?}, {} pieces, volume x{ratio:.3}, Hausdorff {:.2} % of the diagonal",
            obj.id,
            prepared.source,
            prepared.solid.pieces().len(),
            100.0 * hausdorff
        ));
        assert_eq!(prepared.source, PieceSource::Coacd, "{}", obj.id);
        assert!((0.97..=1.12).contains(&ratio) && hausdorff <= 0.015, "{}", table.join("\n"));
    }
    eprintln!("{}", table.join("\n"));
}
