//! Whole attempts on built-in objects: determinism, and the share of attempts that end within
//! the thresholds per mode and scale (printed; the assertion is that most do).

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use hugs_hand::{Hand, Hands, pose_from_xyzq};
use hugs_optim::{Attempt, AttemptKey, Energy, OptimConfig, SceneGeometry, optimize_attempt};
use hugs_schemas::ContactMode;
use rayon::prelude::*;

/// The built-in scene of `object` (pose 0) at `scale`, built once per test binary: the modes'
/// scales overlap, and a scene's SDF grid is most of what these tests cost.
fn scene(object: &str, scale: f64) -> Arc<SceneGeometry> {
    static SCENES: Mutex<BTreeMap<(String, u64), Arc<SceneGeometry>>> = Mutex::new(BTreeMap::new());
    let key = (object.to_string(), scale.to_bits());
    if let Some(geo) = SCENES.lock().expect("scene cache").get(&key) {
        return Arc::clone(geo);
    }
    let geo = Arc::new(
        SceneGeometry::builtin(object, 0, scale, &OptimConfig::default().grid).expect("built-in scene"),
    );
    Arc::clone(SCENES.lock().expect("scene cache").entry(key).or_insert(geo))
}

fn run(hands: Hands<'_>, mode: ContactMode, geo: &SceneGeometry, attempt: u32) -> Attempt {
    run_with(&OptimConfig::default(), hands, mode, geo, attempt)
}

fn run_with(
    cfg: &OptimConfig,
    hands: Hands<'_>,
    mode: ContactMode,
    geo: &SceneGeometry,
    attempt: u32,
) -> Attempt {
    let mut energy = Energy::new(cfg);
    let key = AttemptKey { run_seed: 42, scene_id: geo.scene_id.clone(), attempt };
    optimize_attempt(hands, mode, geo, cfg, &key, &mut energy).expect("attempt")
}

#[test]
fn the_same_attempt_is_bit_identical_twice() {
    let geo = scene("mug_r35_h80mm", 0.08);
    let right = Hand::shipped("shadow-right").expect("hand");
    let left = Hand::shipped("shadow-left").expect("hand");
    for (hands, mode) in [
        (Hands::Single(&right), ContactMode::SingleThree),
        (Hands::Both(&right, &left), ContactMode::BothFull),
    ] {
        let mut a = run(hands, mode, &geo, 3).row;
        let mut b = run(hands, mode, &geo, 3).row;
        // Wall and CPU time are the only fields allowed to differ.
        for r in [&mut a, &mut b] {
            r.optimize_time_s = 0.0;
            r.optimize_cpu_s = 0.0;
        }
        let ja = exact_text(&a);
        let jb = exact_text(&b);
        assert_eq!(ja, jb, "{mode}: two runs of one attempt differ");
        let c = run(hands, mode, &geo, 4).row;
        assert_ne!(a.right, c.right, "{mode}: another attempt index gives another grasp");
    }
}

/// The row as text; `Debug` prints every float in its shortest round-trip form, so equal text
/// means equal bits.
fn exact_text(r: &hugs_schemas::GraspRow) -> String {
    format!("{r:?}")
}

/// The scales each mode is meant for (HUGS: pinches for small objects, bimanual for large).
fn scales(mode: ContactMode) -> [f64; 3] {
    match mode {
        ContactMode::SingleTwo => [0.02, 0.03, 0.05],
        ContactMode::SingleThree => [0.03, 0.05, 0.08],
        ContactMode::SingleFull => [0.06, 0.08, 0.10],
        ContactMode::BothThree | ContactMode::BothFull => [0.15, 0.20, 0.30],
    }
}

