//! The learned prior: training ([`train`]), the files it is kept in ([`LearnedPrior::save`],
//! [`LearnedPrior::load`]: `prior.safetensors` + the `prior.json` sidecar), and the query for a
//! scene ([`LearnedPrior::query`]): π(c|o), and per mode N candidate wrists drawn by DDIM, ranked
//! by an approximate likelihood, the better half kept, K chosen by farthest-pose selection.

use std::collections::{BTreeSet, HashMap};
use std::path::Path;
use std::time::Instant;

use candle_core::{D, DType, Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarBuilder, VarMap};
use hugs_schemas::{ContactMode, Real};
use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::PriorError;
use crate::data::{Augment, Dataset, gauss, unpack_hand};
use crate::net::{self, Architecture, MODES, ModeNet, POSE_DIM, PoseNet};

/// Version of the prior's file layout.
pub const PRIOR_FORMAT: u32 = 1;
/// Weights file in a prior directory.
pub const WEIGHTS_FILE: &str = "prior.safetensors";
/// Sidecar file in a prior directory.
pub const SIDECAR_FILE: &str = "prior.json";

fn cerr(e: candle_core::Error) -> PriorError {
    PriorError::Tensor(e.to_string())
}

/// Training settings (docs/design.md §5; the defaults are the paper's).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Network sizes.
    pub arch: Architecture,
    /// Mode-head iterations (the paper: 100).
    pub mode_iterations: usize,
    /// Pose-head iterations (the paper: 7,500).
    pub pose_iterations: usize,
    /// Batch size (posed objects for the mode head, grasps for the pose head).
    pub batch: usize,
    /// Distinct posed objects (clouds through the encoder) per pose-head batch: the batch's
    /// grasps are drawn from the grasps of this many objects, themselves drawn by grasp. The
    /// encoder dominates the cost of an iteration on a CPU.
    pub pose_objects: usize,
    /// Learning rate at the start and at the end of the cosine schedule.
    pub lr: [f64; 2],
    /// AdamW weight decay.
    pub weight_decay: f64,
    /// Augmentation.
    pub augment: Augment,
    /// Points per cloud fed to the encoder.
    pub points: usize,
    /// Seed of initialization, batches and augmentation.
    pub seed: u64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            arch: Architecture::default(),
            mode_iterations: 100,
            pose_iterations: 7500,
            batch: 256,
            pose_objects: 16,
            lr: [1e-3, 1e-4],
            weight_decay: 0.01,
            augment: Augment::default(),
            points: hugs_scene::POINT_CLOUD_SIZE,
            seed: 0,
        }
    }
}

/// What a trained prior knows about itself (the JSON sidecar).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sidecar {
    /// [`PRIOR_FORMAT`].
    pub format: u32,
    /// Network sizes.
    pub arch: Architecture,
    /// Per-dimension RMS of the training poses (the pose head works on pose / rms).
    pub pose_rms: Vec<f32>,
    /// Training settings.
    pub train: TrainConfig,
    /// Where the data came from.
    pub data_source: String,
    /// SHA-256 of the training data ([`Dataset::hash`]).
    pub data_sha256: String,
    /// The objects trained on (split units).
    pub train_objects: Vec<String>,
    /// The split that held objects out, if any.
    pub split: Option<String>,
    /// Posed objects and grasps trained on.
    pub counts: [usize; 2],
    /// Final (mean of the last 10 %) mode and pose losses.
    pub final_loss: [f32; 2],
    /// Training time, seconds.
    pub train_seconds: f64,
    /// SHA-256 of `prior.safetensors`.
    pub weights_sha256: String,
}

/// One line of the training log.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LossLine {
    /// `mode` or `pose`.
    pub head: &'static str,
    /// Iteration.
    pub iteration: usize,
    /// Loss.
    pub loss: f32,
    /// Learning rate.
    pub lr: f64,
    /// Point clouds through the encoder in this iteration's batch.
    pub clouds: usize,
}

