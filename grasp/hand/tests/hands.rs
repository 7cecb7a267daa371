//! The shipped configs agree with their models; the bimanual composite equals two single hands;
//! sphere proxies see hand–hand and self penetration; feasibility projection honours couplings.

mod common;

use hugs_hand::{Bimanual, ContactFrames, ContactMode, Hand, shipped_hand_names};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// (hand, index MCP joint)
const HANDS: [(&str, &str); 4] = [
    ("shadow-right", "rh_FFJ3"),
    ("shadow-left", "lh_FFJ3"),
    ("leap-right", "if_mcp"),
    ("leap-left", "if_mcp"),
];

#[test]
fn shipped_configs_agree_with_their_models() {
    for (name, mcp) in HANDS {
        let hand = Hand::shipped(name).expect("hand");
        let model = hand.model();
        let mut st = model.new_state();
        model.forward(&Isometry3::identity(), hand.open_qpos(), &mut st);
        // t: the index MCP joint anchor at the open hand.
        let j = model.joint_index(mcp).expect("mcp joint");
        let (anchor, _) = model.joint_axis_world(&st, j);
        let t = hand.index_mcp().translation.vector;
        assert!((anchor.coords - t).norm() < 1e-4, "{name}: t {t:?} vs anchor {anchor:?}");
        // r: the palm orientation.
        let (palm, outward) = hand.palm();
        let r = hand.index_mcp().rotation;
        assert!(common::angle_between(&r, &st.link_pose(palm).rotation) < 1e-4, "{name}: r");
        // Palm outward agrees with the fingers' inward normals at the open hand.
        let out_w = st.link_pose(palm).rotation * outward.into_inner();
        let mut frames = ContactFrames::new(hand.fingertips().len(), model.dof());
        model.contact_frames(&st, hand.fingertips(), &mut frames);
        for (c, n) in hand.fingertips().iter().zip(&frames.normals) {
            if c.name != "thumb" {
                assert!(n.dot(&out_w) > 0.9, "{name} {}: normal {n:?} vs palm {out_w:?}", c.name);
            }
        }
        // Modes of docs/design.md §4.
        let names = |m| -> Vec<&str> {
            hand.mode_contacts(m).iter().map(|&k| hand.fingertips()[k].name.as_str()).collect()
        };
        assert_eq!(names(ContactMode::SingleTwo), ["thumb", "index"]);
        assert_eq!(names(ContactMode::SingleThree), ["thumb", "index", "middle"]);
        assert_eq!(names(ContactMode::SingleFull).len(), hand.fingertips().len());
        // The open hand is collision free under the proxies (pairs touching there are skipped).
        model.update_spheres(&mut st);
        let sc = model.self_collision(&mut st);
        assert_eq!(sc.penetration, 0.0, "{name}");
        assert!(!model.self_pairs().is_empty());
        let expected_scale = if name.starts_with("shadow") { 1.0 } else { 1.4 };
        assert_eq!(hand.scale_ratio(), expected_scale);
    }
}

#[test]
fn closing_the_fist_makes_self_contact_or_penetration() {
    // Shadow: the thumb folded across the palm while the index curls: the collision geoms'
    // surface points must see thumb–finger or finger–palm penetration, and the proxies (inscribed
    // in the geoms) come within a millimetre.
    let hand = Hand::shipped("shadow-right").expect("hand");
    let model = hand.model();
    let mut q = hand.open_qpos().to_vec();
    // Each listed joint at its upper limit (full flexion).
    for jn in ["rh_FFJ3", "rh_FFJ2", "rh_FFJ1", "rh_THJ5", "rh_THJ4", "rh_THJ2", "rh_THJ1"] {
        let j = model.joint_index(jn).expect("joint");
        q[j] = model.joints()[j].limits.expect("limited").1;
    }
    let mut st = model.new_state();
    model.forward(&Isometry3::identity(), &q, &mut st);
    model.update_spheres(&mut st);
    model.update_surface(&mut st);
    let sc = model.self_collision(&mut st);
    assert!(sc.min_distance < 0.001, "{sc:?}");
    let mut contacts = Vec::new();
    let depth = model.surface_self_contacts(&st, 0.0, &mut contacts);
    assert!(depth > 0.0 && !contacts.is_empty(), "no surface point of one link inside another: {depth}");
}

