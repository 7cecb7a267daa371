//! The learned prior's cost on this CPU: one prior query per scene (encode, 4 modes × 100
//! candidates × 10 DDIM steps, likelihood ranking, farthest-pose selection; target ≤ 50 ms), and
//! the time of one training iteration of each head at the default sizes (batch 256, 1024
//! points), from which the bootstrap prior's training time follows.
//!
//! `cargo bench -p hugs-prior --bench prior_bench [-- <threads>]` (default: all cores for
//! training, one thread for the query, as the factory's prior stage runs it).

use std::time::Instant;

#[global_allocator]
static ALLOC: mimalloc::MiMalloc = mimalloc::MiMalloc;

use hugs_prior::data::{Dataset, GraspSample, PosedObject, pack_pose};
use hugs_prior::learned::{QueryParams, TrainConfig, train};
use hugs_schemas::{ContactMode, Real};
use nalgebra::{Matrix3, Vector3};

fn dataset(objects: usize) -> Dataset {
    let mut ds = Dataset { source: "bench".into(), ..Dataset::default() };
    for (i, o) in hugs_scene::builtin_objects().into_iter().take(objects).enumerate() {
        let mut pts = hugs_scene::sample_surface(&o.mesh, hugs_scene::POINT_CLOUD_SIZE, i as u64);
        hugs_scene::centre(&mut pts);
        ds.objects.push(PosedObject {
            id: o.id.clone(),
            object: o.id,
            half_diagonal: 0.1,
            points: pts.iter().map(|p| [p.x as f32, p.y as f32, p.z as f32]).collect(),
            centroid: [0.0; 3],
            modes: None,
        });
        for k in 0..8 {
            let mode = ContactMode::ALL[(i + k) % 5];
            let p = Vector3::new(0.01 * k as Real, 0.0, 0.1);
            ds.grasps.push(GraspSample {
                object: i,
                mode,
                pose: pack_pose((&Matrix3::identity(), &p), None),
            });
        }
    }
    ds.finish()
}

fn main() {
    let ds = dataset(48);
    println!(
        "{} posed objects, {} grasps; {} threads",
        ds.objects.len(),
        ds.grasps.len(),
        rayon::current_num_threads()
    );
    let only = std::env::var("HUGS_BENCH_HEAD").ok();
    for (head, mode_its, pose_its) in [("mode", 6usize, 0usize), ("pose", 1, 10)] {
        if only.as_deref().is_some_and(|h| h != head) {
            continue;
        }
        let cfg =
            TrainConfig { mode_iterations: mode_its, pose_iterations: pose_its, ..TrainConfig::default() };
        let t = Instant::now();
        let mut times = Vec::new();
        let mut last = Instant::now();
        let (prior, _) = train(&ds, &cfg, None, |l| {
            if l.head == head {
                times.push(last.elapsed().as_secs_f64());
            }
            last = Instant::now();
        })
        .expect("train");
        times.remove(0);
        times.sort_by(f64::total_cmp);
        println!(
            "{head} head: median {:.3} s per iteration (batch {}), {} iterations in {:.1} s",
            times[times.len() / 2],
            cfg.batch,
            mode_its + pose_its,
            t.elapsed().as_secs_f64()
        );
        if head == "pose" {
            let o = &ds.objects[0];
            let pts: Vec<Vector3<Real>> =
                o.points.iter().map(|p| Vector3::new(p[0], p[1], p[2]).cast()).collect();
            let modes = [
                ContactMode::SingleTwo,
                ContactMode::SingleThree,
                ContactMode::SingleFull,
                ContactMode::BothFull,
            ];
            let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("pool");
            let mut q = Vec::new();
            for k in 0..12u64 {
                let t = Instant::now();
                let a = pool
                    .install(|| {
                        prior.query(
                            &pts,
                            1.0,
                            &modes,
                            &modes,
                            &QueryParams { candidates: 100, keep: 20, seed: k },
                        )
                    })
                    .expect("query");
                q.push(t.elapsed().as_secs_f64() * 1e3);
                assert_eq!(a.wrists.len(), 4);
            }
            q.remove(0);
            q.sort_by(f64::total_cmp);
            let t = Instant::now();
            for _ in 0..10 {
                pool.install(|| prior.mode_distribution(&pts, 1.0)).expect("modes");
            }
            println!("  of which the mode head: {:.1} ms", t.elapsed().as_secs_f64() * 100.0);
            let t = Instant::now();
            for _ in 0..10 {
                pool.install(|| prior.candidates(&pts, 1.0, ContactMode::SingleFull, 400, 1)).expect("draw");
            }
            println!("  drawing and scoring 400 candidates: {:.1} ms", t.elapsed().as_secs_f64() * 100.0);
            println!(
                "prior query (4 modes × 100 candidates × 10 DDIM steps + ranking + selection, 1 thread): median {:.1} ms, max {:.1} ms (target ≤ 50 ms)",
                q[q.len() / 2],
                q[q.len() - 1]
            );
        }
    }
}
