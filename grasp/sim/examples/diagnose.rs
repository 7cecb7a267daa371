//! Traces lift tests of optimizer output on one built-in scene: per attempt the optimizer's
//! quality, the verdict, and at the end of each phase the object height, the hand links touching
//! the object (penetration in mm) and any self contact.
//!
//! ```text
//! cargo run --release -p hugs-sim --example diagnose -- <object> <half-diagonal m> <mode> <attempts>
//! cargo run --release -p hugs-sim --example diagnose -- box_90x60x30mm 0.08 single-full 10
//! ```
#[path = "../tests/common.rs"]
mod common;
use hugs_hand::Hand;
use hugs_optim::Hands;
use hugs_schemas::ContactMode;
use hugs_sim::SimHands;

fn main() {
    hugs_hand::route_mujoco_log_to_tracing();
    let args: Vec<String> = std::env::args().collect();
    let object = args.get(1).cloned().unwrap_or("cylinder_r30_h100mm".into());
    let scale: f64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(0.04);
    let mode =
        ContactMode::from_name(args.get(3).map(String::as_str).unwrap_or("single-three")).expect("mode");
    let n: u32 = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(6);
    let r = Hand::shipped("shadow-right").expect("hand");
    let l = Hand::shipped("shadow-left").expect("hand");
    let f = common::fixture(&object, 0, scale);
    let (h, sh) = if mode.is_bimanual() {
        (Hands::Both(&r, &l), SimHands::Both(&r, &l))
    } else {
        (Hands::Single(&r), SimHands::Single(&r))
    };
    let lift = f.lift(sh);
    let rows = f.optimize(h, mode, 0, n);
    let mut data = lift.new_data();
    for (row, conv) in &rows {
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
            log.push(format!("  phase {phase} z={z:.3} contacts [{}] self [{}]", c.join(" "), sc.join(" ")));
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
