//! The project's key figure: the share of optimizer output (heuristic initialization) that passes
//! the MuJoCo lift test, per contact mode and scale, on the built-in objects.
//!
//! ```text
//! cargo run --release -p hugs-lab --example quality -- [--hand shadow|leap] [--objects N] [--only mug,torus]
//!     [--attempts K] [--seed S] [--modes single-two,single-three,single-full,both-full]
//!     [--squeeze-force N] [--squeeze default|equal|balanced|lift[:N][,...]]
//!     [--optim-config optimizer.toml] [--sim '<SimConfig TOML>|<SimConfig TOML>|...']
//! ```
//!
//! With several `--squeeze` values (a balance for single-hand and bimanual squeezes alike, or
//! `default` for the config's two, optionally `:force` in N) every grasp is lift-tested once per
//! value, its squeeze recomputed (`hugs_optim::squeeze_row`): a paired comparison on the same
//! grasps, one table per value. Likewise several `--sim` settings (`|` between settings, `;`
//! between the fields of one, `default` for the defaults) lift-test every grasp once per setting,
//! each in its own compiled scene; every table then says how many verdicts differ from the first
//! setting's and how fast the lift tests ran:
//! `--sim 'default|solver_tolerance = 1e-5'`.
//!
//! Every built-in object (its most probable stable pose) is optimized `K` times per mode at each
//! scale the mode is meant for, and every attempt is lift-tested, converged or not. Prints a
//! Markdown table: attempts, optimizer-converged share, lift-test success of all attempts and of
//! the converged ones, and the failure reasons.

use std::collections::BTreeMap;
use std::sync::Mutex;
use std::time::Instant;

use hugs_hand::{Hand, Hands};
use hugs_optim::{
    AttemptKey, Energy, OptimConfig, SceneGeometry, SqueezeBalance, optimize_attempt, squeeze_row,
};
use hugs_scene::PreparedObject;
use hugs_schemas::ContactMode;
use hugs_sim::{LiftScene, SimConfig};
use rayon::prelude::*;

/// The scales (half-diagonals, m) of the catalog grid each mode is tried at: pinches for small
/// objects, whole hands for medium ones, two hands for large ones.
fn scales(mode: ContactMode) -> &'static [f64] {
    match mode {
        ContactMode::SingleTwo => &[0.02, 0.03, 0.04, 0.06],
        ContactMode::SingleThree => &[0.03, 0.04, 0.06, 0.08],
        ContactMode::SingleFull => &[0.06, 0.08, 0.11, 0.13],
        ContactMode::BothThree | ContactMode::BothFull => &[0.16, 0.19, 0.23, 0.30],
    }
}

#[derive(Default, Clone)]
struct Cell {
    attempts: usize,
    converged: usize,
    success: usize,
    success_converged: usize,
    reasons: BTreeMap<&'static str, usize>,
    /// Attempts whose verdict (success or failure reason) differs from the first variant's.
    changed: usize,
    /// Thread time of the lift tests, s.
    sim_seconds: f64,
    /// Successes whose every hand has two or more of its active fingertips (all, when fewer)
    /// within 1 mm of the object at the grasp keyframe (MuJoCo's geom distance) ...
    touching: usize,
    /// ... and those no deeper than 2 mm in it.
    shallow: usize,
    /// The deepest penetration of each success at the grasp keyframe, m.
    depths: Vec<f64>,
    /// The body of MuJoCo's deepest hand–object contact, for successes deeper than 2 mm.
    deep_bodies: BTreeMap<String, usize>,
}

impl Cell {
    fn add(&mut self, c: &Cell) {
        self.attempts += c.attempts;
        self.converged += c.converged;
        self.success += c.success;
        self.success_converged += c.success_converged;
        self.touching += c.touching;
        self.shallow += c.shallow;
        self.depths.extend(&c.depths);
        for (k, v) in &c.deep_bodies {
            *self.deep_bodies.entry(k.clone()).or_default() += v;
        }
        for (k, v) in &c.reasons {
            *self.reasons.entry(k).or_default() += v;
        }
        self.changed += c.changed;
        self.sim_seconds += c.sim_seconds;
    }
}

