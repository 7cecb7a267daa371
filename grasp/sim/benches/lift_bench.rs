//! Lift-test throughput on one core: Shadow single-hand, Shadow bimanual, LEAP single-hand, and the
//! harness overhead against MuJoCo's raw `mj_step` rate on the same model.
//!
//! `cargo bench -p hugs-sim --bench lift_bench` (add `-- quick` for fewer repetitions).
//! Targets (issue 5): ≥ 10 lift tests/s per core single-hand, ≥ 4/s bimanual.

#[path = "../tests/common.rs"]
mod common;

use std::time::Instant;

use common::fixture;
use hugs_hand::Hand;
use hugs_optim::Hands;
use hugs_schemas::{ContactMode, GraspRow};
use hugs_sim::{LiftScene, SimConfig, SimHands};

struct Case {
    name: &'static str,
    lift: LiftScene,
    rows: Vec<GraspRow>,
}

fn case(
    name: &'static str,
    object: &str,
    scale: f64,
    mode: ContactMode,
    right: &Hand,
    left: Option<&Hand>,
    config: &SimConfig,
) -> Case {
    let f = fixture(object, 0, scale);
    let (hands, sim) = match left {
        Some(l) => (Hands::Both(right, l), SimHands::Both(right, l)),
        None => (Hands::Single(right), SimHands::Single(right)),
    };
    // Grasps that pass the initial checks, so that each test runs the whole protocol.
    let lift = LiftScene::build(sim, &f.scene, &f.pieces, config).expect("lift scene");
    let mut data = lift.new_data();
    let rows: Vec<GraspRow> = f
        .optimize(hands, mode, 11, 12)
        .into_iter()
        .map(|(r, _)| r)
        .filter(|r| lift.run(&mut data, r).steps > 0)
        .collect();
    assert!(!rows.is_empty(), "{name}: no grasp reaches the simulation");
    Case { name, lift, rows }
}

fn main() {
    hugs_hand::route_mujoco_log_to_tracing();
    let quick = std::env::args().any(|a| a == "quick");
    let rounds = if quick { 2 } else { 6 };
    let sr = Hand::shipped("shadow-right").expect("hand");
    let sl = Hand::shipped("shadow-left").expect("hand");
    let lr = Hand::shipped("leap-right").expect("hand");
    let d = SimConfig::default();
    // The same Single-Full case without the noslip solver, to show what it costs.
    let no_slip = SimConfig { noslip_iterations: 0, ..SimConfig::default() };
    let cases = [
        case("shadow single-three", "box_90x60x30mm", 0.06, ContactMode::SingleThree, &sr, None, &d),
        case("shadow single-full", "cylinder_r30_h100mm", 0.08, ContactMode::SingleFull, &sr, None, &d),
        case(
            "shadow single-full, noslip 0",
            "cylinder_r30_h100mm",
            0.08,
            ContactMode::SingleFull,
            &sr,
            None,
            &no_slip,
        ),
        case("shadow both-full", "box_120x40x40mm", 0.20, ContactMode::BothFull, &sr, Some(&sl), &d),
        case("leap single-three", "box_90x60x30mm", 0.08, ContactMode::SingleThree, &lr, None, &d),
    ];
    println!("one thread; every test runs the protocol to its end or to a failure");
    println!("| case | lift tests/s | simulated steps/s | raw mj_step/s (same model) | harness share |");
    println!("| --- | --- | --- | --- | --- |");
    for c in &cases {
        let mut data = c.lift.new_data();
        let t = Instant::now();
        let mut steps = 0u64;
        let mut tests = 0u64;
        for _ in 0..rounds {
            for r in &c.rows {
                steps += u64::from(c.lift.run(&mut data, r).steps);
                tests += 1;
            }
        }
        let secs = t.elapsed().as_secs_f64();
        // Raw stepping: the first grasp held at its squeeze targets, stepped as many times.
        c.lift.set_phase(&mut data, &c.rows[0], 2).expect("phase");
        let n = steps.min(20_000);
        let t = Instant::now();
        for _ in 0..n {
            data.step();
        }
        let raw = n as f64 / t.elapsed().as_secs_f64();
        let rate = steps as f64 / secs;
        println!(
            "| {} | {:.1} | {:.0} | {:.0} | {:.0} % |",
            c.name,
            tests as f64 / secs,
            rate,
            raw,
            100.0 * (1.0 - rate / raw).max(0.0)
        );
    }
}
