//! The learned prior trained for real on demonstration sets the tests build: the mode head
//! beats scale rules where shape decides, the pose head recovers a two-cluster wrist
//! distribution, a HUGS-Human tree written by numpy loads with the right modes and poses, and a
//! saved prior loads back (and refuses damaged weights).

use std::collections::BTreeSet;

use hugs_prior::data::{Augment, Dataset, GraspSample, PosedObject, load_hugs_human, pack_pose};
use hugs_prior::learned::{LearnedPrior, QueryParams, TrainConfig, save, train};
use hugs_prior::net::Architecture;
use hugs_prior::{ScaleRules, mode_metrics};
use hugs_schemas::{ContactMode, Real};
use nalgebra::{Matrix3, Rotation3, Vector3};

fn small_arch() -> Architecture {
    Architecture {
        point_widths: vec![32, 64, 128],
        feature: 256,
        mode_hidden: 64,
        mode_embedding: 32,
        denoiser_hidden: 128,
        denoiser_blocks: 2,
    }
}

fn cloud(mesh: &hugs_scene::Mesh, n: usize, seed: u64) -> (Vec<[f32; 3]>, f32) {
    let mut p = hugs_scene::sample_surface(mesh, n, seed);
    hugs_scene::centre(&mut p);
    let (lo, hi) = mesh.bounds();
    (p.iter().map(|v| [v.x as f32, v.y as f32, v.z as f32]).collect(), (0.5 * (hi - lo).norm()) as f32)
}

fn identity_pose() -> [f32; 24] {
    pack_pose((&Matrix3::identity(), &Vector3::new(0.0, 0.0, 0.1)), None)
}

/// Cubes and rods of equal half-diagonals (three sizes): cubes are grasped with Single-Full
/// (80 %) or Single-Three, rods with Both-Full (70 %) or Single-Two — shape, not size, decides.
fn rods_and_cubes() -> Dataset {
    let mut ds = Dataset { source: "test:rods-and-cubes".into(), ..Dataset::default() };
    let mut k = 0u64;
    for hd in [0.05, 0.08, 0.12] {
        for v in 0..5 {
            let jitter = 1.0 + 0.03 * v as Real;
            let a = 2.0 * hd / 3f64.sqrt() * jitter;
            // A rod 8:1:1 with the same half-diagonal: sqrt(64 + 1 + 1) b / 2 = hd.
            let b = 2.0 * hd / 66f64.sqrt() * jitter;
            for (shape, mesh, modes) in [
                (
                    "cube",
                    hugs_scene::cuboid(a, a, a),
                    [(ContactMode::SingleFull, 8), (ContactMode::SingleThree, 2)],
                ),
                (
                    "rod",
                    hugs_scene::cuboid(8.0 * b, b, b),
                    [(ContactMode::BothFull, 7), (ContactMode::SingleTwo, 3)],
                ),
            ] {
                k += 1;
                let (points, half_diagonal) = cloud(&mesh, 512, k);
                let id = format!("{shape}_{:.0}mm_{v}", hd * 1e3);
                ds.objects.push(PosedObject {
                    id: id.clone(),
                    object: id,
                    half_diagonal,
                    points,
                    centroid: [0.0; 3],
                    modes: None,
                });
                for (m, n) in modes {
                    for _ in 0..n {
                        ds.grasps.push(GraspSample {
                            object: ds.objects.len() - 1,
                            mode: m,
                            pose: identity_pose(),
                        });
                    }
                }
            }
        }
    }
    ds.finish()
}

