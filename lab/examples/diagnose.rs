//! Traces lift tests of optimizer output on one built-in scene: per attempt the optimizer's
//! quality, the verdict, and at the end of each phase the object height, the hand links touching
//! the object (penetration in mm), any self contact, the largest finger actuator force, the summed
//! contact normal force and the base actuator forces. With `HUGS_DIAG_JOINTS=1` also every finger
//! joint's grasp and squeeze value in the row and every actuator's position, target and force
//! after the squeeze and after the lift; with `HUGS_DIAG_ALL=1` every contact (geom pair and
//! depth in mm, its position relative to the object's centre, normal, normal force and the
//! vertical force on the object) at the end of each phase. `HUGS_DIAG_SIM` takes lift-test
//! settings as TOML (`"friction = [1.5, 0.02, 0.0001]"`), `HUGS_DIAG_LIFT=<m>` stops the lift at
//! that height (at the default speed) to see the state part way up, and
//! `HUGS_DIAG_BODIES=object,palm,...` prints those bodies' poses.
//!
//! ```text
//! cargo run --release -p hugs-lab --example diagnose -- <object> <half-diagonal m> <mode> <attempts> [shadow|leap]
//! cargo run --release -p hugs-lab --example diagnose -- box_90x60x30mm 0.08 single-full 10
//! ```
#[path = "../../grasp/sim/tests/common.rs"]
mod common;
use hugs_hand::{Hand, Hands};
use hugs_schemas::ContactMode;