/// A trained prior, ready to query.
pub struct LearnedPrior {
    /// The sidecar.
    pub sidecar: Sidecar,
    mode: ModeNet,
    pose: PoseNet,
    rms: Tensor,
}

impl std::fmt::Debug for LearnedPrior {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LearnedPrior").field("sidecar", &self.sidecar).finish_non_exhaustive()
    }
}

/// The cosine learning-rate decay from `lr[0]` at iteration 0 to `lr[1]` at iteration `n`.
pub fn cosine_lr(lr: [f64; 2], it: usize, n: usize) -> f64 {
    let x = it as f64 / n.max(1) as f64;
    lr[1] + 0.5 * (lr[0] - lr[1]) * (1.0 + (std::f64::consts::PI * x).cos())
}

fn batch_clouds(
    ds: &Dataset,
    objects: &[usize],
    cfg: &TrainConfig,
    rng: &mut ChaCha8Rng,
) -> (Vec<f32>, Vec<(nalgebra::Matrix3<f32>, f32)>) {
    let mut flat = Vec::with_capacity(objects.len() * cfg.points * 3);
    let mut sims = Vec::with_capacity(objects.len());
    for &o in objects {
        let pts = &ds.objects[o].points;
        let sub: Vec<[f32; 3]> = if pts.len() == cfg.points {
            pts.clone()
        } else {
            (0..cfg.points).map(|_| pts[rng.random_range(0..pts.len())]).collect()
        };
        let (r, s) = cfg.augment.draw(rng);
        cfg.augment.cloud(&sub, &r, s, rng, &mut flat);
        sims.push((r, s));
    }
    (flat, sims)
}