fn arg<T: std::str::FromStr>(args: &[String], name: &str, default: T) -> T {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn pct(a: usize, b: usize) -> String {
    if b == 0 { "–".into() } else { format!("{:.0} %", 100.0 * a as f64 / b as f64) }
}

/// One Markdown table row.
fn row(mode: &str, scale: &str, c: &Cell, bold: bool) -> String {
    let reasons: Vec<String> = c.reasons.iter().map(|(k, v)| format!("{k} {v}")).collect();
    let success = pct(c.success, c.attempts);
    format!(
        "| {mode} | {scale} | {} | {} | {} | {} | {} |",
        c.attempts,
        pct(c.converged, c.attempts),
        if bold { format!("**{success}**") } else { success },
        pct(c.success_converged, c.converged),
        reasons.join(", ")
    )
}

fn touch_row(mode: &str, c: &Cell) -> String {
    let mut d = c.depths.clone();
    d.sort_by(f64::total_cmp);
    let median = d.get(d.len() / 2).copied().unwrap_or(0.0);
    let max = d.last().copied().unwrap_or(0.0);
    let mut deep: Vec<(&String, &usize)> = c.deep_bodies.iter().collect();
    deep.sort_by(|a, b| b.1.cmp(a.1));
    let deep: Vec<String> = deep.iter().take(4).map(|(k, v)| format!("{k} {v}")).collect();
    format!(
        "| {mode} | {} | {} | {} | {:.1} / {:.1} mm | {} |",
        c.success,
        pct(c.touching, c.success),
        pct(c.shallow, c.success),
        median * 1e3,
        max * 1e3,
        deep.join(", ")
    )
}

fn main() {
    hugs_mujoco::route_log_to_tracing();
    let args: Vec<String> = std::env::args().collect();
    let family: String = arg(&args, "--hand", "shadow".to_string());
    let n_objects: usize = arg(&args, "--objects", 48);
    // Only the built-in objects whose id contains one of these words (e.g. `mug,torus`).
    let only: Vec<String> = arg(&args, "--only", String::new())
        .split(',')
        .filter(|w| !w.is_empty())
        .map(str::to_string)
        .collect();
    let attempts: u32 = arg(&args, "--attempts", 2);
    let seed: u64 = arg(&args, "--seed", 0);
    let default_modes = if family == "shadow" {
        "single-two,single-three,single-full,both-full"
    } else {
        "single-two,single-three,single-full"
    };
    let modes: Vec<ContactMode> = arg(&args, "--modes", default_modes.to_string())
        .split(',')
        .map(|m| ContactMode::from_name(m).unwrap_or_else(|| panic!("unknown mode {m}")))
        .collect();
    let right = Hand::shipped(&format!("{family}-right")).expect("right hand");
    let left = Hand::shipped(&format!("{family}-left")).expect("left hand");
    let config_path: String = arg(&args, "--optim-config", String::new());
    let mut optim: OptimConfig = if config_path.is_empty() {
        OptimConfig::default()
    } else {
        toml::from_str(&std::fs::read_to_string(&config_path).expect("--optim-config file"))
            .expect("optimizer config TOML")
    };
    optim.squeeze_force = arg(&args, "--squeeze-force", optim.squeeze_force);
    let squeezes: Vec<(String, OptimConfig)> = arg(&args, "--squeeze", "default".to_string())
        .split(',')
        .map(|v| {
            let (b, f) = v.split_once(':').unwrap_or((v, ""));
            let mut config = optim.clone();
            if b != "default" {
                let balance: SqueezeBalance =
                    toml::Value::String(b.to_string()).try_into().unwrap_or_else(|_| {
                        panic!("--squeeze: unknown balance {b} (default, equal, balanced, lift)")
                    });
                config.squeeze_balance = balance;
                config.bimanual_squeeze_balance = balance;
            }
            if !f.is_empty() {
                config.squeeze_force = f.parse().unwrap_or_else(|_| panic!("--squeeze: bad force {f}"));
            }
            (v.to_string(), config)
        })
        .collect();
    let sims: Vec<(String, SimConfig)> = arg(&args, "--sim", "default".to_string())
        .split('|')
        .map(|v| {
            let v = v.trim();
            let config = if v == "default" {
                SimConfig::default()
            } else {
                toml::from_str(&v.replace(';', "\n")).unwrap_or_else(|e| panic!("--sim {v}: {e}"))
            };
            (v.to_string(), config)
        })
        .collect();
    // Every (squeeze, sim) pair is a variant, squeezes outer (the order the cells are filled in).
    let variants: Vec<(String, &OptimConfig, &SimConfig)> = squeezes
        .iter()
        .flat_map(|(sq, o)| sims.iter().map(move |(si, c)| (format!("squeeze {sq}, sim {si}"), o, c)))
        .collect();
    let objects: Vec<_> = hugs_scene::builtin_objects()
        .into_iter()
        .filter(|o| only.is_empty() || only.iter().any(|w| o.id.contains(w.as_str())))
        .take(n_objects)
        .collect();
    // What the touch table counts: the default grasp check's fingertips and depth.
    let check = SimConfig::default();
    let t0 = Instant::now();

    // One task per (object, scale): geometry and lift scenes are built once and shared by the
    // modes tried at that scale.
    let mut tasks = Vec::new();
    for (o, _) in objects.iter().enumerate() {
        let mut all: Vec<f64> = modes.iter().flat_map(|m| scales(*m).iter().copied()).collect();
        all.sort_by(f64::total_cmp);
        all.dedup();
        for s in all {
            tasks.push((o, s));
        }
    }
    let table: Mutex<BTreeMap<(usize, ContactMode, u64), Cell>> = Mutex::new(BTreeMap::new());
    tasks.par_iter().for_each(|&(o, s)| {
        let obj = &objects[o];
        let prepared = PreparedObject::new(&obj.id, format!("{}.obj", obj.id).into(), obj.mesh.clone(), 6)
            .expect("prepared object");
        let sp = &prepared.poses[0];
        let scene = prepared.scene(0, sp.probability, &sp.rotation, s);
        let geo = SceneGeometry::from_solid(&scene, &prepared.solid, &optim.grid).expect("geometry");
        let pieces = hugs_sim::ConvexPieces::of(&prepared.solid, Some(prepared.source));
        let mut energy = Energy::new(&optim);
        for &mode in modes.iter().filter(|m| scales(**m).contains(&s)) {
            let (hands, sim_hands) = if mode.is_bimanual() {
                (Hands::Both(&right, &left), Hands::Both(&right, &left))
            } else {
                (Hands::Single(&right), Hands::Single(&right))
            };
            let lifts: Vec<LiftScene> = sims
                .iter()
                .map(|(_, c)| LiftScene::build(sim_hands, &scene, &pieces, c).expect("lift scene"))
                .collect();
            let mut datas: Vec<_> = lifts.iter().map(LiftScene::new_data).collect();
            let mut cells = vec![Cell::default(); variants.len()];
            for attempt in 0..attempts {
                let key = AttemptKey { run_seed: seed, scene_id: scene.scene_id.clone(), attempt };
                let a = optimize_attempt(hands, mode, &geo, &optim, &key, &mut energy).expect("attempt");
                let mut first = None;
                // The variants run squeeze by squeeze, each squeeze under every sim setting.
                let mut cell_of = cells.iter_mut();
                for (_, config) in &squeezes {
                    let mut row = a.row.clone();
                    if *config != optim {
                        squeeze_row(hands, mode, &geo, config, &mut row).expect("squeeze");
                    }
                    for (lift, data) in lifts.iter().zip(datas.iter_mut()) {
                        let cell = cell_of.next().expect("a cell per variant");
                        let ts = Instant::now();
                        let outcome = lift.run(data, &row);
                        cell.sim_seconds += ts.elapsed().as_secs_f64();
                        let verdict = (outcome.success, outcome.failure);
                        cell.changed += usize::from(*first.get_or_insert(verdict) != verdict);
                        cell.attempts += 1;
                        cell.converged += usize::from(a.converged);
                        cell.success += usize::from(outcome.success);
                        cell.success_converged += usize::from(outcome.success && a.converged);
                        if outcome.success {
                            lift.set_phase(data, &row, 1).expect("grasp keyframe");
                            let t = lift.touches(data, mode);
                            let deepest = t.iter().map(|t| t.penetration).fold(0.0, f64::max);
                            let touching = t.iter().all(|t| t.fingertips_touch(check.min_grasp_tips));
                            let shallow = deepest <= check.max_grasp_penetration;
                            cell.touching += usize::from(touching);
                            cell.shallow += usize::from(touching && shallow);
                            cell.depths.push(deepest);
                            if !shallow
                                && let Some((body, _)) =
                                    lift.object_contacts(data).into_iter().max_by(|a, b| a.1.total_cmp(&b.1))
                            {
                                *cell.deep_bodies.entry(body).or_default() += 1;
                            }
                        }
                        if let Some(f) = outcome.failure {
                            *cell.reasons.entry(f.name()).or_default() += 1;
                        }
                    }
                }
            }
            let mut t = table.lock().expect("lock");
            for (b, cell) in cells.into_iter().enumerate() {
                t.entry((b, mode, (s * 1000.0).round() as u64)).or_default().add(&cell);
            }
        }
    });
    let table = table.into_inner().expect("lock");
    for (b, (name, config, _)) in variants.iter().enumerate() {
        println!(
            "{family}, {} built-in objects (stable pose 0), {attempts} attempts per object, mode and scale, seed {seed}, {name}: squeeze force {} N, balance {:?} (bimanual {:?})\n",
            objects.len(),
            config.squeeze_force,
            config.squeeze_balance,
            config.bimanual_squeeze_balance,
        );
        println!(
            "| mode | half-diagonal | attempts | optimizer converged | lift success (all) | lift success (converged) | failures |"
        );
        println!("| --- | --- | --- | --- | --- | --- | --- |");
        let mut totals: BTreeMap<ContactMode, Cell> = BTreeMap::new();
        for ((_, mode, mm), c) in
            table.range((b, ContactMode::SingleTwo, 0)..(b + 1, ContactMode::SingleTwo, 0))
        {
            println!("{}", row(&mode.to_string(), &format!("{mm} mm"), c, false));
            totals.entry(*mode).or_default().add(c);
        }
        for (mode, c) in &totals {
            println!("{}", row(&format!("**{mode}**"), "all", c, true));
        }
        println!();
        let mut all = Cell::default();
        for (mode, c) in &totals {
            all.add(c);
            println!(
                "{mode}: {:.1} lift tests per thread-second; {} of {} verdicts differ from the first variant's",
                c.attempts as f64 / c.sim_seconds.max(1e-9),
                c.changed,
                c.attempts
            );
        }
        println!(
            "all: {:.1} lift tests per thread-second ({:.0} s); {} of {} verdicts differ from the first variant's\n",
            all.attempts as f64 / all.sim_seconds.max(1e-9),
            all.sim_seconds,
            all.changed,
            all.attempts
        );
        println!("At the grasp keyframe of the successes (MuJoCo's geom distance):\n");
        println!(
            "| mode | successes | every hand touches (>= 2 active fingertips within 1 mm) | and <= 2 mm deep | depth median / max | deepest body when > 2 mm |"
        );
        println!("| --- | --- | --- | --- | --- | --- |");
        for (mode, c) in &totals {
            println!("{}", touch_row(&mode.to_string(), c));
        }
        println!("{}\n", touch_row("all", &all));
    }
    println!("{:.0} s wall on {} threads", t0.elapsed().as_secs_f64(), rayon::current_num_threads());
}
