//! Lift-test throughput on one core: Shadow single-hand, Shadow bimanual, LEAP single-hand, and
//! MuJoCo's raw `mj_step` rate on the same models and rows held still at the squeeze, with the
//! main solver's iterations per held step under `mj_step` and under the protocol's own warm start
//! (`SimConfig::solver_own_warm_start`; `LIFT_BENCH_SIM='solver_own_warm_start = false'` runs
//! the protocol with `mj_step`, to compare); then where a test's time goes, phase by phase.
//!
//! `cargo bench -p hugs-sim --bench lift_bench` (add `-- quick` for fewer repetitions).
//! `LIFT_BENCH_SIM='<SimConfig fields as TOML>'` changes the lift settings of every case and
//! `LIFT_BENCH_ONLY=<text>` keeps the cases whose name contains it, to compare settings:
//! `LIFT_BENCH_ONLY=full LIFT_BENCH_SIM='solver_tolerance = 1e-6' cargo bench -p hugs-sim --bench lift_bench -- quick`.
//! `LIFT_BENCH_PAIR='<SimConfig fields>'` adds a paired table: every row under the bench's settings and
//! under those, one test of each in turn, so that a noisy machine slows both alike
//! (`LIFT_BENCH_PAIR='own_noslip = false'`: MuJoCo's noslip pass against the own).
//! Targets (issue 5): ≥ 10 lift tests/s per core single-hand, ≥ 4/s bimanual; issue 27: ≤ 0.08 CPU-s per
//! Shadow single-hand test (12.5 tests/s), ≤ 0.2 per Both-Full (5 tests/s).

#[path = "../tests/common.rs"]
mod common;

use std::time::Instant;

use common::fixture;
use hugs_hand::{Hand, Hands};
use hugs_mujoco::solver_iterations;
use hugs_schemas::{ContactMode, GraspRow};
use hugs_sim::{LiftScene, SimConfig};

struct Case {
    name: &'static str,
    lift: LiftScene,
    /// The same scene with the main solver warm-started from its own last solution, for the
    /// iterations of the held steps.
    own: LiftScene,
    /// The same scene under `LIFT_BENCH_PAIR`'s settings, when given.
    pair: Option<LiftScene>,
    rows: Vec<GraspRow>,
}

/// A case: its name, object, half-diagonal, mode, right and left hand, and lift settings.
type Spec<'a> = (&'static str, &'static str, f64, ContactMode, &'a Hand, Option<&'a Hand>, &'a SimConfig);