/// Optimizes 2 attempts × 8 built-in objects at each of a mode's 3 scales, for Shadow (all
/// modes) and LEAP (single-hand modes; the scales times LEAP's scale ratio 1.4, as the prior
/// sees objects in the human hand's units: a 3 cm object is a 2 cm one for LEAP), prints the
/// share whose optimized grasp (before the settle) meets the thresholds (Φ ≤ 0.5, penetration
/// ≤ 1 mm, contact distance ≤ 2 mm) per
/// mode and scale, and asserts that at least half the attempts of every single-hand mode do (a
/// third of Both-Full).
/// Deterministic: the same code gives the same table.
#[test]
fn most_attempts_converge_per_mode() {
    let objects = [
        "box_90x60x30mm",
        "sphere_r30mm",
        "cylinder_r30_h100mm",
        "mug_r35_h80mm",
        "box_120x40x40mm",
        "ellipsoid_60x40x30mm",
        "capsule_r20_l80mm",
        "cone_r40_h100mm",
    ];
    let sr = Hand::shipped("shadow-right").expect("hand");
    let sl = Hand::shipped("shadow-left").expect("hand");
    let lr = Hand::shipped("leap-right").expect("hand");
    // The optimizer's own grasp: the settle that follows moves fingers off the thresholds'
    // sphere and pad measures onto the collision geoms (`settled_grasps_rest_on_the_surface`).
    let optimized = OptimConfig { settle_depth: -1.0, ..OptimConfig::default() };
    let mut report = String::new();
    let mut failing = Vec::new();
    for (family, right, left) in [("shadow", &sr, &sl), ("leap", &lr, &lr)] {
        for mode in
            [ContactMode::SingleTwo, ContactMode::SingleThree, ContactMode::SingleFull, ContactMode::BothFull]
        {
            if mode.is_bimanual() && family == "leap" {
                continue;
            }
            let (mut mode_ok, mut mode_n) = (0, 0);
            for scale in scales(mode).map(|s| s * right.scale_ratio()) {
                let hands = if mode.is_bimanual() { Hands::Both(right, left) } else { Hands::Single(right) };
                let outcomes: Vec<bool> = objects
                    .par_iter()
                    .flat_map(|object| {
                        let geo = scene(object, scale);
                        (0..2)
                            .map(|attempt| {
                                let a = run_with(&optimized, hands, mode, &geo, attempt);
                                assert!(a.row.energy_total.is_finite(), "{family} {mode}: non-finite energy");
                                a.converged
                            })
                            .collect::<Vec<_>>()
                    })
                    .collect();
                let (ok, n) = (outcomes.iter().filter(|&&c| c).count(), outcomes.len());
                mode_ok += ok;
                mode_n += n;
                report.push_str(&format!("{family} {mode} s={scale:.3}: {ok}/{n} converged\n"));
            }
            report.push_str(&format!("{family} {mode}: {mode_ok}/{mode_n}\n"));
            // At least half; Shadow Both-Full at least a third (17 of 48: with the pads on the
            // distal meshes, ten fingertips must meet a large object's surface). At the Shadow's
            // scales (not multiplied by 1.4) LEAP converges in 25 / 23 / 25 of 48 since its config
            // keeps 2 mm between links (`self_clearance`; 24 / 30 / 24 without): its fingertips
            // crowd each other around small objects.
            let bar = if mode.is_bimanual() { mode_n / 3 } else { mode_n / 2 };
            if mode_ok < bar {
                failing.push(format!("{family} {mode}"));
            }
        }
    }
    println!("{report}");
    assert!(failing.is_empty(), "fewer than half converged for {failing:?}:\n{report}");
}

/// Mean exact distance of the mode's fingertip pads from the surface at a wrist pose and joints.
fn pad_distance(hand: &Hand, mode: ContactMode, geo: &SceneGeometry, wrist: &[f64; 7], q: &[f64]) -> f64 {
    let base = pose_from_xyzq(wrist);
    let model = hand.model();
    let mut st = model.new_state();
    model.forward(&base, q, &mut st);
    let tips = hand.mode_contacts(mode);
    tips.iter()
        .map(|&k| {
            let tip = &hand.fingertips()[k];
            geo.exact_distance(&(st.link_pose(tip.link) * tip.point).coords)
        })
        .sum::<f64>()
        / tips.len() as f64
}