#[test]
fn the_learned_mode_prior_beats_scale_rules_where_shape_decides() {
    let ds = rods_and_cubes();
    assert_eq!(ds.objects.len(), 30);
    // Hold out one cube and one rod of every size.
    let test: BTreeSet<String> = ds.object_names().into_iter().filter(|n| n.ends_with("_2")).collect();
    assert_eq!(test.len(), 6);
    let (train_set, test_set) = (ds.subset(&test, false), ds.subset(&test, true));
    let cfg = TrainConfig {
        arch: small_arch(),
        mode_iterations: 150,
        pose_iterations: 0,
        batch: 32,
        points: 256,
        ..TrainConfig::default()
    };
    let (prior, _) = train(&train_set, &cfg, None, |_| {}).expect("training");
    let demos =
        train_set.grasps.iter().map(|g| (Real::from(train_set.objects[g.object].half_diagonal), g.mode));
    let rules = ScaleRules::fit_binned("train", demos, 15f64.powf(1.0 / 11.0));
    let (mut learned, mut baseline) = ([0.0; 3], [0.0; 3]);
    for (_, o, q) in test_set.labelled() {
        let q = q.map(Real::from);
        let pts: Vec<Vector3<Real>> =
            o.points.iter().map(|p| Vector3::new(p[0], p[1], p[2]).cast()).collect();
        let p = prior.mode_distribution(&pts, 1.0).expect("query");
        let r = rules.bin(Real::from(o.half_diagonal)).expect("bin").distribution();
        let r: [Real; 5] = std::array::from_fn(|i| r[i].1);
        for (acc, m) in [(&mut learned, mode_metrics(&p, &q)), (&mut baseline, mode_metrics(&r, &q))] {
            for i in 0..3 {
                acc[i] += m[i] / 6.0;
            }
        }
    }
    // Scale rules see a 50/50 mixture of cubes and rods in every bin: KL ≈ ln 2.
    assert!(baseline[0] > 0.5, "scale rules {baseline:?}");
    assert!(learned[0] < 0.5 * baseline[0], "learned {learned:?} vs scale rules {baseline:?}");
    assert!(learned[1] > baseline[1] && learned[1] > 0.8, "soft precision {learned:?} vs {baseline:?}");
}

fn rot(axis: Vector3<Real>, angle: Real) -> Matrix3<Real> {
    Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), angle).into_inner()
}

#[test]
fn the_pose_prior_recovers_two_wrist_clusters_in_proportion() {
    let mesh = hugs_scene::cuboid(0.06, 0.06, 0.06);
    let (points, half_diagonal) = cloud(&mesh, 512, 7);
    let mut ds = Dataset { source: "test:two-clusters".into(), ..Dataset::default() };
    ds.objects.push(PosedObject {
        id: "cube".into(),
        object: "cube".into(),
        half_diagonal,
        points,
        centroid: [0.0; 3],
        modes: None,
    });
    // 70 % from the top (palm down), 30 % from the side (+x, palm facing −x), a few mm and
    // degrees of spread.
    let top = (rot(Vector3::x(), std::f64::consts::PI), Vector3::new(0.0, 0.0, 0.09));
    let side = (rot(Vector3::y(), -std::f64::consts::FRAC_PI_2), Vector3::new(0.09, 0.0, 0.0));
    let mut rng = 1u64;
    let mut u = || {
        rng = rng.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((rng >> 33) as Real / (1u64 << 31) as Real) - 0.5
    };
    for i in 0..200 {
        let (r, p) = if i % 10 < 7 { top } else { side };
        let r = rot(Vector3::new(u(), u(), u()), 0.1 * u()) * r;
        let p = p + Vector3::new(u(), u(), u()) * 0.008;
        ds.grasps.push(GraspSample {
            object: 0,
            mode: ContactMode::SingleFull,
            pose: pack_pose((&r, &p), None),
        });
    }
    let ds = ds.finish();
    let cfg = TrainConfig {
        arch: small_arch(),
        mode_iterations: 10,
        pose_iterations: 3000,
        batch: 128,
        points: 256,
        augment: Augment::none(),
        ..TrainConfig::default()
    };
    let (prior, _) = train(&ds, &cfg, None, |_| {}).expect("training");
    let pts: Vec<Vector3<Real>> =
        ds.objects[0].points.iter().map(|p| Vector3::new(p[0], p[1], p[2]).cast()).collect();
    let cands = prior.candidates(&pts, 1.0, ContactMode::SingleFull, 400, 3).expect("sample");
    let (mut n_top, mut n_side, mut off) = (0, 0, 0);
    for w in &cands {
        let p = w.right.1;
        let (dt, ds_) = ((p - top.1).norm(), (p - side.1).norm());
        let near_rot =
            |r: &Matrix3<Real>| w.right.0.angle_to(&nalgebra::UnitQuaternion::from_matrix(r)) < 0.35;
        if dt < 0.03 && near_rot(&top.0) {
            n_top += 1;
        } else if ds_ < 0.03 && near_rot(&side.0) {
            n_side += 1;
        } else {
            off += 1;
        }
    }
    let share = n_top as f64 / (n_top + n_side).max(1) as f64;
    assert!(off < 40, "{off} of 400 candidates belong to neither cluster (top {n_top}, side {n_side})");
    assert!((0.55..=0.85).contains(&share), "top share {share} (top {n_top}, side {n_side}), trained on 0.7");
    // The query keeps K diverse wrists: both approaches survive the selection.
    let ans = prior
        .query(
            &pts,
            1.0,
            &ContactMode::ALL,
            &[ContactMode::SingleFull],
            &QueryParams { candidates: 100, keep: 20, seed: 5 },
        )
        .expect("query");
    let (_, kept) = &ans.wrists[0];
    assert_eq!(kept.len(), 20);
    assert!(kept.iter().any(|w| (w.right.1 - top.1).norm() < 0.03));
    assert!(kept.iter().any(|w| (w.right.1 - side.1).norm() < 0.03));
}