/// Trains both heads on `ds` (its held-out objects already removed). `log` gets every
/// iteration's loss.
pub fn train(
    ds: &Dataset,
    cfg: &TrainConfig,
    split: Option<String>,
    mut log: impl FnMut(LossLine),
) -> Result<(LearnedPrior, HashMap<String, Tensor>), PriorError> {
    let start = Instant::now();
    let labelled: Vec<(usize, [f32; 5])> = ds.labelled().map(|(i, _, m)| (i, m)).collect();
    if labelled.is_empty() || ds.grasps.is_empty() {
        return Err(PriorError::Empty);
    }
    if cfg.points == 0 || cfg.batch == 0 || cfg.pose_objects == 0 {
        return Err(PriorError::Config("points, batch and pose_objects must be > 0".into()));
    }
    let arch = &cfg.arch;
    if arch.point_widths.contains(&0)
        || [arch.feature, arch.mode_hidden, arch.mode_embedding, arch.denoiser_hidden].contains(&0)
    {
        return Err(PriorError::Config(format!("every network width must be > 0: {arch:?}")));
    }
    let dev = Device::Cpu;
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    // The RMS of every pose dimension.
    let mut rms = [0f64; POSE_DIM];
    for g in &ds.grasps {
        for (k, v) in g.pose.iter().enumerate() {
            rms[k] += f64::from(*v).powi(2);
        }
    }
    let rms: Vec<f32> = rms.iter().map(|s| ((s / ds.grasps.len() as f64).sqrt() as f32).max(1e-3)).collect();
    let rms_t = Tensor::from_vec(rms.clone(), (1, POSE_DIM), &dev).map_err(cerr)?;

    // Mode head.
    let mode_vars = VarMap::new();
    let mode_net =
        ModeNet::new(&cfg.arch, VarBuilder::from_varmap(&mode_vars, DType::F32, &dev)).map_err(cerr)?;
    net::reseed(&mode_vars, cfg.seed ^ 0x6d6f_6465).map_err(cerr)?;
    let params = ParamsAdamW { lr: cfg.lr[0], weight_decay: cfg.weight_decay, ..ParamsAdamW::default() };
    let mut opt = AdamW::new(mode_vars.all_vars(), params.clone()).map_err(cerr)?;
    let mut mode_losses = Vec::new();
    for it in 0..cfg.mode_iterations {
        let lr = cosine_lr(cfg.lr, it, cfg.mode_iterations);
        opt.set_learning_rate(lr);
        // Small demonstration sets: at most four (differently augmented) copies of each posed
        // object per batch.
        let n = cfg.batch.min(labelled.len().max(1) * 4).max(1);
        let pick: Vec<usize> = (0..n).map(|_| rng.random_range(0..labelled.len())).collect();
        let objs: Vec<usize> = pick.iter().map(|&k| labelled[k].0).collect();
        let (flat, _) = batch_clouds(ds, &objs, cfg, &mut rng);
        let x = Tensor::from_vec(flat, (n, cfg.points, 3), &dev).map_err(cerr)?;
        let q: Vec<f32> = pick.iter().flat_map(|&k| labelled[k].1).collect();
        let q = Tensor::from_vec(q, (n, MODES), &dev).map_err(cerr)?;
        let logits = mode_net.forward(&x).map_err(cerr)?;
        let logp = candle_nn::ops::log_softmax(&logits, D::Minus1).map_err(cerr)?;
        let loss = (q * logp)
            .and_then(|t| t.sum(1))
            .and_then(|t| t.mean_all())
            .and_then(|t| t.neg())
            .map_err(cerr)?;
        opt.backward_step(&loss).map_err(cerr)?;
        let l: f32 = loss.to_scalar().map_err(cerr)?;
        mode_losses.push(l);
        log(LossLine { head: "mode", iteration: it, loss: l, lr, clouds: n });
    }

    // Pose head.
    let pose_vars = VarMap::new();
    let pose_net =
        PoseNet::new(&cfg.arch, VarBuilder::from_varmap(&pose_vars, DType::F32, &dev)).map_err(cerr)?;
    net::reseed(&pose_vars, cfg.seed ^ 0x706f_7365).map_err(cerr)?;
    let mut opt = AdamW::new(pose_vars.all_vars(), params).map_err(cerr)?;
    let mut pose_losses = Vec::new();
    let mut by_object: Vec<Vec<usize>> = vec![Vec::new(); ds.objects.len()];
    for (i, g) in ds.grasps.iter().enumerate() {
        by_object[g.object].push(i);
    }
    let want_objects = cfg.pose_objects.min(by_object.iter().filter(|g| !g.is_empty()).count());
    for it in 0..cfg.pose_iterations {
        let lr = cosine_lr(cfg.lr, it, cfg.pose_iterations);
        opt.set_learning_rate(lr);
        let n = cfg.batch;
        let mut chosen = BTreeSet::new();
        while chosen.len() < want_objects {
            chosen.insert(ds.grasps[rng.random_range(0..ds.grasps.len())].object);
        }
        let pool: Vec<usize> = chosen.iter().flat_map(|&o| by_object[o].iter().copied()).collect();
        let grasps: Vec<usize> = (0..n).map(|_| pool[rng.random_range(0..pool.len())]).collect();
        // One augmentation per object in the batch, shared by its grasps.
        let objs: Vec<usize> =
            grasps.iter().map(|&g| ds.grasps[g].object).collect::<BTreeSet<_>>().into_iter().collect();
        let slot: HashMap<usize, usize> = objs.iter().enumerate().map(|(k, &o)| (o, k)).collect();
        let (flat, sims) = batch_clouds(ds, &objs, cfg, &mut rng);
        let x = Tensor::from_vec(flat, (objs.len(), cfg.points, 3), &dev).map_err(cerr)?;
        let feats = pose_net.encode(&x).map_err(cerr)?;
        let idx: Vec<u32> = grasps.iter().map(|&g| slot[&ds.grasps[g].object] as u32).collect();
        let idx = Tensor::from_vec(idx, n, &dev).map_err(cerr)?;
        let feats = feats.index_select(&idx, 0).map_err(cerr)?;
        let modes: Vec<u32> = grasps.iter().map(|&g| ds.grasps[g].mode as u32).collect();
        let modes = Tensor::from_vec(modes, n, &dev).map_err(cerr)?;
        let cond = pose_net.denoiser().condition(&feats, &modes).map_err(cerr)?;
        let x0: Vec<f32> = grasps
            .iter()
            .flat_map(|&g| {
                let gs = &ds.grasps[g];
                let (r, s) = sims[slot[&gs.object]];
                Augment::pose(&gs.pose, &r, s, gs.mode.is_bimanual())
            })
            .collect();
        let x0 =
            Tensor::from_vec(x0, (n, POSE_DIM), &dev).and_then(|t| t.broadcast_div(&rms_t)).map_err(cerr)?;
        let t: Vec<usize> = (0..n).map(|_| rng.random_range(0..net::DIFFUSION_STEPS)).collect();
        let eps: Vec<f32> = (0..n * POSE_DIM).map(|_| gauss(&mut rng) as f32).collect();
        let eps = Tensor::from_vec(eps, (n, POSE_DIM), &dev).map_err(cerr)?;
        let (xt, v) = net::noised(&x0, &eps, &t).map_err(cerr)?;
        let tt = Tensor::from_vec(t.iter().map(|&k| k as f32).collect::<Vec<_>>(), n, &dev).map_err(cerr)?;
        let pred = pose_net.denoiser().velocity(&xt, &tt, &cond).map_err(cerr)?;
        let loss = net::smooth_l1(&pred, &v).map_err(cerr)?;
        opt.backward_step(&loss).map_err(cerr)?;
        let l: f32 = loss.to_scalar().map_err(cerr)?;
        pose_losses.push(l);
        log(LossLine { head: "pose", iteration: it, loss: l, lr, clouds: objs.len() });
    }
    let tail = |v: &[f32]| {
        let k = (v.len() / 10).max(1).min(v.len());
        if v.is_empty() { f32::NAN } else { v[v.len() - k..].iter().sum::<f32>() / k as f32 }
    };
    let mut tensors = HashMap::new();
    for (prefix, vars) in [("mode", &mode_vars), ("pose", &pose_vars)] {
        let data = vars.data().lock().map_err(|_| PriorError::Tensor("variable map poisoned".into()))?;
        for (k, v) in data.iter() {
            tensors.insert(format!("{prefix}.{k}"), v.as_tensor().clone());
        }
    }
    let sidecar = Sidecar {
        format: PRIOR_FORMAT,
        arch: cfg.arch.clone(),
        pose_rms: rms,
        train: cfg.clone(),
        data_source: ds.source.clone(),
        data_sha256: ds.hash(),
        train_objects: ds.object_names(),
        split,
        counts: [labelled.len(), ds.grasps.len()],
        final_loss: [tail(&mode_losses), tail(&pose_losses)],
        train_seconds: start.elapsed().as_secs_f64(),
        weights_sha256: String::new(),
    };
    Ok((LearnedPrior { sidecar, mode: mode_net, pose: pose_net, rms: rms_t }, tensors))
}

