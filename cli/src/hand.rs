//! `hugs hand`: inspect a hand model and run its forward kinematics.

use std::collections::BTreeMap;

use anyhow::{Context, bail};
use clap::{Args, Subcommand, ValueEnum};
use hugs_hand::nalgebra::Isometry3;
use hugs_hand::{ContactFrames, ContactMode, Hand, MujocoKinematics, pose_to_xyzq};
use serde_json::{Value, json};

/// Hand models: dof, joints, fingertips, contact modes, forward kinematics.
#[derive(Args, Debug)]
pub struct HandArgs {
    #[command(subcommand)]
    command: HandCommand,
}

#[derive(Subcommand, Debug)]
enum HandCommand {
    /// Print the hand's dof, joint names and limits, fingertips and contact modes.
    Info {
        /// A shipped hand (shadow-right, shadow-left, leap-right, leap-left) or a hand config
        /// file (.toml).
        #[arg(long)]
        hand: String,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// World poses of all bodies and fingertip contacts, with the base at the identity.
    Fk {
        /// A shipped hand or a hand config file (.toml).
        #[arg(long)]
        hand: String,
        /// `random:<seed>` (uniform within limits) or a JSON array with one value per joint,
        /// in the description file's joint order (free joint excluded).
        #[arg(long, default_value = "random:0")]
        qpos: String,
        /// Which forward kinematics to run.
        #[arg(long, value_enum, default_value_t = Engine::Rust)]
        engine: Engine,
        /// Print JSON: {"hand", "mjcf", "qpos", "bodies": {name: [x, y, z, qw, qx, qy, qz]},
        /// "contacts": {finger: {"link", "point", "normal"}}}.
        #[arg(long)]
        json: bool,
    },
}

/// Forward-kinematics engine.
#[derive(Clone, Copy, Debug, ValueEnum)]
enum Engine {
    /// The hugs-hand model (what the optimizer uses).
    Rust,
    /// MuJoCo's `mj_kinematics` on the same file (bodies only).
    Mujoco,
}

/// Runs `hugs hand ...`.
pub fn run(args: HandArgs) -> anyhow::Result<()> {
    match args.command {
        HandCommand::Info { hand, json } => info(&load(&hand)?, json),
        HandCommand::Fk { hand, qpos, engine, json } => fk(&load(&hand)?, &qpos, engine, json),
    }
}

fn load(name: &str) -> anyhow::Result<Hand> {
    Hand::from_reference(name).with_context(|| format!("loading hand {name}"))
}

fn info(hand: &Hand, as_json: bool) -> anyhow::Result<()> {
    let model = hand.model();
    let joints: Vec<Value> = model
        .joints()
        .iter()
        .map(|j| {
            json!({
                "name": j.name,
                "kind": format!("{:?}", j.kind).to_lowercase(),
                "link": model.links()[j.link].name,
                "limits": j.limits.map(|(lo, hi)| vec![lo, hi]),
            })
        })
        .collect();
    let fingertips: Vec<Value> = hand
        .fingertips()
        .iter()
        .map(|c| {
            json!({
                "name": c.name,
                "link": model.links()[c.link].name,
                "point": c.point.coords.as_slice(),
                "normal": c.normal.as_slice(),
            })
        })
        .collect();
    let modes: BTreeMap<String, Vec<&str>> = ContactMode::ALL
        .iter()
        .map(|&m| {
            (
                format!("{} {}", m.id(), m.name()),
                hand.mode_contacts(m).iter().map(|&k| hand.fingertips()[k].name.as_str()).collect(),
            )
        })
        .collect();
    if as_json {
        let v = json!({
            "hand": hand.name(),
            "description": hand.description(),
            "dof": model.dof(),
            "joints": joints,
            "fingertips": fingertips,
            "modes": modes,
            "scale_ratio": hand.scale_ratio(),
            "links": model.links().len(),
            "spheres": model.spheres().len(),
            "self_pairs": model.self_pairs().len(),
            "surface_points": model.surface_points().len(),
            "surface_pairs": model.surface_pairs().len(),
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!("hand {}  ({})", hand.name(), hand.description().display());
    println!(
        "dof {}  links {}  collision geoms {}  proxy spheres {} ({} pairs)  surface points {} ({} link pairs)  scale ratio {}",
        model.dof(),
        model.links().len(),
        model.geoms().len(),
        model.spheres().len(),
        model.self_pairs().len(),
        model.surface_points().len(),
        model.surface_pairs().len(),
        hand.scale_ratio()
    );
    println!("joints:");
    for (j, joint) in model.joints().iter().enumerate() {
        let limits = joint.limits.map_or("unlimited".to_owned(), |(lo, hi)| format!("[{lo:.4}, {hi:.4}]"));
        let locked = if hand.locked_joints().contains(&j) { "  (locked)" } else { "" };
        println!("  {j:>2} {:<12} {:?} {limits}{locked}", joint.name, joint.kind);
    }
    for c in model.couplings() {
        let names: Vec<&str> = c.joints.iter().map(|&(j, _)| model.joints()[j].name.as_str()).collect();
        println!("coupling {}: {} (range {:?})", c.name, names.join(" + "), c.range);
    }
    println!("fingertips:");
    for c in hand.fingertips() {
        println!(
            "  {:<7} on {:<12} point {:?} normal {:?}",
            c.name,
            model.links()[c.link].name,
            c.point.coords.as_slice(),
            c.normal.as_slice()
        );
    }
    println!("modes:");
    for (m, tips) in &modes {
        println!("  {m}: {}", tips.join(", "));
    }
    Ok(())
}

fn parse_qpos(hand: &Hand, spec: &str) -> anyhow::Result<Vec<f64>> {
    let model = hand.model();
    let q = if let Some(seed) = spec.strip_prefix("random:") {
        let seed: u64 = seed
            .parse()
            .with_context(|| format!("--qpos random:<seed>: `{seed}` is not an unsigned integer"))?;
        model.random_qpos(seed)
    } else {
        serde_json::from_str::<Vec<f64>>(spec).with_context(|| {
            format!("--qpos: `{spec}` is neither random:<seed> nor a JSON array of numbers")
        })?
    };
    model.check_joint_vector(&q)?;
    Ok(q)
}

fn fk(hand: &Hand, qpos: &str, engine: Engine, as_json: bool) -> anyhow::Result<()> {
    let model = hand.model();
    let q = parse_qpos(hand, qpos)?;
    let mut st = model.new_state();
    model.forward(&Isometry3::identity(), &q, &mut st);
    let bodies: Vec<(String, [f64; 7])> = match engine {
        Engine::Rust => model
            .links()
            .iter()
            .zip(st.link_poses())
            .map(|(l, p)| (l.name.clone(), pose_to_xyzq(p)))
            .collect(),
        Engine::Mujoco => {
            if hand.description().extension().is_some_and(|e| e.eq_ignore_ascii_case("urdf")) {
                bail!("--engine mujoco needs an MJCF description");
            }
            MujocoKinematics::load(hand.description())?
                .body_poses(&q)?
                .iter()
                .map(|(n, p)| (n.clone(), pose_to_xyzq(p)))
                .collect()
        }
    };
    let mut frames = ContactFrames::new(hand.fingertips().len(), model.dof());
    model.contact_frames(&st, hand.fingertips(), &mut frames);
    if as_json {
        let bodies: serde_json::Map<String, Value> = bodies.into_iter().map(|(n, p)| (n, json!(p))).collect();
        let contacts: serde_json::Map<String, Value> = hand
            .fingertips()
            .iter()
            .enumerate()
            .map(|(k, c)| {
                (
                    c.name.clone(),
                    json!({
                        "link": model.links()[c.link].name,
                        "point": frames.points[k].coords.as_slice(),
                        "normal": frames.normals[k].as_slice(),
                    }),
                )
            })
            .collect();
        let v = json!({
            "hand": hand.name(),
            "mjcf": hand.description(),
            "qpos": q,
            "bodies": bodies,
            "contacts": contacts,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!("hand {}  ({})", hand.name(), hand.description().display());
    println!("qpos {q:?}");
    for (n, p) in &bodies {
        println!(
            "  {n:<16} pos [{:+.6}, {:+.6}, {:+.6}]  quat [{:+.6}, {:+.6}, {:+.6}, {:+.6}]",
            p[0], p[1], p[2], p[3], p[4], p[5], p[6]
        );
    }
    for (k, c) in hand.fingertips().iter().enumerate() {
        println!(
            "  contact {:<7} point {:?} normal {:?}",
            c.name,
            frames.points[k].coords.as_slice(),
            frames.normals[k].as_slice()
        );
    }
    Ok(())
}