#[test]
fn pregrasp_is_about_a_centimetre_out_and_squeeze_closes_further() {
    let hand = Hand::shipped("shadow-right").expect("hand");
    let mode = ContactMode::SingleThree;
    let mut checked = 0;
    for (object, scale) in [("box_90x60x30mm", 0.05), ("cylinder_r30_h100mm", 0.05), ("sphere_r30mm", 0.03)] {
        let geo = scene(object, scale);
        for attempt in 0..3 {
            let a = run(Hands::Single(&hand), mode, &geo, attempt);
            if !a.converged {
                continue;
            }
            let p = a.row.right.as_ref().expect("right hand");
            let pre = pad_distance(&hand, mode, &geo, &p.pregrasp_wrist, &p.pregrasp_qpos);
            let grasp = pad_distance(&hand, mode, &geo, &p.grasp_wrist, &p.grasp_qpos);
            let squeeze = pad_distance(&hand, mode, &geo, &p.squeeze_wrist, &p.squeeze_qpos);
            assert!((0.004..0.02).contains(&pre), "{object} #{attempt}: pregrasp pads {pre} m out");
            assert!(grasp.abs() < 0.002, "{object} #{attempt}: grasp pads {grasp} m");
            assert!(squeeze < grasp, "{object} #{attempt}: squeeze {squeeze} not inside grasp {grasp}");
            checked += 1;
        }
    }
    assert!(checked >= 4, "only {checked} converged attempts to check");
}

#[test]
fn given_initial_wrists_are_where_the_attempt_starts() {
    // Two grasps of the heuristic initialization on different sides of the object; started from
    // their wrists (as the learned prior gives them), new attempts end near those wrists.
    let geo = scene("box_90x60x30mm", 0.08);
    let right = Hand::shipped("shadow-right").expect("hand");
    let mode = ContactMode::SingleFull;
    let ends: Vec<[f64; 7]> = (0..8)
        .map(|k| run(Hands::Single(&right), mode, &geo, k).row.right.expect("right").grasp_wrist)
        .collect();
    let far = |a: &[f64; 7], b: &[f64; 7]| {
        ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
    };
    let (i, j) = (0..8)
        .flat_map(|i| (0..8).map(move |j| (i, j)))
        .max_by(|a, b| far(&ends[a.0], &ends[a.1]).total_cmp(&far(&ends[b.0], &ends[b.1])))
        .expect("pairs");
    assert!(far(&ends[i], &ends[j]) > 0.05, "the heuristic put every grasp in one place");
    let cfg = OptimConfig::default();
    let from = |given: &[nalgebra::Isometry3<f64>]| {
        let mut energy = Energy::new(&cfg);
        let key = AttemptKey { run_seed: 7, scene_id: geo.scene_id.clone(), attempt: 100 };
        hugs_optim::optimize_attempt_from(
            Hands::Single(&right),
            mode,
            &geo,
            &cfg,
            &key,
            &mut energy,
            Some(given),
        )
    };
    // Each ends nearer its own start than the other start, and within 10 cm of it (the fingers
    // start open at the given wrist and must close again, which moves the wrist some).
    for (start, other) in [(ends[i], ends[j]), (ends[j], ends[i])] {
        let end = from(&[pose_from_xyzq(&start)]).expect("attempt").row.right.expect("right").grasp_wrist;
        let (own, away) = (far(&end, &start), far(&end, &other));
        assert!(
            own < away && own < 0.10,
            "started at {start:?}, ended {own:.3} m from it and {away:.3} m from the other start"
        );
    }
    // One pose for a one-hand mode, not two.
    assert!(from(&[pose_from_xyzq(&ends[i]), pose_from_xyzq(&ends[j])]).is_err());
}