/// Saves a trained prior into `dir` (weights, then the sidecar naming their hash).
pub fn save(
    dir: &Path,
    prior: &mut LearnedPrior,
    tensors: &HashMap<String, Tensor>,
) -> Result<(), PriorError> {
    let io = |p: &Path, e: String| PriorError::Parse { path: p.display().to_string(), message: e };
    std::fs::create_dir_all(dir).map_err(|e| io(dir, e.to_string()))?;
    let w = dir.join(WEIGHTS_FILE);
    prior.sidecar.weights_sha256 = net::write_weights(&w, tensors).map_err(|e| io(&w, e))?;
    let s = dir.join(SIDECAR_FILE);
    let text = serde_json::to_string_pretty(&prior.sidecar).map_err(|e| io(&s, e.to_string()))?;
    std::fs::write(&s, text).map_err(|e| io(&s, e.to_string()))
}

/// One retained wrist initialization: the index-MCP frame of each hand relative to the cloud's
/// centroid, in the query's (robot) metres; the left hand only for bimanual modes.
#[derive(Debug, Clone, PartialEq)]
pub struct Wrist {
    /// Right hand: rotation and index-MCP position.
    pub right: (UnitQuaternion<Real>, Vector3<Real>),
    /// Left hand, bimanual modes only.
    pub left: Option<(UnitQuaternion<Real>, Vector3<Real>)>,
    /// Approximate log-likelihood score (higher is more likely; comparable within a query).
    pub score: Real,
}