fn main() {
    hugs_mujoco::route_log_to_tracing();
    let args: Vec<String> = std::env::args().collect();
    let object = args.get(1).cloned().unwrap_or("cylinder_r30_h100mm".into());
    let scale: f64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(0.04);
    let mode =
        ContactMode::from_name(args.get(3).map(String::as_str).unwrap_or("single-three")).expect("mode");
    let n: u32 = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(6);
    let family = args.get(5).cloned().unwrap_or("shadow".into());
    let r = Hand::shipped(&format!("{family}-right")).expect("hand");
    let l = Hand::shipped(&format!("{family}-left")).expect("hand");
    let f = common::fixture(&object, 0, scale);
    let (h, sh) = if mode.is_bimanual() {
        (Hands::Both(&r, &l), Hands::Both(&r, &l))
    } else {
        (Hands::Single(&r), Hands::Single(&r))
    };
    // HUGS_DIAG_SIM: lift-test settings as TOML (e.g. "friction = [1.5, 0.02, 0.0001]");
    // HUGS_DIAG_LIFT: a lift height, with the lift duration scaled to keep the default speed, to
    // see the state part way up.
    let mut config: hugs_sim::SimConfig =
        toml::from_str(&std::env::var("HUGS_DIAG_SIM").unwrap_or_default()).expect("HUGS_DIAG_SIM");
    if let Some(height) = std::env::var("HUGS_DIAG_LIFT").ok().and_then(|v| v.parse::<f64>().ok()) {
        config.lift_s *= height / config.lift_height;
        config.lift_height = height;
    }
    let lift = hugs_sim::LiftScene::build(sh, &f.scene, &f.pieces, &config).expect("lift scene");
    let rows = f.optimize(h, mode, 0, n);
    let mut data = lift.new_data();
    // Kinematic agreement of the simulated hand with the optimizer's at the first grasp.
    if let Some((row, _)) = rows.first()
        && !mode.is_bimanual()
    {
        lift.set_phase(&mut data, row, 1).expect("phase");
        let pose = row.right.as_ref().expect("right");
        let w = pose.grasp_wrist;
        let base = hugs_hand::pose_from_xyzq(&w);
        let mut state = r.model().new_state();
        r.model().forward(&base, &pose.grasp_qpos, &mut state);
        let mut worst = (0.0f64, String::new());
        for (i, link) in r.model().links().iter().enumerate() {
            if let Some(sim) = lift.body_pose(&data, &link.name) {
                let d = (state.link_pose(i).translation.vector - sim.translation.vector).norm();
                if d > worst.0 {
                    worst = (d, link.name.clone());
                }
            }
        }
        println!("largest link position difference sim vs optimizer: {:.2e} m ({})", worst.0, worst.1);
    }
    for (row, conv) in &rows {
        if std::env::var("HUGS_DIAG_JOINTS").is_ok() {
            let p = row.right.as_ref().expect("right");
            for (j, joint) in r.model().joints().iter().enumerate() {
                println!(
                    "    row {:>8} grasp {:+.3} squeeze {:+.3}",
                    joint.name, p.grasp_qpos[j], p.squeeze_qpos[j]
                );
            }
        }
        let mut log = Vec::new();
        for ph in [0, 1] {
            lift.set_phase(&mut data, row, ph).expect("phase");
            let sc: Vec<String> = lift
                .self_contacts(&data)
                .iter()
                .map(|(a, b, dep)| format!("{a}-{b}:{:.1}", dep * 1e3))
                .collect();
            if !sc.is_empty() {
                log.push(format!("  initial phase {ph} self [{}]", sc.join(" ")));
            }
        }
        let o = lift.run_observed(&mut data, row, &mut |phase, d| {
            let z = lift.body_pose(d, "object").map(|p| p.translation.vector.z).unwrap_or(0.0);
            let mut c: Vec<String> = lift
                .object_contacts(d)
                .iter()
                .map(|(n, dep)| format!("{}:{:.1}", n.trim_start_matches("rh_"), dep * 1e3))
                .collect();
            c.sort();
            c.dedup();
            let sc: Vec<String> =
                lift.self_contacts(d).iter().map(|(a, b, dep)| format!("{a}-{b}:{:.1}", dep * 1e3)).collect();
            if std::env::var("HUGS_DIAG_JOINTS").is_ok() && (phase == 1 || phase == 2) {
                let m = lift.model();
                for a in 0..m.ffi().nu as usize {
                    let j = m.actuator_trnid()[a][0] as usize;
                    let adr = m.jnt_qposadr()[j] as usize;
                    println!(
                        "    {:>12} q {:+.3} target {:+.3} force {:+.3}",
                        m.id_to_name(hugs_mujoco::mujoco_rs::prelude::MjtObjBase::mjOBJ_ACTUATOR, a).unwrap_or("?"),
                        d.qpos()[adr],
                        d.ctrl()[a],
                        d.actuator_force()[a]
                    );
                }
            }
            if std::env::var("HUGS_DIAG_ALL").is_ok() {
                let m = lift.model();
                let body = |g: i32| {
                    let b = m.geom_bodyid()[g as usize] as usize;
                    m.id_to_name(hugs_mujoco::mujoco_rs::prelude::MjtObjBase::mjOBJ_BODY, b).unwrap_or("world").to_string()
                };
                let geom = |g: i32| {
                    m.id_to_name(hugs_mujoco::mujoco_rs::prelude::MjtObjBase::mjOBJ_GEOM, g as usize)
                        .map(str::to_string)
                        .unwrap_or_else(|| body(g))
                };
                let o = lift.body_pose(d, "object").map(|p| p.translation.vector).unwrap_or_default();
                let all: Vec<String> = d
                    .contact()
                    .iter()
                    .enumerate()
                    .map(|(k, c)| {
                        let f = d.contact_force(k);
                        format!(
                            "{}-{}:{:.1} at [{:.0} {:.0} {:.0}] mm n [{:.2} {:.2} {:.2}] f {:.2} fz {:.2}",
                            geom(c.geom[0]),
                            geom(c.geom[1]),
                            -c.dist * 1e3,
                            (c.pos[0] - o[0]) * 1e3,
                            (c.pos[1] - o[1]) * 1e3,
                            (c.pos[2] - o[2]) * 1e3,
                            c.frame[0],
                            c.frame[1],
                            c.frame[2],
                            f[0],
                            // World vertical force on geom 1 from geom 0: frame rows are
                            // normal, tangent 1, tangent 2.
                            (0..3).map(|r| f[r] * c.frame[3 * r + 2]).sum::<f64>()
                        )
                    })
                    .collect();
                println!("    phase {phase} all contacts [{}]", all.join(" "));
                if let Ok(links) = std::env::var("HUGS_DIAG_BODIES") {
                    for name in links.split(',') {
                        if let Some(p) = lift.body_pose(d, name) {
                            let t = p.translation.vector * 1e3;
                            let r = p.rotation.to_rotation_matrix();
                            let (x, y, z) = (r.matrix().column(0), r.matrix().column(1), r.matrix().column(2));
                            println!(
                                "    phase {phase} {name} at [{:.1} {:.1} {:.1}] mm x [{:.2} {:.2} {:.2}] y [{:.2} {:.2} {:.2}] z [{:.2} {:.2} {:.2}]",
                                t[0], t[1], t[2], x[0], x[1], x[2], y[0], y[1], y[2], z[0], z[1], z[2]
                            );
                        }
                    }
                }
            }
            let af = d.actuator_force();
            let fmax = af.iter().skip(6).fold(0.0f64, |m, v| m.max(v.abs()));
            let mut normal = 0.0;
            for k in 0..d.contact().len() {
                normal += d.contact_force(k)[0].abs();
            }
            log.push(format!(
                "  phase {phase} z={z:.3} contacts [{}] self [{}] max finger force {fmax:.2} sum normal {normal:.2} base force {:?}",
                c.join(" "),
                sc.join(" "),
                af.iter().take(6).map(|v| (v * 100.0).round() / 100.0).collect::<Vec<_>>()
            ));
        });
        println!(
            "converged {conv} fc {:.3} pen {:.4} dist {:.4} -> {:?} lift {:?} dp {:?} dr {:?} pen0 {:?}",
            row.fc_residual,
            row.max_penetration_m,
            row.max_contact_distance_m,
            o.failure,
            o.lift_height_m.map(|x| (x * 1000.0).round() / 1000.0),
            o.position_deviation_m.map(|x| (x * 1000.0).round() / 1000.0),
            o.rotation_deviation_deg.map(|x| x.round()),
            o.initial_penetration_m
        );
        for l in log {
            println!("{l}");
        }
    }
}