#[test]
fn back_off_moves_a_penetrating_open_hand_straight_back_until_it_is_clear() {
    // Converged grasps' wrists with the hand opened reach into the object (the fingers closed
    // around it); backing off moves each straight back, in whole steps, until it is clear.
    use hugs_optim::init::{BACKOFF_STEP, back_off, open_hand_penetration};
    let geo = scene("box_90x60x30mm", 0.08);
    let right = Hand::shipped("shadow-right").expect("hand");
    let open = right.preshape_qpos();
    let back = -right.palm_outward_in_base();
    let mut penetrating = 0;
    for k in 0..8 {
        let row = run(Hands::Single(&right), ContactMode::SingleFull, &geo, k).row;
        let given = pose_from_xyzq(&row.right.expect("right").grasp_wrist);
        if open_hand_penetration(&right, &given, open, &geo) == 0.0 {
            // Already clear: kept as given.
            assert_eq!(back_off(&right, &given, open, &geo, 0.10), given);
            continue;
        }
        penetrating += 1;
        let moved = back_off(&right, &given, open, &geo, 0.10);
        assert_eq!(open_hand_penetration(&right, &moved, open, &geo), 0.0, "#{k} still penetrates");
        assert_eq!(moved.rotation, given.rotation, "#{k} rotated");
        let shift = moved.translation.vector - given.translation.vector;
        let steps = shift.norm() / BACKOFF_STEP;
        assert!(steps >= 0.5 && (steps - steps.round()).abs() < 1e-9, "#{k}: moved {steps} steps");
        assert!(shift.norm() <= 0.10 + 1e-12, "#{k}: moved {} m", shift.norm());
        let along = given.rotation * back;
        assert!((shift.normalize() - along).norm() < 1e-9, "#{k}: not straight back");
        // One step fewer still penetrates: the first clear pose is the one returned.
        let fewer = nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::from(moved.translation.vector - along * BACKOFF_STEP),
            given.rotation,
        );
        assert!(open_hand_penetration(&right, &fewer, open, &geo) > 0.0, "#{k}: not the first clear step");
        // No room to move: the given pose.
        assert_eq!(back_off(&right, &given, open, &geo, 0.0), given);
    }
    assert!(penetrating >= 2, "only {penetrating} of 8 converged wrists penetrate with the hand open");
}

/// The mode's fingers of a settled grasp rest on the object's convex pieces as MuJoCo's convex
/// geoms see them (GJK/EPA, `hugs_optim::hand_overlap`): the settle keeps the wrist and the
/// pregrasp, opens fingers pressed in and closes fingers short of the surface, and brings most
/// grasps the optimizer left pressed in or floating to between touching and the target depth.
#[test]
fn settled_grasps_rest_on_the_surface() {
    let hand = Hand::shipped("shadow-right").expect("hand");
    let settled = OptimConfig::default();
    let unsettled = OptimConfig { settle_depth: -1.0, ..OptimConfig::default() };
    let target = settled.settle_depth;
    let (mut off, mut fixed) = (0, 0);
    let mut report = String::new();
    for (object, scale) in [("box_90x60x30mm", 0.05), ("cylinder_r30_h100mm", 0.08), ("sphere_r30mm", 0.04)] {
        let geo = scene(object, scale);
        for mode in [ContactMode::SingleThree, ContactMode::SingleFull] {
            for attempt in 0..3 {
                let key = AttemptKey { run_seed: 42, scene_id: geo.scene_id.clone(), attempt };
                let go = |cfg: &OptimConfig| {
                    let mut energy = Energy::new(cfg);
                    optimize_attempt(Hands::Single(&hand), mode, &geo, cfg, &key, &mut energy)
                        .expect("attempt")
                };
                let (a, b) = (go(&unsettled), go(&settled));
                let (pa, pb) = (a.row.right.expect("right"), b.row.right.expect("right"));
                assert_eq!(pa.grasp_wrist, pb.grasp_wrist, "the settle keeps the wrist");
                assert_eq!(pa.pregrasp_qpos, pb.pregrasp_qpos, "and the pregrasp");
                let base = pose_from_xyzq(&pa.grasp_wrist);
                let before = hugs_optim::hand_overlap(&hand, &base, &pa.grasp_qpos, &geo);
                let after = hugs_optim::hand_overlap(&hand, &base, &pb.grasp_qpos, &geo);
                report +=
                    &format!("{object} {mode} #{attempt}: {:.2} mm -> {:.2} mm\n", before * 1e3, after * 1e3);
                assert!(after <= before.max(target) + 1e-9, "the settle pressed a grasp in:\n{report}");
                let on_surface = |o: f64| (-1e-4..=target + 1e-4).contains(&o);
                if !on_surface(before) {
                    off += 1;
                    fixed += usize::from(on_surface(after));
                }
            }
        }
    }
    println!("{report}");
    assert!(off >= 3, "too few grasps off the surface to judge the settle:\n{report}");
    assert!(fixed * 4 >= off * 3, "{fixed} of {off} grasps off the surface settled:\n{report}");
}