fn case(spec: Spec<'_>, pair: Option<&toml::Table>) -> Case {
    let (name, object, scale, mode, right, left, config) = spec;
    let f = fixture(object, 0, scale);
    let (hands, sim) = match left {
        Some(l) => (Hands::Both(right, l), Hands::Both(right, l)),
        None => (Hands::Single(right), Hands::Single(right)),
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
    let own_config = SimConfig { solver_own_warm_start: true, ..config.clone() };
    let own = LiftScene::build(sim, &f.scene, &f.pieces, &own_config).expect("lift scene");
    let pair =
        pair.map(|p| LiftScene::build(sim, &f.scene, &f.pieces, &over(config, p)).expect("lift scene"));
    Case { name, lift, own, pair, rows }
}

fn main() {
    hugs_mujoco::route_log_to_tracing();
    let quick = std::env::args().any(|a| a == "quick");
    let rounds = if quick { 2 } else { 6 };
    let sr = Hand::shipped("shadow-right").expect("hand");
    let sl = Hand::shipped("shadow-left").expect("hand");
    let lr = Hand::shipped("leap-right").expect("hand");
    // `LIFT_BENCH_SIM='<toml>'` sets fields of the lift settings for every case (to compare).
    let d: SimConfig = match std::env::var("LIFT_BENCH_SIM") {
        Ok(t) => toml::from_str(&t).expect("LIFT_BENCH_SIM: SimConfig fields as TOML"),
        Err(_) => SimConfig::default(),
    };
    let only = std::env::var("LIFT_BENCH_ONLY").unwrap_or_default();
    // `LIFT_BENCH_PAIR='<toml>'`: the same rows under a second setting, alternating test by test.
    let pair_toml = std::env::var("LIFT_BENCH_PAIR").ok();
    let pair: Option<toml::Table> = pair_toml.as_ref().map(|t| {
        let _: SimConfig = toml::from_str(t).expect("LIFT_BENCH_PAIR: SimConfig fields as TOML");
        toml::from_str(t).expect("LIFT_BENCH_PAIR: a TOML table")
    });
    // The same Single-Full case without the noslip solver, to show what it costs.
    let no_slip = SimConfig { noslip_iterations: 0, ..d.clone() };
    let specs: [Spec<'_>; 5] = [
        ("shadow single-three", "box_90x60x30mm", 0.06, ContactMode::SingleThree, &sr, None, &d),
        ("shadow single-full", "cylinder_r30_h100mm", 0.08, ContactMode::SingleFull, &sr, None, &d),
        (
            "shadow single-full, noslip 0",
            "cylinder_r30_h100mm",
            0.08,
            ContactMode::SingleFull,
            &sr,
            None,
            &no_slip,
        ),
        ("shadow both-full", "box_120x40x40mm", 0.20, ContactMode::BothFull, &sr, Some(&sl), &d),
        ("leap single-three", "box_90x60x30mm", 0.08, ContactMode::SingleThree, &lr, None, &d),
    ];
    // `LIFT_BENCH_ONLY=<text>` keeps the cases whose name contains it.
    let cases: Vec<Case> = specs
        .into_iter()
        .filter(|s| s.0.contains(only.as_str()))
        .map(|spec| case(spec, pair.as_ref()))
        .collect();
    println!("one thread; every test runs the protocol to its end or to a failure");
    println!(
        "| case | lift tests/s | simulated steps/s | mj_step/s held at the squeeze (same rows) | main-solver iterations per held step: mj_step / own warm start |"
    );
    println!("| --- | --- | --- | --- | --- |");
    for c in &cases {
        let mut data = c.lift.new_data();
        let t = Instant::now();
        // Steps of each row's protocol (deterministic: the same every round).
        let mut row_steps = vec![0u32; c.rows.len()];
        for _ in 0..rounds {
            for (r, n) in c.rows.iter().zip(row_steps.iter_mut()) {
                *n = c.lift.run(&mut data, r).steps;
            }
        }
        let secs = t.elapsed().as_secs_f64();
        let tests = (rounds * c.rows.len()) as f64;
        let steps = f64::from(rounds as u32) * row_steps.iter().map(|&n| f64::from(n)).sum::<f64>();
        // Raw stepping: every row held at its squeeze targets, stepped as many times as its
        // protocol stepped. Another motion than the protocol's (nothing moves), so a rate, not an
        // overhead: `perf` puts the harness itself (targets, per-step checks) at about 0.1 % of
        // the time.
        let mut raw_secs = 0.0;
        let mut raw_iterations = 0u64;
        for (r, &n) in c.rows.iter().zip(&row_steps) {
            c.lift.set_phase(&mut data, r, 2).expect("phase");
            let t = Instant::now();
            for _ in 0..n {
                data.step();
                raw_iterations += u64::from(solver_iterations(data.ffi()));
            }
            raw_secs += t.elapsed().as_secs_f64();
        }
        // The same held steps with the main solver warm-started from its own last solution.
        let own = &c.own;
        let mut own_data = own.new_data();
        let mut own_iterations = 0u64;
        for (r, &n) in c.rows.iter().zip(&row_steps) {
            own.set_phase(&mut own_data, r, 2).expect("phase");
            let mut newton_qacc = Vec::new();
            for _ in 0..n {
                own_iterations += u64::from(own.step(&mut own_data, &mut newton_qacc));
            }
        }
        let raw_steps: f64 = row_steps.iter().map(|&n| f64::from(n)).sum();
        println!(
            "| {} | {:.1} | {:.0} | {:.0} | {:.2} / {:.2} |",
            c.name,
            tests / secs,
            steps / secs,
            raw_steps / raw_secs.max(1e-9),
            raw_iterations as f64 / raw_steps,
            own_iterations as f64 / raw_steps,
        );
    }
    phases(&cases, rounds);
    if let Some(t) = &pair_toml {
        paired(&cases, t, rounds);
    }
}

/// The keys given in `pair` over `config`.
fn over(config: &SimConfig, pair: &toml::Table) -> SimConfig {
    let mut out = toml::Table::try_from(config).expect("settings");
    out.extend(pair.clone());
    out.try_into().expect("settings")
}

/// Each case's rows under the bench's settings and under `other`, one test of each in turn, so
/// that a noisy machine slows both alike: tests/s of each and the second's time over the first's.
fn paired(cases: &[Case], name: &str, rounds: usize) {
    println!("\npaired, alternating test by test: the settings above against `{name}`");
    println!("| case | lift tests/s | with `{name}` | time ratio (second / first) |");
    println!("| --- | --- | --- | --- |");
    for c in cases {
        let b = c.pair.as_ref().expect("paired scene");
        let (mut data_a, mut data_b) = (c.lift.new_data(), b.new_data());
        let (mut secs_a, mut secs_b) = (0.0, 0.0);
        for _ in 0..rounds.max(3) {
            for r in &c.rows {
                let t = Instant::now();
                c.lift.run(&mut data_a, r);
                secs_a += t.elapsed().as_secs_f64();
                let t = Instant::now();
                b.run(&mut data_b, r);
                secs_b += t.elapsed().as_secs_f64();
            }
        }
        let tests = (rounds.max(3) * c.rows.len()) as f64;
        println!("| {} | {:.1} | {:.1} | {:.2} |", c.name, tests / secs_a, tests / secs_b, secs_b / secs_a);
    }
}

/// Where a lift test's time goes: per phase (the close with the scene's set-up and the initial
/// checks before it), milliseconds per test and the share of the test, over every row of a case;
/// a test that ends early (dropped, self collision) stops the clock in its phase.
fn phases(cases: &[Case], rounds: usize) {
    println!("\nper phase, ms per test (share): set-up and close / squeeze / lift / hold");
    println!("| case | close | squeeze | lift | hold | tests that end early |");
    println!("| --- | --- | --- | --- | --- | --- |");
    for c in cases {
        let mut data = c.lift.new_data();
        let mut per = [0.0f64; 4];
        let mut steps = Vec::new();
        for _ in 0..rounds {
            for r in &c.rows {
                let mut last = Instant::now();
                let outcome = c.lift.run_observed(&mut data, r, &mut |phase, _| {
                    let now = Instant::now();
                    per[phase.min(3)] += (now - last).as_secs_f64();
                    last = now;
                });
                steps.push(outcome.steps);
            }
        }
        // The whole protocol's steps are the most any test took.
        let full = steps.iter().copied().max().unwrap_or(0);
        let early = steps.iter().filter(|&&n| n < full).count();
        let tests = (rounds * c.rows.len()) as f64;
        let total: f64 = per.iter().sum();
        let cell =
            |k: usize| format!("{:.1} ({:.0} %)", 1e3 * per[k] / tests, 100.0 * per[k] / total.max(1e-12));
        println!(
            "| {} | {} | {} | {} | {} | {} of {} |",
            c.name,
            cell(0),
            cell(1),
            cell(2),
            cell(3),
            early,
            tests as usize
        );
    }
}