#[test]
fn bimanual_equals_two_single_hands() {
    let right = Hand::shipped("leap-right").expect("right");
    let left = Hand::shipped("leap-left").expect("left");
    let bi = Bimanual::new(right.clone(), left.clone()).expect("composite");
    let model = bi.model();
    assert_eq!(model.dof(), 6 + 16 + 6 + 16);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let qr = common::random_q(right.model(), &mut rng);
    let ql = common::random_q(left.model(), &mut rng);
    let br = [0.1, -0.2, 0.3, 0.4, -0.5, 0.6];
    let bl = [-0.3, 0.25, 0.1, -1.0, 0.2, 2.0];
    let q = bi.joint_vector(br, &qr, bl, &ql);
    let mut st = model.new_state();
    model.forward(&Isometry3::identity(), &q, &mut st);
    // Base joints: slide x, y, z then hinge x, y, z about the moving axes.
    let base = |b: [f64; 6]| {
        Isometry3::from_parts(Translation3::new(b[0], b[1], b[2]), UnitQuaternion::identity())
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), b[3])
            * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), b[4])
            * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), b[5])
    };
    for (hand, qh, b, prefix) in [(&right, &qr, br, "right/"), (&left, &ql, bl, "left/")] {
        let mut sh = hand.model().new_state();
        hand.model().forward(&base(b), qh, &mut sh);
        for (i, l) in hand.model().links().iter().enumerate() {
            let k = model.link_index(&format!("{prefix}{}", l.name)).expect("composite link");
            let (a, c) = (st.link_pose(k), sh.link_pose(i));
            assert!((a.translation.vector - c.translation.vector).norm() < 1e-12);
            assert!(common::angle_between(&a.rotation, &c.rotation) < 1e-12);
        }
    }
    // Mode 5 uses all fingertips of both hands, mode 1 only the right hand's thumb and index.
    assert_eq!(bi.mode_contacts(ContactMode::BothFull).len(), 8);
    let m1: Vec<&str> =
        bi.mode_contacts(ContactMode::SingleTwo).iter().map(|&k| bi.contacts()[k].name.as_str()).collect();
    assert_eq!(m1, ["right/thumb", "right/index"]);
}

#[test]
fn hand_hand_penetration_is_seen() {
    let right = Hand::shipped("shadow-right").expect("right");
    let left = Hand::shipped("shadow-left").expect("left");
    let bi = Bimanual::new(right.clone(), left.clone()).expect("composite");
    let model = bi.model();
    let mut st = model.new_state();
    // Far apart: only each hand's own pairs, collision free at the open hand.
    let q = bi.joint_vector([0.0; 6], right.open_qpos(), [0.0, 1.0, 0.0, 0.0, 0.0, 0.0], left.open_qpos());
    model.forward(&Isometry3::identity(), &q, &mut st);
    model.update_spheres(&mut st);
    let apart = model.self_collision(&mut st);
    assert_eq!(apart.penetration, 0.0, "{apart:?}");
    // Both bases at the origin: the hands overlap.
    let q = bi.joint_vector([0.0; 6], right.open_qpos(), [0.0; 6], left.open_qpos());
    model.forward(&Isometry3::identity(), &q, &mut st);
    model.update_spheres(&mut st);
    let overlap = model.self_collision(&mut st);
    assert!(overlap.penetration > 0.01 && overlap.min_distance < -0.005, "{overlap:?}");
}

#[test]
fn base_from_index_mcp_puts_the_mcp_at_the_wrist_pose() {
    for (name, mcp) in HANDS {
        let hand = Hand::shipped(name).expect("hand");
        let wrist = Isometry3::from_parts(
            Translation3::new(0.2, 0.1, 0.3),
            UnitQuaternion::from_euler_angles(0.2, 0.5, -1.0),
        );
        let base = hand.base_from_index_mcp(&wrist);
        let mut st = hand.model().new_state();
        hand.model().forward(&base, hand.open_qpos(), &mut st);
        let (anchor, _) = hand.model().joint_axis_world(&st, hand.model().joint_index(mcp).expect("mcp"));
        assert!((anchor - Point3::from(wrist.translation.vector)).norm() < 1e-4, "{name}");
        let (palm, _) = hand.palm();
        assert!(common::angle_between(&st.link_pose(palm).rotation, &wrist.rotation) < 1e-4);
    }
}

