//! Bench binary: optimization attempts per second per mode for Shadow and LEAP, on one thread
//! and on two, with a profile of where the time goes, and the QP cadence trade-off.
//!
//! Run: `cargo bench -p hugs-optim --bench optim_bench` (add `-- quick` for fewer attempts).

#![allow(missing_docs)]

use std::time::Instant;

use hugs_hand::{Hand, Hands};
use hugs_optim::{AttemptKey, Energy, OptimConfig, SceneGeometry, optimize_attempt};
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
    profile: [f64; 4],
    wall: f64,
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
    let results: Vec<(bool, [f64; 4])> = pool.install(|| {
        (0..n)
            .into_par_iter()
            .map_init(
                || Energy::new(cfg),
                |energy, i| {
                    let geo = &geos[i as usize % geos.len()];
                    let key = AttemptKey { run_seed: 1, scene_id: geo.scene_id.clone(), attempt: i };
                    let before = energy.profile;
                    let a = optimize_attempt(hands, mode, geo, cfg, &key, energy).expect("attempt");
                    let mut p = [0.0; 4];
                    for k in 0..4 {
                        p[k] = energy.profile[k] - before[k];
                    }
                    (a.converged, p)
                },
            )
            .collect()
    });
    let wall = t.elapsed().as_secs_f64();
    let mut profile = [0.0; 4];
    for (_, p) in &results {
        for k in 0..4 {
            profile[k] += p[k];
        }
    }
    let converged = results.iter().filter(|r| r.0).count() as f64 / n as f64;
    Run { rate: n as f64 / wall, converged, profile, wall }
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
    println!(
        "optimization attempts/s ({} iterations, QP every {}, bimanual every {}), {n} attempts over 4 scenes",
        cfg.iterations, cfg.qp_every, cfg.bimanual_qp_every
    );
    println!(
        "{:<8} {:<13} {:>9} {:>9} {:>10}   time share: QP / SDF+contacts / FK / collisions",
        "hand", "mode", "1 thread", "2 threads", "converged"
    );
    for (family, r, l) in [("shadow", &sr, &sl), ("leap", &lr, &ll)] {
        for mode in
            [ContactMode::SingleTwo, ContactMode::SingleThree, ContactMode::SingleFull, ContactMode::BothFull]
        {
            let hands = if mode.is_bimanual() { Hands::Both(r, l) } else { Hands::Single(r) };
            let one = run(hands, mode, &geos, &cfg, n, 1);
            let two = run(hands, mode, &geos, &cfg, n, 2);
            println!(
                "{family:<8} {:<13} {:>9.1} {:>9.1} {:>9.0}%   {:.0}% / {:.0}% / {:.0}% / {:.0}%  (rest: Adam, projection; wall {:.2} s)",
                mode.name(),
                one.rate,
                two.rate,
                100.0 * one.converged,
                100.0 * one.profile[0] / one.wall,
                100.0 * one.profile[1] / one.wall,
                100.0 * one.profile[2] / one.wall,
                100.0 * one.profile[3] / one.wall,
                one.wall,
            );
        }
    }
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