impl Wrist {
    /// The same wrist with both hands' index-MCP positions moved by `by` (from a query's
    /// centroid-relative frame to the cloud's own: `by` = the centroid the query returned).
    pub fn translated(self, by: &Vector3<Real>) -> Wrist {
        Wrist { right: (self.right.0, self.right.1 + by), left: self.left.map(|l| (l.0, l.1 + by)), ..self }
    }
}

/// Retained wrists, per mode.
pub type ModeWrists = Vec<(ContactMode, Vec<Wrist>)>;

/// What the learned prior says about one scene.
#[derive(Debug, Clone, PartialEq)]
pub struct Answer {
    /// π(c|o) over the allowed modes (renormalized).
    pub modes: Vec<(ContactMode, Real)>,
    /// The retained wrists per mode, for the modes with probability > 0 that were asked for.
    pub wrists: ModeWrists,
    /// The cloud's centroid (the wrists are relative to it).
    pub centroid: Vector3<Real>,
}

/// How a query samples wrists.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QueryParams {
    /// Candidates drawn per mode (N).
    pub candidates: usize,
    /// Wrists kept per mode (K) after the better half is kept.
    pub keep: usize,
    /// Seed of the candidates' noise.
    pub seed: u64,
}

impl Default for QueryParams {
    fn default() -> Self {
        QueryParams { candidates: 100, keep: 20, seed: 0 }
    }
}

impl LearnedPrior {
    /// Loads `dir/prior.safetensors` and `dir/prior.json`, checking the weights' hash.
    pub fn load(dir: &Path) -> Result<LearnedPrior, PriorError> {
        let perr = |p: &Path, m: String| PriorError::Parse { path: p.display().to_string(), message: m };
        let s = dir.join(SIDECAR_FILE);
        let text = std::fs::read_to_string(&s)
            .map_err(|e| perr(&s, format!("{e} (is this a directory written by `hugs prior train`?)")))?;
        let sidecar: Sidecar = serde_json::from_str(&text).map_err(|e| perr(&s, e.to_string()))?;
        if sidecar.format != PRIOR_FORMAT {
            return Err(perr(
                &s,
                format!("prior format {} (this build reads {PRIOR_FORMAT})", sidecar.format),
            ));
        }
        if sidecar.pose_rms.len() != POSE_DIM || sidecar.pose_rms.iter().any(|v| !(v.is_finite() && *v > 0.0))
        {
            return Err(perr(&s, format!("pose_rms must be {POSE_DIM} positive numbers")));
        }
        let w = dir.join(WEIGHTS_FILE);
        let tensors = net::read_weights(&w, &sidecar.weights_sha256).map_err(|e| perr(&w, e))?;
        let dev = Device::Cpu;
        let vb = VarBuilder::from_tensors(tensors, DType::F32, &dev);
        let mode = ModeNet::new(&sidecar.arch, vb.pp("mode")).map_err(|e| perr(&w, e.to_string()))?;
        let pose = PoseNet::new(&sidecar.arch, vb.pp("pose")).map_err(|e| perr(&w, e.to_string()))?;
        let rms = Tensor::from_vec(sidecar.pose_rms.clone(), (1, POSE_DIM), &dev).map_err(cerr)?;
        Ok(LearnedPrior { sidecar, mode, pose, rms })
    }

    fn cloud(points: &[Vector3<Real>], scale_ratio: Real) -> Result<(Tensor, Vector3<Real>), PriorError> {
        if points.is_empty() || !(scale_ratio.is_finite() && scale_ratio > 0.0) {
            return Err(PriorError::Config("a query needs points and a positive scale ratio".into()));
        }
        let c = points.iter().sum::<Vector3<Real>>() / points.len() as Real;
        let flat: Vec<f32> = points
            .iter()
            .flat_map(|p| ((p - c) / scale_ratio).iter().map(|v| *v as f32).collect::<Vec<_>>())
            .collect();
        Ok((Tensor::from_vec(flat, (1, points.len(), 3), &Device::Cpu).map_err(cerr)?, c))
    }