#[test]
fn project_feasible_respects_limits_locks_and_couplings() {
    let hand = Hand::shipped("shadow-right").expect("hand");
    let model = hand.model();
    assert_eq!(model.couplings().len(), 4);
    let mut q = vec![3.0; model.dof()];
    hand.project_feasible(&mut q);
    for (j, joint) in model.joints().iter().enumerate() {
        if let Some((lo, hi)) = joint.limits {
            assert!(q[j] >= lo && q[j] <= hi, "{}", joint.name);
        }
    }
    for &j in hand.locked_joints() {
        assert_eq!(q[j], hand.open_qpos()[j]);
    }
    for c in model.couplings() {
        let s: f64 = c.joints.iter().map(|&(j, k)| k * q[j]).sum();
        let (lo, hi) = c.range.expect("range");
        assert!(s >= lo - 1e-12 && s <= hi + 1e-12, "{}: {s}", c.name);
    }
}

#[test]
fn culled_self_collision_equals_brute_force() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    for name in ["shadow-right", "leap-left"] {
        let hand = Hand::shipped(name).expect("hand");
        let model = hand.model();
        let mut st = model.new_state();
        let mut hits = 0;
        for _ in 0..300 {
            let q = common::random_q(model, &mut rng);
            model.forward(&Isometry3::identity(), &q, &mut st);
            model.update_spheres(&mut st);
            let fast = model.self_collision(&mut st);
            let (mut min, mut pen) = (f64::INFINITY, 0.0);
            let c = st.sphere_centers();
            for &(a, b) in model.self_pairs() {
                let (a, b) = (a as usize, b as usize);
                let d = (c[a] - c[b]).norm() - model.spheres()[a].radius - model.spheres()[b].radius;
                min = f64::min(min, d);
                if d < 0.0 {
                    pen -= d;
                }
            }
            assert!((fast.min_distance - min).abs() < 1e-15, "{name}: {fast:?} vs {min}");
            assert!((fast.penetration - pen).abs() < 1e-12, "{name}: {fast:?} vs {pen}");
            hits += usize::from(pen > 0.0);
        }
        assert!(hits > 0, "{name}: random configurations never self-collide?");
    }
}

#[test]
fn fingertip_pads_are_outermost_along_their_normals() {
    // The optimizer drives each pad onto the object surface; a proxy sphere of the same link
    // reaching beyond the pad along the inward normal would then read as penetration.
    for name in shipped_hand_names() {
        let hand = Hand::shipped(name).expect("shipped hand");
        for tip in hand.fingertips() {
            let reach = hand
                .model()
                .spheres()
                .iter()
                .filter(|s| s.link == tip.link)
                .map(|s| (s.center - tip.point).dot(&tip.normal) + s.radius)
                .fold(f64::NEG_INFINITY, f64::max);
            assert!(reach <= 0.0015, "{name} {}: a proxy sphere reaches {reach} m beyond the pad", tip.name);
        }
    }
}

/// The surface points lie on their link's collision geometry, and the open hand has no surface
/// self contact on the checked pairs.
#[test]
fn surface_points_lie_on_the_collision_geometry() {
    for (name, _) in HANDS {
        let hand = Hand::shipped(name).expect("hand");
        let model = hand.model();
        assert!(model.surface_points().len() > 16 * 10, "{name}");
        let mut st = model.new_state();
        let base = Isometry3::from_parts(
            Translation3::new(0.1, -0.2, 0.3),
            UnitQuaternion::from_euler_angles(0.4, -0.3, 1.1),
        );
        model.forward(&base, &model.random_qpos(7), &mut st);
        model.update_surface(&mut st);
        for (k, p) in model.surface_points().iter().enumerate() {
            let (d, n) = model.surface_distance(&st, p.link, &st.surface_points()[k]).expect("geometry");
            // On the union of the link's solids: 0, or up to 0.1 mm inside a neighbouring solid
            // of the same link (points deeper than that are dropped when sampling).
            assert!(d.abs() <= 1e-4, "{name}: point {k} of {} at {d}", model.links()[p.link].name);
            assert!((n.norm() - 1.0).abs() < 1e-9);
        }
        model.forward(&Isometry3::identity(), hand.open_qpos(), &mut st);
        model.update_surface(&mut st);
        let mut contacts = Vec::new();
        let depth = model.surface_self_contacts(&st, 0.0, &mut contacts);
        assert!(contacts.is_empty(), "{name}: open hand {contacts:?}");
        assert_eq!(depth, 0.0);
        assert!(!model.surface_pairs().is_empty());
    }
}

