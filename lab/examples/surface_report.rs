//! What the optimizer sees of a hand's collision geometry, per link: its surface points, how
//! far the real collision surface reaches beyond the inscribed sphere proxies, and each
//! fingertip pad point's distance to its link's surface (a pad point should lie on it, or
//! close outside; one far outside leaves a gap at the grasp, one inside pushes the finger into
//! the object).
//!
//! ```text
//! cargo run --release -p hugs-lab --example surface_report -- leap-right
//! cargo run --release -p hugs-lab --example surface_report -- path/to/my-hand.toml
//! ```
use std::path::Path;

use hugs_hand::Hand;
use nalgebra::Isometry3;

fn main() {
    let name = std::env::args().nth(1).unwrap_or("leap-right".into());
    let hand =
        if name.ends_with(".toml") { Hand::from_config_file(Path::new(&name)) } else { Hand::shipped(&name) };
    let hand = match hand {
        Ok(h) => h,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    };
    let model = hand.model();
    let mut st = model.new_state();
    model.forward(&Isometry3::identity(), hand.open_qpos(), &mut st);
    model.update_spheres(&mut st);
    model.update_surface(&mut st);
    println!(
        "{name}: {} surface points, {} link pairs checked for self collision",
        model.surface_points().len(),
        model.surface_pairs().len()
    );
    println!("| link | surface points | spheres | surface beyond the spheres |");
    println!("| --- | --- | --- | --- |");
    for (l, link) in model.links().iter().enumerate() {
        let range = model.link_surface(l);
        if range.is_empty() {
            continue;
        }
        let spheres: Vec<usize> =
            (0..model.spheres().len()).filter(|&i| model.spheres()[i].link == l).collect();
        let beyond = range
            .clone()
            .map(|k| {
                let x = st.surface_points()[k];
                spheres
                    .iter()
                    .map(|&i| (x - st.sphere_centers()[i]).norm() - model.spheres()[i].radius)
                    .fold(f64::INFINITY, f64::min)
            })
            .fold(0.0, f64::max);
        println!("| {} | {} | {} | {:.1} mm |", link.name, range.len(), spheres.len(), beyond * 1e3);
    }
    for tip in hand.fingertips() {
        let x = st.link_pose(tip.link) * tip.point;
        match model.surface_distance(&st, tip.link, &x) {
            Some((d, _)) => {
                println!(
                    "pad {} on {}: {:+.2} mm from the link's collision surface",
                    tip.name,
                    model.links()[tip.link].name,
                    d * 1e3
                );
                if let Some(p) = pad_on_surface(&hand, &st, tip) {
                    println!(
                        "    on the surface along its normal: point = [{:.5}, {:.5}, {:.5}]",
                        p.x, p.y, p.z
                    );
                }
            }
            None => println!(
                "pad {} on {}: the link has no collision geometry",
                tip.name,
                model.links()[tip.link].name
            ),
        }
    }
}

/// The pad point moved along its normal (towards the finger when outside, out of it when
/// inside) onto the link's collision surface, in the link frame; `None` if none within 2 cm.
fn pad_on_surface(
    hand: &Hand,
    st: &hugs_hand::KinematicState,
    tip: &hugs_hand::ContactPoint,
) -> Option<nalgebra::Point3<f64>> {
    let model = hand.model();
    let pose = st.link_pose(tip.link);
    let n = tip.normal.into_inner();
    let d = |t: f64| model.surface_distance(st, tip.link, &(pose * (tip.point - n * t))).map(|(d, _)| d);
    let d0 = d(0.0)?;
    // Step towards the surface in 0.1 mm steps, then bisect.
    let dir = if d0 > 0.0 { 1.0 } else { -1.0 };
    let (mut lo, mut hi) = (0.0, f64::NAN);
    for k in 1..=200 {
        let t = dir * k as f64 * 1e-4;
        if d(t)? * d0 <= 0.0 {
            hi = t;
            break;
        }
        lo = t;
    }
    if hi.is_nan() {
        return None;
    }
    for _ in 0..40 {
        let mid = 0.5 * (lo + hi);
        if d(mid)? * d0 > 0.0 { lo = mid } else { hi = mid }
    }
    Some(tip.point - n * hi)
}
