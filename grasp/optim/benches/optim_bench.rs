//! Bench binary: optimization attempts per second per mode for Shadow and LEAP, on one thread
//! and on two, with a profile of where the time goes, and the QP cadence trade-off.
//!
//! Run: `cargo bench -p hugs-optim --bench optim_bench` (add `-- quick` for fewer attempts,
//! `-- quick solvers` for the force-closure solver comparison alone, `-- quick table` for the
//! attempts/s table alone). `OPTIM_BENCH_ONLY=shadow:single-full` (hand family, mode; either
//! part may be left out) keeps only the table's matching rows, for profiling one case.

#![allow(missing_docs)]

use std::time::Instant;

use hugs_hand::{Hand, Hands};
use hugs_optim::{
    AttemptKey, Energy, FcContact, FcParams, FcSolver, ForceClosure, OptimConfig, SceneGeometry,
    optimize_attempt, pure_forces,
};
use hugs_schemas::ContactMode;
use rayon::prelude::*;

fn scenes(cfg: &OptimConfig) -> Vec<SceneGeometry> {
    [("box_90x60x30mm", 0.06), ("cylinder_r30_h100mm", 0.10), ("sphere_r30mm", 0.04), ("mug_r35_h80mm", 0.15)]
        .into_iter()
        .map(|(object, scale)| SceneGeometry::builtin(object, 0, scale, &cfg.grid).expect("built-in scene"))
        .collect()
}

struct Run {
    rate: f64,
    converged: f64,
    profile: [f64; 6],
    wall: f64,
    /// Force-closure solves, Newton iterations and fallbacks to clarabel over the attempts.
    solves: [u64; 3],
}

fn run(
    hands: Hands<'_>,
    mode: ContactMode,
    geos: &[SceneGeometry],
    cfg: &OptimConfig,
    n: u32,
    threads: usize,
) -> Run {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("pool");
    let t = Instant::now();
    let results: Vec<(bool, [f64; 6], [u64; 3])> = pool.install(|| {
        (0..n)
            .into_par_iter()
            .map_init(
                || Energy::new(cfg),
                |energy, i| {
                    let geo = &geos[i as usize % geos.len()];
                    let key = AttemptKey { run_seed: 1, scene_id: geo.scene_id.clone(), attempt: i };
                    let before = energy.profile;
                    let counts = |e: &mut Energy| {
                        let fc = e.force_closure_mut();
                        [fc.solves, fc.newton_iterations(), fc.fallbacks]
                    };
                    let solves_before = counts(energy);
                    let a = optimize_attempt(hands, mode, geo, cfg, &key, energy).expect("attempt");
                    let mut p = [0.0; 6];
                    for k in 0..6 {
                        p[k] = energy.profile[k] - before[k];
                    }
                    let after = counts(energy);
                    (a.converged, p, [0, 1, 2].map(|k| after[k] - solves_before[k]))
                },
            )
            .collect()
    });
    let wall = t.elapsed().as_secs_f64();
    let mut profile = [0.0; 6];
    let mut solves = [0; 3];
    for (_, p, s) in &results {
        for k in 0..6 {
            profile[k] += p[k];
        }
        for k in 0..3 {
            solves[k] += s[k];
        }
    }
    let converged = results.iter().filter(|r| r.0).count() as f64 / n as f64;
    Run { rate: n as f64 / wall, converged, profile, wall, solves }
}

fn main() {
    let quick = std::env::args().any(|a| a == "quick");
    let n = if quick { 16 } else { 48 };
    let cfg = OptimConfig::default();
    let t = Instant::now();
    let geos = scenes(&cfg);
    println!(
        "scene geometry (posed mesh, {}³ SDF grid, 1,024 points, hull): {:.0} ms per scene on 2 threads",
        cfg.grid.resolution,
        1000.0 * t.elapsed().as_secs_f64() / geos.len() as f64
    );
    let sr = Hand::shipped("shadow-right").expect("hand");
    let sl = Hand::shipped("shadow-left").expect("hand");
    let lr = Hand::shipped("leap-right").expect("hand");
    let ll = Hand::shipped("leap-left").expect("hand");
    if std::env::args().any(|a| a == "solvers") {
        // Only the solver comparison.
        solvers(&geos, &cfg, n, &sr, &sl);
        return;
    }
    println!(
        "optimization attempts/s ({} iterations, QP every {}, bimanual every {}), {n} attempts over 4 scenes",
        cfg.iterations, cfg.qp_every, cfg.bimanual_qp_every
    );
    println!(
        "{:<8} {:<13} {:>9} {:>9} {:>10}   time share: QP / SDF+contacts / FK / collisions (spheres + surface points + hand overlap)",
        "hand", "mode", "1 thread", "2 threads", "converged"
    );
    let only = std::env::var("OPTIM_BENCH_ONLY").unwrap_or_default();
    let (only_family, only_mode) = only.split_once(':').unwrap_or((only.as_str(), ""));
    for (family, r, l) in [("shadow", &sr, &sl), ("leap", &lr, &ll)] {
        for mode in
            [ContactMode::SingleTwo, ContactMode::SingleThree, ContactMode::SingleFull, ContactMode::BothFull]
        {
            if !(only_family.is_empty() || only_family == family)
                || !(only_mode.is_empty() || only_mode == mode.name())
            {
                continue;
            }
            let hands = if mode.is_bimanual() { Hands::Both(r, l) } else { Hands::Single(r) };
            let one = run(hands, mode, &geos, &cfg, n, 1);
            let two = run(hands, mode, &geos, &cfg, n, 2);
            println!(
                "{family:<8} {:<13} {:>9.1} {:>9.1} {:>9.0}%   {:.0}% / {:.0}% / {:.0}% / {:.0}% + {:.0}% + {:.0}%  (rest: Adam, projection; wall {:.2} s)",
                mode.name(),
                one.rate,
                two.rate,
                100.0 * one.converged,
                100.0 * one.profile[0] / one.wall,
                100.0 * one.profile[1] / one.wall,
                100.0 * one.profile[2] / one.wall,
                100.0 * one.profile[3] / one.wall,
                100.0 * one.profile[4] / one.wall,
                100.0 * one.profile[5] / one.wall,
                one.wall,
            );
        }
    }
    if std::env::args().any(|a| a == "table") {
        return;
    }
    solvers(&geos, &cfg, n, &sr, &sl);
    println!("\nQP cadence (shadow single-three, 1 thread): attempts/s and converged share");
    for every in [1, 2, 4, 8, 16] {
        let c = OptimConfig { qp_every: every, ..cfg.clone() };
        let r = run(Hands::Single(&sr), ContactMode::SingleThree, &geos, &c, n, 1);
        println!(
            "  qp_every {every:>2}: {:>6.1} attempts/s, {:>4.0}% converged",
            r.rate,
            100.0 * r.converged
        );
    }
    println!("\nbimanual QP cadence (shadow both-full, 2 threads): attempts/s and converged share");
    for every in [8, 16] {
        let c = OptimConfig { bimanual_qp_every: every, ..cfg.clone() };
        let r = run(Hands::Both(&sr, &sl), ContactMode::BothFull, &geos, &c, n, 2);
        println!(
            "  bimanual_qp_every {every:>2}: {:>6.1} attempts/s, {:>4.0}% converged",
            r.rate,
            100.0 * r.converged
        );
    }
}