#[test]
fn a_saved_prior_loads_back_and_refuses_damaged_weights() {
    let ds = rods_and_cubes();
    let cfg = TrainConfig {
        arch: small_arch(),
        mode_iterations: 5,
        pose_iterations: 5,
        batch: 8,
        points: 64,
        ..TrainConfig::default()
    };
    let mut clouds = Vec::new();
    let (mut prior, tensors) = train(&ds, &cfg, None, |l| clouds.push((l.head, l.clouds))).expect("training");
    // A pose batch encodes the clouds of `pose_objects` posed objects; a mode batch one per row.
    assert!(ds.objects.len() > 2);
    let narrow = TrainConfig { pose_objects: 2, ..cfg.clone() };
    let mut narrow_clouds = Vec::new();
    train(&ds, &narrow, None, |l| narrow_clouds.push((l.head, l.clouds))).expect("training");
    assert!(clouds.iter().filter(|l| l.0 == "mode").all(|&(_, n)| n == 8), "{clouds:?}");
    let pose: Vec<usize> = narrow_clouds.iter().filter(|l| l.0 == "pose").map(|l| l.1).collect();
    assert!(pose.len() == 5 && pose.iter().all(|&n| n <= 2) && pose.contains(&2), "{pose:?}");
    let zero = TrainConfig { pose_objects: 0, ..cfg.clone() };
    let err = train(&ds, &zero, None, |_| {}).expect_err("no objects per pose batch");
    assert!(err.to_string().contains("pose_objects"), "{err}");
    let narrowest = TrainConfig { arch: Architecture { denoiser_hidden: 0, ..small_arch() }, ..cfg.clone() };
    let err = train(&ds, &narrowest, None, |_| {}).expect_err("a zero-width denoiser");
    assert!(err.to_string().contains("denoiser_hidden: 0"), "{err}");
    let (again, _) = train(&ds, &cfg, None, |_| {}).expect("training");
    let dir = tempfile::tempdir().expect("tmp");
    save(dir.path(), &mut prior, &tensors).expect("save");
    let back = LearnedPrior::load(dir.path()).expect("load");
    assert_eq!(back.sidecar, prior.sidecar);
    let pts: Vec<Vector3<Real>> =
        ds.objects[0].points.iter().map(|p| Vector3::new(p[0], p[1], p[2]).cast()).collect();
    let p0 = prior.mode_distribution(&pts, 1.0).expect("p");
    assert_eq!(p0, back.mode_distribution(&pts, 1.0).expect("p"));
    // Training is deterministic in its seed.
    assert_eq!(p0, again.mode_distribution(&pts, 1.0).expect("p"));
    let q = |p: &LearnedPrior| {
        p.query(
            &pts,
            1.0,
            &ContactMode::ALL,
            &ContactMode::ALL,
            &QueryParams { candidates: 10, keep: 3, seed: 1 },
        )
        .expect("query")
    };
    assert_eq!(q(&prior), q(&back));
    let w = dir.path().join("prior.safetensors");
    let mut bytes = std::fs::read(&w).expect("read");
    let n = bytes.len();
    bytes.truncate(n / 2);
    std::fs::write(&w, &bytes).expect("write");
    let err = LearnedPrior::load(dir.path()).expect_err("truncated weights");
    assert!(err.to_string().contains("prior.safetensors") && err.to_string().contains("sha256"), "{err}");
}