    /// π(c|o) of a cloud (robot metres, any frame origin) over all five modes.
    pub fn mode_distribution(
        &self,
        points: &[Vector3<Real>],
        scale_ratio: Real,
    ) -> Result<[Real; MODES], PriorError> {
        let (x, _) = Self::cloud(points, scale_ratio)?;
        let p = candle_nn::ops::softmax(&self.mode.forward(&x).map_err(cerr)?, D::Minus1).map_err(cerr)?;
        let v: Vec<f32> = p.flatten_all().and_then(|t| t.to_vec1()).map_err(cerr)?;
        Ok(std::array::from_fn(|i| Real::from(v[i])))
    }

    /// Queries the prior for a scene's cloud `points` (world frame, robot metres): the mode
    /// distribution over `allowed`, and wrists for the modes in `sample` (those of them with
    /// probability > 0). The cloud is divided by `scale_ratio` (centred first); the wrists come
    /// back multiplied by it.
    pub fn query(
        &self,
        points: &[Vector3<Real>],
        scale_ratio: Real,
        allowed: &[ContactMode],
        sample: &[ContactMode],
        params: &QueryParams,
    ) -> Result<Answer, PriorError> {
        let modes = self.modes(points, scale_ratio, allowed)?;
        let wanted: Vec<ContactMode> =
            sample.iter().copied().filter(|m| modes.iter().any(|(k, p)| k == m && *p > 0.0)).collect();
        let (wrists, centroid) = self.wrists(points, scale_ratio, &wanted, params)?;
        Ok(Answer { modes, wrists, centroid })
    }

    /// π(c|o) of a cloud over `allowed`, renormalized (all zeros if the allowed modes have none).
    pub fn modes(
        &self,
        points: &[Vector3<Real>],
        scale_ratio: Real,
        allowed: &[ContactMode],
    ) -> Result<Vec<(ContactMode, Real)>, PriorError> {
        let all = self.mode_distribution(points, scale_ratio)?;
        let total: Real = allowed.iter().map(|&m| all[m as usize]).sum();
        Ok(allowed.iter().map(|&m| (m, if total > 0.0 { all[m as usize] / total } else { 0.0 })).collect())
    }

    /// The retained wrists of each mode of `sample` for a cloud (world frame, robot metres;
    /// the wrists relative to the returned centroid): N candidates, the better half by score,
    /// K by farthest-pose selection.
    pub fn wrists(
        &self,
        points: &[Vector3<Real>],
        scale_ratio: Real,
        sample: &[ContactMode],
        params: &QueryParams,
    ) -> Result<(ModeWrists, Vector3<Real>), PriorError> {
        let (x, centroid) = Self::cloud(points, scale_ratio)?;
        let n = params.candidates.max(1);
        let mut wrists = Vec::new();
        if !sample.is_empty() {
            let drawn = self.draw(&x, sample, n, params.seed)?;
            for (k, &m) in sample.iter().enumerate() {
                let mut order: Vec<usize> = (k * n..(k + 1) * n).collect();
                order.sort_by(|&a, &b| drawn.score[b].total_cmp(&drawn.score[a]).then(a.cmp(&b)));
                order.truncate(n.div_ceil(2));
                let chosen = farthest(&order, &drawn.normed, params.keep);
                wrists.push((m, chosen.into_iter().map(|i| drawn.wrist(i, m, scale_ratio)).collect()));
            }
        }
        Ok((wrists, centroid))
    }