/// The force-closure solvers side by side: whole attempts with each, and the time per program
/// (six disturbances) on the programs those attempts posed.
fn solvers(geos: &[SceneGeometry], cfg: &OptimConfig, n: u32, right: &Hand, left: &Hand) {
    let with = |solver| OptimConfig { fc: FcParams { solver, ..cfg.fc }, ..cfg.clone() };
    println!("\nforce-closure solver (shadow, 2 threads): attempts/s and converged, clarabel → newton");
    let mut programs: Vec<(ContactMode, Vec<Vec<FcContact>>)> = Vec::new();
    for mode in
        [ContactMode::SingleTwo, ContactMode::SingleThree, ContactMode::SingleFull, ContactMode::BothFull]
    {
        let hands = if mode.is_bimanual() { Hands::Both(right, left) } else { Hands::Single(right) };
        let c = run(hands, mode, geos, &with(FcSolver::Clarabel), n, 2);
        let f = run(hands, mode, geos, &with(FcSolver::Newton), n, 2);
        println!(
            "  {:<13} {:>6.1} → {:>6.1} attempts/s ({:.1}×), converged {:>3.0}% → {:>3.0}%; QP {:.0}% → {:.0}% of the time; {:.1} Newton iterations a solve, {} of {} solves fell back",
            mode.name(),
            c.rate,
            f.rate,
            f.rate / c.rate,
            100.0 * c.converged,
            100.0 * f.converged,
            100.0 * c.profile[0] / (2.0 * c.wall),
            100.0 * f.profile[0] / (2.0 * f.wall),
            f.solves[1] as f64 / f.solves[0].max(1) as f64,
            f.solves[2],
            f.solves[0],
        );
        // The programs of two attempts per scene, in the order the optimizer posed them.
        let mut energy = Energy::new(&with(FcSolver::Newton));
        energy.force_closure_mut().record();
        for (i, geo) in geos.iter().enumerate() {
            let key = AttemptKey { run_seed: 1, scene_id: geo.scene_id.clone(), attempt: i as u32 };
            optimize_attempt(hands, mode, geo, cfg, &key, &mut energy).expect("attempt");
        }
        programs.push((mode, energy.force_closure_mut().take_recorded()));
    }
    println!(
        "  per program (6 disturbances), 1 thread: clarabel / newton cold / newton warm from contacts 2 % of the half-diagonal away"
    );
    for (mode, progs) in &programs {
        let time = |solver, warm: bool| {
            let mut fc = ForceClosure::new(FcParams { solver, ..cfg.fc }, pure_forces());
            let mut pre = fc.clone();
            let starts: Vec<_> = progs
                .iter()
                .map(|c| {
                    let nudged: Vec<FcContact> = c
                        .iter()
                        .map(|c| FcContact { p: c.p + nalgebra::Vector3::repeat(0.02), n: c.n })
                        .collect();
                    warm.then(|| pre.solve(&nudged, None))
                })
                .collect();
            let t = Instant::now();
            for (c, start) in progs.iter().zip(&starts) {
                std::hint::black_box(fc.solve(c, start.as_ref()));
            }
            (1e6 * t.elapsed().as_secs_f64() / progs.len() as f64, fc.fallbacks, fc.newton_iterations())
        };
        let (c, _, _) = time(FcSolver::Clarabel, false);
        let (cold, fb_cold, it_cold) = time(FcSolver::Newton, false);
        let (warm, fb_warm, _) = time(FcSolver::Newton, true);
        let contacts = progs.iter().map(Vec::len).sum::<usize>() as f64 / progs.len() as f64;
        println!(
            "  {:<13} {:>4} programs, {:.1} contacts: {:>6.1} / {:>5.1} / {:>5.1} µs ({:.0}× / {:.0}×), {:.1} Newton iterations a solve cold, fallbacks {} / {} of {}",
            mode.name(),
            progs.len(),
            contacts,
            c,
            cold,
            warm,
            c / cold,
            c / warm,
            it_cold as f64 / (6 * progs.len()) as f64,
            fb_cold,
            fb_warm,
            6 * progs.len()
        );
    }
}
