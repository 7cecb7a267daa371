//! Fixtures shared by the lift-test tests and the bench: built-in scenes and optimizer grasps.
#![allow(dead_code, missing_docs)]

use hugs_hand::{Hand, Hands};
use hugs_optim::{AttemptKey, Energy, OptimConfig, SceneGeometry, optimize_attempt};
use hugs_scene::{Mesh, PreparedObject, Solid};
use hugs_schemas::{ContactMode, GraspRow, SceneRow};
use hugs_sim::{ConvexPieces, LiftScene, SimConfig};

pub struct Fixture {
    pub scene: SceneRow,
    pub mesh: Mesh,
    pub solid: Solid,
    pub pieces: ConvexPieces,
}

/// Built-in `object` in its stable pose `pose` at half-diagonal `scale`.
pub fn fixture(object: &str, pose: usize, scale: f64) -> Fixture {
    let obj = hugs_scene::builtin_objects().into_iter().find(|o| o.id == object).expect("built-in object");
    let prepared =
        PreparedObject::new(&obj.id, format!("{object}.obj").into(), obj.mesh, 6).expect("prepared object");
    let sp = &prepared.poses[pose];
    let scene = prepared.scene(pose as u32, sp.probability, &sp.rotation, scale);
    let pieces = ConvexPieces::of(&prepared.solid, Some(prepared.source));
    Fixture { scene, mesh: prepared.mesh, solid: prepared.solid, pieces }
}

impl Fixture {
    pub fn lift(&self, hands: Hands<'_>) -> LiftScene {
        LiftScene::build(hands, &self.scene, &self.pieces, &SimConfig::default()).expect("lift scene")
    }

    /// Optimizer attempts `0..n` of `mode` on this scene, run seed `seed`.
    pub fn optimize(&self, hands: Hands<'_>, mode: ContactMode, seed: u64, n: u32) -> Vec<(GraspRow, bool)> {
        let cfg = OptimConfig::default();
        let geo = SceneGeometry::from_solid(&self.scene, &self.solid, &cfg.grid).expect("geometry");
        let mut energy = Energy::new(&cfg);
        (0..n)
            .map(|attempt| {
                let key = AttemptKey { run_seed: seed, scene_id: geo.scene_id.clone(), attempt };
                let a = optimize_attempt(hands, mode, &geo, &cfg, &key, &mut energy).expect("attempt");
                (a.row, a.converged)
            })
            .collect()
    }
}

pub fn shadow() -> (Hand, Hand) {
    (Hand::shipped("shadow-right").expect("hand"), Hand::shipped("shadow-left").expect("hand"))
}