/// Over random finger configurations, the surface-point self collision agrees with MuJoCo's own
/// collision detection on the same description file: link pairs MuJoCo finds overlapping by more
/// than 1 mm (the lift test's self-collision limit) are seen overlapping, and pairs seen
/// overlapping by more than 1 mm are MuJoCo contacts, and no pair left out of the check (touching
/// in the open hand, excluded by the config) overlaps by more than 1 mm in MuJoCo. The sphere proxies, inscribed in the links, see far fewer of MuJoCo's overlaps.
#[test]
fn surface_self_collision_agrees_with_mujoco() {
    for name in ["shadow-right", "leap-right"] {
        let hand = Hand::shipped(name).expect("hand");
        let model = hand.model();
        let mj = hugs_hand::MujocoKinematics::load(hand.description()).expect("mujoco");
        let link = |n: &str| model.link_index(n).expect("link");
        let pairs: std::collections::HashSet<(usize, usize)> =
            model.surface_pairs().iter().map(|&(a, b)| (a as usize, b as usize)).collect();
        let mut st = model.new_state();
        let mut contacts = Vec::new();
        let (mut mj_deep, mut seen, mut ours_deep, mut confirmed) = (0, 0, 0, 0);
        // MuJoCo overlaps on pairs left out (touching in the open hand, or the config's
        // `exclude_contacts`, which the lift test also drops).
        let mut unchecked = 0;
        for seed in 0..300u64 {
            // Random fingers, the locked joints at their open values.
            let mut q = model.random_qpos(seed);
            for &j in hand.locked_joints() {
                q[j] = hand.open_qpos()[j];
            }
            hand.project_feasible(&mut q);
            model.forward(&Isometry3::identity(), &q, &mut st);
            model.update_surface(&mut st);
            model.surface_self_contacts(&st, 0.0, &mut contacts);
            let mut ours: std::collections::HashMap<(usize, usize), f64> = Default::default();
            for c in &contacts {
                let key = (c.link.min(c.other), c.link.max(c.other));
                let e = ours.entry(key).or_default();
                *e = e.max(-c.distance);
            }
            let mut theirs: std::collections::HashMap<(usize, usize), f64> = Default::default();
            for (a, b, depth) in mj.self_contacts(&q).expect("contacts") {
                let (a, b) = (link(&a), link(&b));
                let key = (a.min(b), a.max(b));
                if pairs.contains(&key) {
                    let e = theirs.entry(key).or_default();
                    *e = e.max(depth);
                } else if depth > 0.001 {
                    unchecked += 1;
                    if std::env::var("HUGS_TEST_VERBOSE").is_ok() {
                        println!(
                            "  not a surface pair: {}-{} {:.1} mm",
                            model.links()[key.0].name,
                            model.links()[key.1].name,
                            depth * 1e3
                        );
                    }
                }
            }
            for (key, depth) in &theirs {
                if *depth > 0.001 {
                    mj_deep += 1;
                    if ours.get(key).is_some_and(|d| *d > 0.0) {
                        seen += 1;
                    }
                }
            }
            for (key, depth) in &ours {
                if *depth > 0.001 {
                    ours_deep += 1;
                    if theirs.contains_key(key) {
                        confirmed += 1;
                    } else if std::env::var("HUGS_TEST_VERBOSE").is_ok() {
                        println!(
                            "  unconfirmed {}-{} {:.1} mm",
                            model.links()[key.0].name,
                            model.links()[key.1].name,
                            depth * 1e3
                        );
                    }
                }
            }
        }
        println!(
            "{name}: MuJoCo overlaps > 1 mm seen {seen}/{mj_deep}; ours > 1 mm confirmed {confirmed}/{ours_deep}; on pairs not checked {unchecked}"
        );
        assert!(mj_deep >= 20, "{name}: the random configurations must collide ({mj_deep})");
        assert!(seen as f64 >= 0.95 * mj_deep as f64, "{name}: seen {seen} of {mj_deep}");
        assert!(confirmed as f64 >= 0.95 * ours_deep as f64, "{name}: confirmed {confirmed} of {ours_deep}");
        assert_eq!(unchecked, 0, "{name}: MuJoCo overlaps on link pairs the surface check leaves out");
    }
}

