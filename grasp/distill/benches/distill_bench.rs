//! The distilled generator's cost on this CPU: a scene's camera cloud (three 48 × 48 depth images
//! ray-cast against the solid, fused, thinned to 1,024 points), one training iteration at the
//! default sizes (16 clouds, 128 grasps; all cores), and one scene's sampling on one thread
//! (availability, 4 modes × 100 draws × 10 DDIM steps, likelihood ranking, the 10 best of each
//! through the regression; target ≤ 200 ms).
//!
//! `cargo bench -p hugs-distill --bench distill_bench`

use std::time::Instant;

#[global_allocator]
static ALLOC: mimalloc::MiMalloc = mimalloc::MiMalloc;

use hugs_distill::data::{DistillSet, GraspTarget, SceneSample};
use hugs_distill::model::{TrainConfig, train};
use hugs_distill::{AVAILABILITY_MODES, camera_cloud};
use hugs_prior::data::pack_pose;
use hugs_schemas::{ContactMode, Real, SceneRow};
use nalgebra::{Matrix3, Vector3};

const JOINTS: usize = 24;

fn dataset(objects: usize) -> (DistillSet, f64) {
    let mut ds = DistillSet {
        source: "bench".into(),
        hands: [
            ("right".to_string(), "shadow-right".to_string()),
            ("left".to_string(), "shadow-left".to_string()),
        ]
        .into(),
        joint_counts: [JOINTS, JOINTS],
        ..DistillSet::default()
    };
    let mut cloud_s = 0.0;
    for (i, o) in hugs_scene::builtin_objects().into_iter().take(objects).enumerate() {
        let Some(solid) = hugs_scene::Solid::convex(&o.mesh) else { continue };
        let lo = o.mesh.vertices.iter().map(|v| v.z).fold(Real::INFINITY, Real::min);
        let placed = solid.map(|p| p - Vector3::new(0.0, 0.0, lo));
        let id = format!("{}/pose000/scale100", o.id);
        let t = Instant::now();
        let cloud = camera_cloud(&placed, &id);
        cloud_s += t.elapsed().as_secs_f64();
        let centroid = cloud.iter().sum::<Vector3<Real>>() / cloud.len() as Real;
        let scene = SceneRow {
            scene_id: id,
            object_id: o.id.clone(),
            mesh_path: String::new(),
            pose_index: 0,
            pose_probability: 1.0,
            position: [0.0; 3],
            quaternion: [1.0, 0.0, 0.0, 0.0],
            half_diagonal: 0.1,
            scale_factor: 1.0,
            mass: 0.1,
            solid: Default::default(),
        };
        let k = ds.scenes.len();
        ds.scenes.push(SceneSample {
            scene,
            cloud: cloud.iter().map(|p| [p.x as f32, p.y as f32, p.z as f32]).collect(),
            centroid,
            available: [true, i % 2 == 0, i % 3 == 0, true],
        });
        for j in 0..8 {
            let mode = AVAILABILITY_MODES[(i + j) % 4];
            let p = Vector3::new(0.01 * j as Real, 0.0, 0.1);
            let left = mode.is_bimanual().then(|| (Matrix3::identity(), -p));
            let pose = pack_pose((&Matrix3::identity(), &p), left.as_ref().map(|(r, p)| (r, p)));
            ds.grasps.push(GraspTarget {
                scene: k,
                mode,
                squeeze: pose,
                pregrasp: pose,
                grasp: pose,
                joints: (0..6 * JOINTS).map(|c| 0.01 * c as f32).collect(),
            });
        }
    }
    let n = ds.scenes.len() as f64;
    (ds, cloud_s / n)
}

fn main() {
    let (ds, cloud_s) = dataset(48);
    println!(
        "{} scenes, {} grasps; camera cloud {:.1} ms per scene; {} threads",
        ds.scenes.len(),
        ds.grasps.len(),
        cloud_s * 1e3,
        rayon::current_num_threads()
    );
    let cfg = TrainConfig { iterations: 11, ..TrainConfig::default() };
    let mut times = Vec::new();
    let mut last = Instant::now();
    let g = train(&ds, &cfg, Vec::new(), None, |_| {
        times.push(last.elapsed().as_secs_f64());
        last = Instant::now();
    })
    .expect("train");
    times.remove(0);
    times.sort_by(f64::total_cmp);
    println!(
        "training: median {:.3} s per iteration ({} clouds, {} grasps): {:.0} s for the default {} iterations",
        times[times.len() / 2],
        cfg.scenes,
        cfg.batch,
        times[times.len() / 2] * TrainConfig::default().iterations as f64,
        TrainConfig::default().iterations
    );
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("pool");
    let modes: Vec<ContactMode> = AVAILABILITY_MODES.to_vec();
    let cloud: Vec<Vector3<Real>> =
        ds.scenes[0].cloud.iter().map(|p| Vector3::new(p[0].into(), p[1].into(), p[2].into())).collect();
    let mut q = Vec::new();
    for k in 0..12u64 {
        let t = Instant::now();
        let drawn = pool
            .install(|| {
                g.availability(&cloud)?;
                g.sample(&cloud, &modes, 100, 10, k)
            })
            .expect("sample");
        q.push(t.elapsed().as_secs_f64() * 1e3);
        assert!(drawn.iter().all(|(_, d)| d.len() == 10));
    }
    q.remove(0);
    q.sort_by(f64::total_cmp);
    println!(
        "one scene's sampling (availability, 4 modes × 100 draws × 10 DDIM steps, ranking, 10 kept each through the regression; 1 thread): median {:.1} ms, max {:.1} ms (target ≤ 200 ms)",
        q[q.len() / 2],
        q[q.len() - 1]
    );
}