    /// `n` wrist candidates of mode `mode` for a cloud (robot metres), as drawn, unranked.
    pub fn candidates(
        &self,
        points: &[Vector3<Real>],
        scale_ratio: Real,
        mode: ContactMode,
        n: usize,
        seed: u64,
    ) -> Result<Vec<Wrist>, PriorError> {
        let (x, _) = Self::cloud(points, scale_ratio)?;
        let drawn = self.draw(&x, &[mode], n, seed)?;
        Ok((0..n).map(|i| drawn.wrist(i, mode, scale_ratio)).collect())
    }

    /// Draws `n` candidates for each of `modes` (rows mode-major) and scores them.
    fn draw(&self, x: &Tensor, modes: &[ContactMode], n: usize, seed: u64) -> Result<Drawn, PriorError> {
        let dev = Device::Cpu;
        let feat = self.pose.encode(x).map_err(cerr)?;
        let rows = modes.len() * n;
        // The condition of each mode once, then one copy per candidate row.
        let feats = feat
            .broadcast_as((modes.len(), feat.dim(1).map_err(cerr)?))
            .and_then(|t| t.contiguous())
            .map_err(cerr)?;
        let ids =
            Tensor::from_vec(modes.iter().map(|&m| m as u32).collect(), modes.len(), &dev).map_err(cerr)?;
        let per_mode = self.pose.denoiser().condition(&feats, &ids).map_err(cerr)?;
        let rep: Vec<u32> = (0..modes.len() as u32).flat_map(|k| std::iter::repeat_n(k, n)).collect();
        let cond =
            per_mode.index_select(&Tensor::from_vec(rep, rows, &dev).map_err(cerr)?, 0).map_err(cerr)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let noise: Vec<f32> = (0..rows * POSE_DIM).map(|_| gauss(&mut rng) as f32).collect();
        let xt = Tensor::from_vec(noise, (rows, POSE_DIM), &dev).map_err(cerr)?;
        let x0 = net::ddim(self.pose.denoiser(), &cond, xt).map_err(cerr)?;
        let score = self.pose.denoiser().score(&x0, &cond, || gauss(&mut rng) as f32).map_err(cerr)?;
        let raw = x0.broadcast_mul(&self.rms).and_then(|t| t.to_vec2()).map_err(cerr)?;
        let normed = x0.to_vec2().map_err(cerr)?;
        Ok(Drawn { raw, normed, score })
    }
}

/// Candidates as drawn: poses in human metres, normalized poses, scores.
struct Drawn {
    raw: Vec<Vec<f32>>,
    normed: Vec<Vec<f32>>,
    score: Vec<f32>,
}

impl Drawn {
    fn wrist(&self, i: usize, mode: ContactMode, scale_ratio: Real) -> Wrist {
        let v: [f32; POSE_DIM] = self.raw[i].clone().try_into().unwrap_or([0.0; POSE_DIM]);
        let (rr, pr) = unpack_hand(&v, 0);
        let left = mode.is_bimanual().then(|| {
            let (rl, pl) = unpack_hand(&v, 1);
            (rl, pl * scale_ratio)
        });
        Wrist { right: (rr, pr * scale_ratio), left, score: Real::from(self.score[i]) }
    }
}

/// Farthest-point selection of `k` of `order` (best first) in the rows of `x`: starts from the
/// best, then repeatedly adds the row farthest from those chosen.
fn farthest(order: &[usize], x: &[Vec<f32>], k: usize) -> Vec<usize> {
    let mut chosen = Vec::with_capacity(k);
    if order.is_empty() || k == 0 {
        return chosen;
    }
    chosen.push(order[0]);
    let d = |a: usize, b: usize| x[a].iter().zip(&x[b]).map(|(p, q)| (p - q) * (p - q)).sum::<f32>();
    let mut near: Vec<f32> = order.iter().map(|&i| d(i, order[0])).collect();
    while chosen.len() < k.min(order.len()) {
        let (j, _) =
            near.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1).then(b.0.cmp(&a.0))).expect("non-empty");
        let pick = order[j];
        chosen.push(pick);
        for (m, &i) in order.iter().enumerate() {
            near[m] = near[m].min(d(i, pick));
        }
    }
    chosen
}