/// A random walk of joint vectors (small steps, now and then a jump), within limits.
fn walk(hand: &Hand, seed: u64, steps: usize) -> Vec<Vec<f64>> {
    use rand::Rng;
    let model = hand.model();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut q = model.random_qpos(seed);
    let mut out = Vec::with_capacity(steps);
    for i in 0..steps {
        if i % 40 == 39 {
            q = model.random_qpos(seed * 1000 + i as u64);
        } else {
            for v in q.iter_mut() {
                *v += rng.random_range(-0.03..0.03);
            }
        }
        hand.project_feasible(&mut q);
        out.push(q.clone());
    }
    out
}

/// The culled surface contact queries find what a point-by-point scan finds: over a random walk
/// of Shadow and LEAP states at a 2 mm margin, every surface point of a checked pair within 1 mm
/// of the other link (by the link's exact signed distance) is a contact at that distance, and
/// every contact is within the margin; for one hand and for a hand against another.
#[test]
fn surface_contact_culls_are_exact() {
    let margin = 0.002;
    for (right, left, y) in [("shadow-right", "shadow-left", -0.12), ("leap-right", "leap-left", 0.08)] {
        let (hand, other) = (Hand::shipped(right).expect("hand"), Hand::shipped(left).expect("hand"));
        let (model, other_model) = (hand.model(), other.model());
        let (mut st, mut other_st) = (model.new_state(), other_model.new_state());
        let mut contacts = Vec::new();
        let (mut found, mut between) = (0, 0);
        // The left hand turned to the right one, close enough to touch it, both walking.
        let other_base = Isometry3::from_parts(
            Translation3::new(0.0, y, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::PI),
        );
        // Every point of `from` (of `model` at `st`) within 1 mm of link `to` of `to_model` at
        // `to_st` is among `contacts` at its distance; every contact is within the margin.
        let check = |contacts: &[hugs_hand::SelfContact],
                     st: &hugs_hand::KinematicState,
                     links: &mut dyn Iterator<Item = (usize, usize)>,
                     to_model: &hugs_hand::KinematicModel,
                     to_st: &hugs_hand::KinematicState| {
            for c in contacts {
                let (d, _) = to_model.surface_distance(to_st, c.other, &c.point).expect("geometry");
                assert!(d < margin + 1e-9, "{right}: contact at {d}");
            }
            let mut close = 0;
            for (from, to) in links {
                for k in model.link_surface(from) {
                    let (d, _) =
                        to_model.surface_distance(to_st, to, &st.surface_points()[k]).expect("geometry");
                    if d < margin - 0.001 {
                        close += 1;
                        let c = contacts.iter().find(|c| c.index == k && c.other == to);
                        let c = c.unwrap_or_else(|| panic!("{right}: point {k} at {d} missed"));
                        assert!((c.distance - d).abs() < 1e-12, "{right}: {} against {d}", c.distance);
                    }
                }
            }
            close
        };
        for (q, q_other) in walk(&hand, 3, 160).iter().zip(walk(&other, 4, 160)) {
            model.forward(&Isometry3::identity(), q, &mut st);
            model.update_surface(&mut st);
            other_model.forward(&other_base, &q_other, &mut other_st);
            model.surface_self_contacts(&st, margin, &mut contacts);
            let mut pairs = model
                .surface_pairs()
                .iter()
                .flat_map(|&(a, b)| [(a as usize, b as usize), (b as usize, a as usize)]);
            found += check(&contacts, &st, &mut pairs, model, &st);
            model.surface_contacts_with(&st, other_model, &other_st, margin, &mut contacts);
            let mut all = (0..model.links().len())
                .filter(|&l| !model.link_surface(l).is_empty())
                .flat_map(|a| (0..other_model.links().len()).map(move |b| (a, b)))
                .filter(|&(_, b)| other_model.link_signed_distance(b, &Point3::origin()).is_some());
            between += check(&contacts, &st, &mut all, other_model, &other_st);
        }
        assert!(found > 100, "{right}: only {found} close points in the walk");
        assert!(between > 100, "{right}: only {between} close points between the hands in the walk");
    }
}