fn python() -> std::path::PathBuf {
    let venv = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.deps/venv/bin/python");
    if venv.exists() { venv } else { "python3".into() }
}

#[test]
fn a_hugs_human_tree_written_by_numpy_loads_with_modes_and_index_mcp_poses() {
    let dir = tempfile::tempdir().expect("tmp");
    let root = dir.path();
    std::fs::create_dir_all(root.join("object")).expect("mkdir");
    std::fs::create_dir_all(root.join("grasp/block")).expect("mkdir");
    hugs_scene::cuboid(0.08, 0.04, 0.02)
        .write_obj(&root.join("object/block.obj"), "test block")
        .expect("obj");
    let script = format!(
        r#"
import numpy as np
g = "{g}"
def hand(contacts, trans, rot, mcp=None):
    d = {{"contacts": np.array(contacts, dtype=bool), "trans": np.array(trans, dtype=np.float32),
         "rot": np.array(rot, dtype=np.float64), "mano_pose": np.zeros(45)}}
    if mcp is not None:
        d["index_mcp_pos"] = np.array(mcp, dtype=np.float64)
    return d
np.save(g + "/000.npy", {{"hand": {{"right": hand([1,1,1,1,1], [0,0,0.1], [0,0,0], [0.01, 0.02, 0.12]), "left": None}}}}, allow_pickle=True)
np.save(g + "/001.npy", {{"hand": {{"right": None, "left": hand([1,1,0,0,0], [0.1,0,0], [0,0,0.5])}}}}, allow_pickle=True)
np.save(g + "/002.npy", {{"hand": {{"right": hand([1,1,1,1,0], [0,0.1,0], [0,0,0], [0, 0.1, 0]),
                                     "left": hand([1,1,1,0,0], [0,-0.1,0], [0,0,0], [0, -0.1, 0])}}}}, allow_pickle=True)
np.save(g + "/003.npy", {{"hand": {{"right": {{"contacts": np.ones(5, dtype=bool), "trans": np.zeros(3)}}}}}}, allow_pickle=True)
"#,
        g = root.join("grasp/block").display()
    );
    let out = std::process::Command::new(python()).arg("-c").arg(&script).output().expect("python runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let (ds, skipped) = load_hugs_human(root, 512).expect("load");
    assert_eq!(skipped.len(), 1, "{skipped:?}");
    assert!(skipped[0].path.ends_with("003.npy") && skipped[0].reason.contains("rot"), "{skipped:?}");
    let modes: Vec<ContactMode> = ds.grasps.iter().map(|g| g.mode).collect();
    assert_eq!(modes, [ContactMode::SingleFull, ContactMode::SingleTwo, ContactMode::BothFull]);
    let ids: Vec<&str> = ds.objects.iter().map(|o| o.id.as_str()).collect();
    assert_eq!(ids, ["block", "block#mirror"]);
    let third = 1.0 / 3.0;
    assert_eq!(ds.objects[0].modes, Some([third, 0.0, third, 0.0, third].map(|v: f64| v as f32)));
    assert_eq!(ds.objects[1].modes, None);
    // The block's centroid is its centre (the cuboid is centred at the origin).
    let p = |g: usize, h: usize| {
        let v = &ds.grasps[g].pose;
        Vector3::new(v[12 * h + 9], v[12 * h + 10], v[12 * h + 11]).cast::<Real>()
    };
    let c = Vector3::from(ds.objects[0].centroid).cast::<Real>();
    assert!(c.norm() < 5e-3, "{c:?}");
    assert!((p(0, 0) - (Vector3::new(0.01, 0.02, 0.12) - c)).norm() < 1e-6, "{:?}", p(0, 0));
    assert_eq!(&ds.grasps[0].pose[12..], &pack_pose((&Matrix3::identity(), &Vector3::zeros()), None)[12..]);
    // Left-only, without index_mcp_pos: MANO's mean-shape offset, mirrored onto the right.
    let r = Rotation3::new(Vector3::new(0.0, 0.0, 0.5)).into_inner();
    let jw = Vector3::new(-0.095_669_94, 0.006_383_43, 0.006_186_31);
    let ji = Vector3::new(-0.007_572_68, 0.001_183_07, 0.026_874_40);
    let left_mcp = Vector3::new(0.1, 0.0, 0.0) + jw + r * (ji - jw);
    let mirrored = Vector3::new(-left_mcp.x, left_mcp.y, left_mcp.z);
    assert_eq!(ds.grasps[1].object, 1);
    let cm = Vector3::new(-c.x, c.y, c.z);
    assert!((p(1, 0) - (mirrored - cm)).norm() < 1e-6, "{:?} vs {mirrored:?}", p(1, 0));
    let m = Matrix3::from_diagonal(&Vector3::new(-1.0, 1.0, 1.0));
    let want = m * r * m;
    let got = Matrix3::from_fn(|i, j| Real::from(ds.grasps[1].pose[3 * i + j]));
    assert!((got - want).norm() < 1e-5);
    // Bimanual: both hands as given.
    assert!((p(2, 0) - (Vector3::new(0.0, 0.1, 0.0) - c)).norm() < 1e-6);
    assert!((p(2, 1) - (Vector3::new(0.0, -0.1, 0.0) - c)).norm() < 1e-6);
}

#[test]
fn a_scene_plan_spends_the_whole_budget_even_with_one_mode() {
    let ds = rods_and_cubes();
    let cfg = TrainConfig {
        arch: small_arch(),
        mode_iterations: 3,
        pose_iterations: 3,
        batch: 8,
        points: 64,
        ..TrainConfig::default()
    };
    let (prior, _) = train(&ds, &cfg, None, |_| {}).expect("training");
    let right = hugs_hand::Hand::shipped("shadow-right").expect("hand");
    let left = hugs_hand::Hand::shipped("shadow-left").expect("hand");
    let pts: Vec<Vector3<Real>> =
        ds.objects[0].points.iter().map(|p| Vector3::new(p[0], p[1], p[2] + 0.05).cast()).collect();
    let params = QueryParams { candidates: 10, keep: 4, seed: 2 };
    for (method, modes) in [
        (hugs_schemas::PriorMethod::Hugs, vec![ContactMode::SingleFull]),
        (hugs_schemas::PriorMethod::Hugs, ContactMode::ALL.to_vec()),
        (hugs_schemas::PriorMethod::HugsSingle, ContactMode::ALL.to_vec()),
        (hugs_schemas::PriorMethod::HugsModes, ContactMode::ALL.to_vec()),
    ] {
        let plan =
            hugs_prior::plan::plan_scene(&prior, method, &pts, &modes, 8, &right, Some(&left), &params)
                .expect("plan");
        assert_eq!(plan.attempts.len(), 8, "{method:?} over {modes:?}");
        assert_eq!(plan.budget.iter().map(|b| b.1).sum::<u32>(), 8);
        if method != hugs_schemas::PriorMethod::HugsSingle && modes.len() > 1 {
            assert!(plan.budget.iter().all(|b| b.1 <= 4), "cap ⌈B/2⌉: {:?}", plan.budget);
        }
        if method == hugs_schemas::PriorMethod::HugsModes {
            // The budget of `hugs`, no wrists: the optimizer initializes them.
            let full = hugs_prior::plan::plan_scene(
                &prior,
                hugs_schemas::PriorMethod::Hugs,
                &pts,
                &modes,
                8,
                &right,
                Some(&left),
                &params,
            )
            .expect("plan");
            assert_eq!(plan.budget, full.budget);
            assert_eq!(plan.modes, full.modes);
            assert!(plan.wrists.is_empty() && plan.attempts.iter().all(|a| a.bases.is_empty()));
            let modes_of =
                |p: &hugs_prior::plan::ScenePlan| p.attempts.iter().map(|a| a.mode).collect::<Vec<_>>();
            assert_eq!(modes_of(&plan), modes_of(&full), "the same attempts, mode by mode");
            continue;
        }
        for a in &plan.attempts {
            assert_eq!(a.bases.len(), if a.mode.is_bimanual() { 2 } else { 1 });
        }
    }
}
