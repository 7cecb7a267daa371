//! The generator's networks, their training, their files and sampling (docs/design.md §10).
//!
//! - The prior's point encoder ([`hugs_prior::net::Encoder`]) reads the centred camera cloud into
//!   one feature, shared by every head.
//! - Availability: a two-layer MLP, four logits, an independent sigmoid (binary cross-entropy)
//!   for each of the [`AVAILABILITY_MODES`](crate::AVAILABILITY_MODES): a scene can afford several
//!   modes or none.
//! - Pose: the prior's mode-conditioned [`Denoiser`] over the squeeze's 24-d bimanual wrist pose
//!   (index-MCP frames; 9-D rotation and position per hand, divided by the training poses' RMS),
//!   cosine schedule, velocity prediction, SmoothL1; sampled by DDIM and ranked by the same
//!   approximate likelihood as the prior's candidates.
//! - Regression: an MLP from (feature, mode embedding, that pose) to the pregrasp's and the
//!   grasp's wrist poses (as offsets from the squeeze's, over their RMS) and the pregrasp, grasp and
//!   squeeze joints (standardized per joint; a one-hand grasp's left joints are masked). Trained
//!   on the data's squeeze pose with a little noise, sampled on the diffusion's.
//!
//! One objective, the weighted sum of the five terms, AdamW with cosine learning-rate decay.
//! Files: `distill.safetensors` and the `distill.json` sidecar (sizes, normalization, settings,
//! data hash, split, losses, the weights' SHA-256).

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::Path;
use std::time::Instant;

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{AdamW, Linear, Optimizer, ParamsAdamW, VarBuilder, VarMap};
use hugs_prior::data::{Augment, gauss, unpack_hand};
use hugs_prior::learned::cosine_lr;
use hugs_prior::net::{self, Denoiser, Encoder, POSE_DIM, mish};
use hugs_schemas::{ContactMode, Real};
use nalgebra::{Isometry3, Translation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::data::DistillSet;
use crate::{AVAILABILITY_MODES, DistillError, cerr};

/// Version of a model directory's layout.
pub const FORMAT: u32 = 1;
/// Weights file in a model directory.
pub const WEIGHTS_FILE: &str = "distill.safetensors";
/// Sidecar file in a model directory.
pub const SIDECAR_FILE: &str = "distill.json";
/// The loss terms, in [`LossLine::terms`] order.
pub const TERMS: [&str; 5] = ["availability", "diffusion", "pregrasp", "grasp", "joints"];

/// Sizes of the networks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Architecture {
    /// The encoder's and the denoiser's sizes, as the prior's (`mode_hidden` is the availability
    /// head's hidden width).
    pub net: net::Architecture,
    /// Hidden width of the regression MLP.
    pub regress_hidden: usize,
}

impl Default for Architecture {
    fn default() -> Self {
        Architecture { net: net::Architecture::default(), regress_hidden: 256 }
    }
}

/// Weights of the five loss terms.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossWeights {
    /// Availability (binary cross-entropy).
    pub availability: f64,
    /// The squeeze pose's diffusion (SmoothL1 of the velocity).
    pub diffusion: f64,
    /// The pregrasp wrists (SmoothL1).
    pub pregrasp: f64,
    /// The grasp wrists (SmoothL1).
    pub grasp: f64,
    /// The three joint vectors (SmoothL1).
    pub joints: f64,
}

impl Default for LossWeights {
    fn default() -> Self {
        LossWeights { availability: 1.0, diffusion: 1.0, pregrasp: 0.5, grasp: 0.5, joints: 1.0 }
    }
}

/// Training settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Network sizes.
    pub arch: Architecture,
    /// Iterations.
    pub iterations: usize,
    /// Scene clouds through the encoder per iteration: half drawn by scene (availability sees
    /// the negatives), half by validated grasp.
    pub scenes: usize,
    /// Grasps per iteration, drawn from those of the batch's scenes.
    pub batch: usize,
    /// Learning rate at the start and at the end of the cosine decay.
    pub lr: [f64; 2],
    /// AdamW weight decay.
    pub weight_decay: f64,
    /// Loss weights.
    pub weights: LossWeights,
    /// Standard deviation of the noise on the regression's input pose (normalized units).
    pub regress_noise: f64,
    /// Augmentation of a scene and its grasps (a turn about the vertical, point noise and dropout;
    /// the cameras' geometry fixes the scale and the tilt).
    pub augment: Augment,
    /// Seed of initialization, batches, noise and augmentation.
    pub seed: u64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            arch: Architecture::default(),
            iterations: 3000,
            scenes: 16,
            batch: 128,
            lr: [1e-3, 1e-5],
            weight_decay: 0.01,
            weights: LossWeights::default(),
            regress_noise: 0.05,
            augment: Augment { tilt_deg: 0.0, scale: [1.0, 1.0], ..Augment::default() },
            seed: 0,
        }
    }
}

/// What the networks' outputs are divided by (from the training data).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Normalizer {
    /// Per-dimension RMS of the squeeze poses (24).
    pub pose_rms: Vec<f32>,
    /// Per-dimension RMS of pregrasp − squeeze (24), then grasp − squeeze (24).
    pub offset_rms: Vec<f32>,
    /// Mean of every joint column (pregrasp, grasp, squeeze; right then left each).
    pub joint_mean: Vec<f32>,
    /// Standard deviation of every joint column.
    pub joint_std: Vec<f32>,
}

/// What a trained generator knows about itself (the JSON sidecar).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sidecar {
    /// [`FORMAT`].
    pub format: u32,
    /// Network sizes.
    pub arch: Architecture,
    /// Hand per side, as the training runs name them.
    pub hands: BTreeMap<String, String>,
    /// Joints of the right and the left hand.
    pub joint_counts: [usize; 2],
    /// Normalization.
    pub norm: Normalizer,
    /// Training settings.
    pub train: TrainConfig,
    /// Where the data came from.
    pub data_source: String,
    /// SHA-256 of the training data ([`DistillSet::hash`]).
    pub data_sha256: String,
    /// The objects trained on.
    pub train_objects: Vec<String>,
    /// The objects the split held out.
    pub held_out: Vec<String>,
    /// The split file, if any.
    pub split: Option<String>,
    /// Scenes and validated grasps trained on.
    pub counts: [usize; 2],
    /// Mean of the last 10 % of each term ([`TERMS`]).
    pub final_loss: [f32; 5],
    /// Training time, seconds.
    pub train_seconds: f64,
    /// SHA-256 of `distill.safetensors`.
    pub weights_sha256: String,
}

/// One line of the training log.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LossLine {
    /// Iteration.
    pub iteration: usize,
    /// The weighted sum.
    pub total: f32,
    /// Each term ([`TERMS`]), unweighted.
    pub terms: [f32; 5],
    /// Learning rate.
    pub lr: f64,
}

struct Nets {
    encoder: Encoder,
    avail: [Linear; 2],
    denoiser: Denoiser,
    regress: [Linear; 3],
}

impl Nets {
    fn new(arch: &Architecture, joint_width: usize, vb: VarBuilder) -> candle_core::Result<Nets> {
        let n = &arch.net;
        let h = arch.regress_hidden;
        let input = n.feature + n.mode_embedding + POSE_DIM;
        Ok(Nets {
            encoder: Encoder::new(n, vb.pp("encoder"))?,
            avail: [
                candle_nn::linear(n.feature, n.mode_hidden, vb.pp("availability.hidden"))?,
                candle_nn::linear(n.mode_hidden, AVAILABILITY_MODES.len(), vb.pp("availability.logits"))?,
            ],
            denoiser: Denoiser::new(n, vb.pp("pose"))?,
            regress: [
                candle_nn::linear(input, h, vb.pp("regress.in"))?,
                candle_nn::linear(h, h, vb.pp("regress.block"))?,
                candle_nn::linear(h, 2 * POSE_DIM + joint_width, vb.pp("regress.out"))?,
            ],
        })
    }

    fn availability(&self, feats: &Tensor) -> candle_core::Result<Tensor> {
        self.avail[1].forward(&self.avail[0].forward(feats)?.relu()?)
    }

    /// [M, 48 + joints]: normalized pregrasp and grasp offsets, standardized joints.
    fn regress(&self, feats: &Tensor, modes: &Tensor, pose: &Tensor) -> candle_core::Result<Tensor> {
        let x = Tensor::cat(&[feats, &self.denoiser.embed(modes)?, pose], 1)?;
        let h = mish(&self.regress[0].forward(&x)?)?;
        let h = (&h + mish(&self.regress[1].forward(&h)?)?)?;
        self.regress[2].forward(&h)
    }
}

/// A trained generator.
pub struct Generator {
    /// The sidecar.
    pub sidecar: Sidecar,
    nets: Nets,
    tensors: HashMap<String, Tensor>,
}

impl std::fmt::Debug for Generator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Generator").field("sidecar", &self.sidecar).finish_non_exhaustive()
    }
}

/// One hand of a sampled grasp: index-MCP frames in the table frame and the joints.
#[derive(Debug, Clone, PartialEq)]
pub struct HandSample {
    /// The pregrasp's frame.
    pub pregrasp: Isometry3<Real>,
    /// The grasp's.
    pub grasp: Isometry3<Real>,
    /// The squeeze's.
    pub squeeze: Isometry3<Real>,
    /// Joints of the pregrasp, the grasp and the squeeze (as regressed; not yet made feasible).
    pub qpos: [Vec<Real>; 3],
}

/// One sampled grasp.
#[derive(Debug, Clone, PartialEq)]
pub struct Sampled {
    /// Approximate log-likelihood (higher is more likely; comparable within a mode's samples).
    pub score: Real,
    /// The right hand.
    pub right: HandSample,
    /// The left hand, bimanual modes only.
    pub left: Option<HandSample>,
}

fn normalizer(ds: &DistillSet) -> Normalizer {
    let n = ds.grasps.len().max(1) as f64;
    let rms = |f: &dyn Fn(&crate::GraspTarget, usize) -> f32, floor: f32| -> Vec<f32> {
        (0..POSE_DIM)
            .map(|k| {
                let s: f64 = ds.grasps.iter().map(|g| f64::from(f(g, k)).powi(2)).sum();
                ((s / n).sqrt() as f32).max(floor)
            })
            .collect()
    };
    let pose_rms = rms(&|g, k| g.squeeze[k], 1e-3);
    let mut offset_rms = rms(&|g, k| g.pregrasp[k] - g.squeeze[k], 1e-4);
    offset_rms.extend(rms(&|g, k| g.grasp[k] - g.squeeze[k], 1e-4));
    let [nr, nl] = ds.joint_counts;
    let (mut joint_mean, mut joint_std) = (Vec::new(), Vec::new());
    for col in 0..ds.joint_width() {
        let left = col % (nr + nl) >= nr;
        let vals: Vec<f64> = ds
            .grasps
            .iter()
            .filter(|g| !left || g.mode.is_bimanual())
            .map(|g| f64::from(g.joints[col]))
            .collect();
        if vals.is_empty() {
            joint_mean.push(0.0);
            joint_std.push(1.0);
            continue;
        }
        let m = vals.iter().sum::<f64>() / vals.len() as f64;
        let v = vals.iter().map(|x| (x - m).powi(2)).sum::<f64>() / vals.len() as f64;
        joint_mean.push(m as f32);
        joint_std.push((v.sqrt() as f32).max(1e-3));
    }
    Normalizer { pose_rms, offset_rms, joint_mean, joint_std }
}

/// Binary cross-entropy of `logits` against 0/1 `labels`, averaged, in the stable form
/// max(x, 0) − x y + ln(1 + e^−|x|).
fn bce(logits: &Tensor, labels: &Tensor) -> candle_core::Result<Tensor> {
    let soft = ((logits.abs()?.neg()?.exp()? + 1.0)?).log()?;
    ((logits.relu()? - (logits * labels)?)? + soft)?.mean_all()
}

/// The index-MCP frames of a packed 24-d pose (`hands` of them) as isometries, moved by `by`.
pub(crate) fn frames(v: &[f32; POSE_DIM], hands: usize, by: &Vector3<Real>) -> Vec<Isometry3<Real>> {
    (0..hands)
        .map(|h| {
            let (r, p) = unpack_hand(v, h);
            Isometry3::from_parts(Translation3::from(p + by), r)
        })
        .collect()
}

/// Trains the generator on `ds` (its held-out objects already removed). `log` gets every
/// iteration's losses.
pub fn train(
    ds: &DistillSet,
    cfg: &TrainConfig,
    held_out: Vec<String>,
    split: Option<String>,
    mut log: impl FnMut(LossLine),
) -> Result<Generator, DistillError> {
    let start = Instant::now();
    if ds.scenes.is_empty() {
        return Err(DistillError::Data { origin: ds.source.clone(), message: "no scene to train on".into() });
    }
    if ds.grasps.is_empty() {
        return Err(DistillError::Data {
            origin: ds.source.clone(),
            message: "no validated grasp to train on (of the modes the generator scores)".into(),
        });
    }
    let a = &cfg.arch;
    if cfg.scenes < 2 || cfg.batch == 0 || cfg.iterations == 0 {
        return Err(DistillError::Config("iterations and batch must be > 0, scenes ≥ 2".into()));
    }
    if a.net.point_widths.contains(&0)
        || [a.net.feature, a.net.mode_hidden, a.net.mode_embedding, a.net.denoiser_hidden, a.regress_hidden]
            .contains(&0)
    {
        return Err(DistillError::Config(format!("every network width must be > 0: {a:?}")));
    }
    let dev = Device::Cpu;
    let width = ds.joint_width();
    let norm = normalizer(ds);
    let row = |v: &[f32]| Tensor::from_vec(v.to_vec(), (1, v.len()), &dev).map_err(cerr);
    let (pose_rms, pre_rms, grasp_rms) =
        (row(&norm.pose_rms)?, row(&norm.offset_rms[..POSE_DIM])?, row(&norm.offset_rms[POSE_DIM..])?);
    let (joint_mean, joint_std) = (row(&norm.joint_mean)?, row(&norm.joint_std)?);

    let vars = VarMap::new();
    let nets = Nets::new(a, width, VarBuilder::from_varmap(&vars, DType::F32, &dev)).map_err(cerr)?;
    net::reseed(&vars, cfg.seed ^ 0x6469_7374).map_err(cerr)?;
    let params = ParamsAdamW { lr: cfg.lr[0], weight_decay: cfg.weight_decay, ..ParamsAdamW::default() };
    let mut opt = AdamW::new(vars.all_vars(), params).map_err(cerr)?;
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut by_scene: Vec<Vec<usize>> = vec![Vec::new(); ds.scenes.len()];
    for (i, g) in ds.grasps.iter().enumerate() {
        by_scene[g.scene].push(i);
    }
    let points = ds.scenes[0].cloud.len();
    let [nr, nl] = ds.joint_counts;
    let mut history: Vec<[f32; 5]> = Vec::with_capacity(cfg.iterations);
    for it in 0..cfg.iterations {
        let lr = cosine_lr(cfg.lr, it, cfg.iterations);
        opt.set_learning_rate(lr);
        // The batch's scenes: half by scene, half by grasp (their grasps are the pose batch's).
        let half = cfg.scenes / 2;
        let mut slots: Vec<usize> =
            (0..cfg.scenes - half).map(|_| rng.random_range(0..ds.scenes.len())).collect();
        let by_grasp: Vec<usize> =
            (0..half).map(|_| ds.grasps[rng.random_range(0..ds.grasps.len())].scene).collect();
        let first_slot = slots.len();
        slots.extend(&by_grasp);
        let mut flat = Vec::with_capacity(slots.len() * points * 3);
        let mut turns = Vec::with_capacity(slots.len());
        let mut labels = Vec::with_capacity(slots.len() * 4);
        for &s in &slots {
            let sc = &ds.scenes[s];
            let c = sc.centroid.map(|v| v as f32);
            let centred: Vec<[f32; 3]> =
                sc.cloud.iter().map(|p| [p[0] - c.x, p[1] - c.y, p[2] - c.z]).collect();
            let (r, scale) = cfg.augment.draw(&mut rng);
            cfg.augment.cloud(&centred, &r, scale, &mut rng, &mut flat);
            turns.push((r, scale));
            labels.extend(sc.available.map(|a| if a { 1f32 } else { 0.0 }));
        }
        let x = Tensor::from_vec(flat, (slots.len(), points, 3), &dev).map_err(cerr)?;
        let feats = nets.encoder.forward(&x).map_err(cerr)?;
        let labels = Tensor::from_vec(labels, (slots.len(), 4), &dev).map_err(cerr)?;
        let l_avail = bce(&nets.availability(&feats).map_err(cerr)?, &labels).map_err(cerr)?;

        // The pose batch: grasps of the by-grasp scenes, each with its scene's slot.
        let mut slot_of: HashMap<usize, usize> = HashMap::new();
        for (k, &s) in by_grasp.iter().enumerate() {
            slot_of.entry(s).or_insert(first_slot + k);
        }
        let pool: Vec<usize> = slot_of
            .keys()
            .flat_map(|&s| by_scene[s].iter().copied())
            .collect::<BTreeSet<_>>()
            .into_iter()
            .collect();
        let picks: Vec<usize> = (0..cfg.batch).map(|_| pool[rng.random_range(0..pool.len())]).collect();
        let n = picks.len();
        let (mut x0, mut pre, mut grasp, mut joints, mut mask, mut idx, mut modes) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for &p in &picks {
            let g = &ds.grasps[p];
            let slot = slot_of[&g.scene];
            let (r, scale) = turns[slot];
            let bi = g.mode.is_bimanual();
            let sq = Augment::pose(&g.squeeze, &r, scale, bi);
            let pg = Augment::pose(&g.pregrasp, &r, scale, bi);
            let gr = Augment::pose(&g.grasp, &r, scale, bi);
            x0.extend_from_slice(&sq);
            pre.extend(pg.iter().zip(&sq).map(|(a, b)| a - b));
            grasp.extend(gr.iter().zip(&sq).map(|(a, b)| a - b));
            joints.extend_from_slice(&g.joints);
            mask.extend((0..width).map(|col| if bi || col % (nr + nl) < nr { 1f32 } else { 0.0 }));
            idx.push(slot as u32);
            modes.push(g.mode as u32);
        }
        let t2 = |v: Vec<f32>, w: usize| Tensor::from_vec(v, (n, w), &dev).map_err(cerr);
        let x0 = t2(x0, POSE_DIM)?.broadcast_div(&pose_rms).map_err(cerr)?;
        let pre = t2(pre, POSE_DIM)?.broadcast_div(&pre_rms).map_err(cerr)?;
        let grasp = t2(grasp, POSE_DIM)?.broadcast_div(&grasp_rms).map_err(cerr)?;
        let mask = t2(mask, width)?;
        let joints = t2(joints, width)?
            .broadcast_sub(&joint_mean)
            .and_then(|t| t.broadcast_div(&joint_std))
            .and_then(|t| t * &mask)
            .map_err(cerr)?;
        let feats_g = feats.index_select(&Tensor::from_vec(idx, n, &dev).map_err(cerr)?, 0).map_err(cerr)?;
        let modes = Tensor::from_vec(modes, n, &dev).map_err(cerr)?;
        // Diffusion.
        let t: Vec<usize> = (0..n).map(|_| rng.random_range(0..net::DIFFUSION_STEPS)).collect();
        let eps: Vec<f32> = (0..n * POSE_DIM).map(|_| gauss(&mut rng) as f32).collect();
        let (xt, v) = net::noised(&x0, &t2(eps, POSE_DIM)?, &t).map_err(cerr)?;
        let tt = Tensor::from_vec(t.iter().map(|&k| k as f32).collect::<Vec<_>>(), n, &dev).map_err(cerr)?;
        let cond = nets.denoiser.condition(&feats_g, &modes).map_err(cerr)?;
        let l_diff =
            net::smooth_l1(&nets.denoiser.velocity(&xt, &tt, &cond).map_err(cerr)?, &v).map_err(cerr)?;
        // Regression from a slightly noised squeeze pose.
        let jitter: Vec<f32> =
            (0..n * POSE_DIM).map(|_| (gauss(&mut rng) * cfg.regress_noise) as f32).collect();
        let input = (&x0 + t2(jitter, POSE_DIM)?).map_err(cerr)?;
        let out = nets.regress(&feats_g, &modes, &input).map_err(cerr)?;
        let part = |from: usize, len: usize| out.narrow(1, from, len).map_err(cerr);
        let l_pre = net::smooth_l1(&part(0, POSE_DIM)?, &pre).map_err(cerr)?;
        let l_grasp = net::smooth_l1(&part(POSE_DIM, POSE_DIM)?, &grasp).map_err(cerr)?;
        let l_joints =
            net::smooth_l1(&(part(2 * POSE_DIM, width)? * &mask).map_err(cerr)?, &joints).map_err(cerr)?;
        let w = &cfg.weights;
        let terms = [l_avail, l_diff, l_pre, l_grasp, l_joints];
        let mut total = (&terms[0] * w.availability).map_err(cerr)?;
        for (term, weight) in terms.iter().skip(1).zip([w.diffusion, w.pregrasp, w.grasp, w.joints]) {
            total = (total + (term * weight).map_err(cerr)?).map_err(cerr)?;
        }
        opt.backward_step(&total).map_err(cerr)?;
        let mut values = [0f32; 5];
        for (v, t) in values.iter_mut().zip(&terms) {
            *v = t.to_scalar().map_err(cerr)?;
        }
        history.push(values);
        log(LossLine { iteration: it, total: total.to_scalar().map_err(cerr)?, terms: values, lr });
    }
    let k = (history.len() / 10).max(1);
    let tail = history[history.len() - k..].iter().fold([0f32; 5], |mut acc, v| {
        acc.iter_mut().zip(v).for_each(|(a, b)| *a += b / k as f32);
        acc
    });
    let tensors: HashMap<String, Tensor> = {
        let data = vars.data().lock().map_err(|_| DistillError::Tensor("variable map poisoned".into()))?;
        data.iter().map(|(k, v)| (k.clone(), v.as_tensor().clone())).collect()
    };
    let sidecar = Sidecar {
        format: FORMAT,
        arch: cfg.arch.clone(),
        hands: ds.hands.clone(),
        joint_counts: ds.joint_counts,
        norm,
        train: cfg.clone(),
        data_source: ds.source.clone(),
        data_sha256: ds.hash(),
        train_objects: ds.objects(),
        held_out,
        split,
        counts: [ds.scenes.len(), ds.grasps.len()],
        final_loss: tail,
        train_seconds: start.elapsed().as_secs_f64(),
        weights_sha256: String::new(),
    };
    Ok(Generator { sidecar, nets, tensors })
}

impl Generator {
    /// Saves the weights and then the sidecar naming their hash into `dir`.
    pub fn save(&mut self, dir: &Path) -> Result<(), DistillError> {
        let io = |p: &Path, e: String| DistillError::File { path: p.display().to_string(), message: e };
        std::fs::create_dir_all(dir).map_err(|e| io(dir, e.to_string()))?;
        let w = dir.join(WEIGHTS_FILE);
        self.sidecar.weights_sha256 = net::write_weights(&w, &self.tensors).map_err(|e| io(&w, e))?;
        let s = dir.join(SIDECAR_FILE);
        let text = serde_json::to_string_pretty(&self.sidecar).map_err(|e| io(&s, e.to_string()))?;
        std::fs::write(&s, text).map_err(|e| io(&s, e.to_string()))
    }

    /// Loads a model directory, checking the format, the normalization's sizes and the weights'
    /// hash.
    pub fn load(dir: &Path) -> Result<Generator, DistillError> {
        let err = |p: &Path, m: String| DistillError::File { path: p.display().to_string(), message: m };
        let s = dir.join(SIDECAR_FILE);
        let text = std::fs::read_to_string(&s)
            .map_err(|e| err(&s, format!("{e} (is this a directory written by `hugs distill train`?)")))?;
        let sidecar: Sidecar = serde_json::from_str(&text).map_err(|e| err(&s, e.to_string()))?;
        if sidecar.format != FORMAT {
            return Err(err(&s, format!("format {} (this build reads {FORMAT})", sidecar.format)));
        }
        let width = 3 * (sidecar.joint_counts[0] + sidecar.joint_counts[1]);
        let n = &sidecar.norm;
        let positive = |v: &[f32]| v.iter().all(|x| x.is_finite() && *x > 0.0);
        if n.pose_rms.len() != POSE_DIM
            || n.offset_rms.len() != 2 * POSE_DIM
            || n.joint_mean.len() != width
            || n.joint_std.len() != width
            || !positive(&n.pose_rms)
            || !positive(&n.offset_rms)
            || !positive(&n.joint_std)
            || n.joint_mean.iter().any(|x| !x.is_finite())
        {
            return Err(err(
                &s,
                format!(
                    "`norm` must hold {POSE_DIM} and {} positive RMS values and {width} joint means and positive deviations",
                    2 * POSE_DIM
                ),
            ));
        }
        let w = dir.join(WEIGHTS_FILE);
        let tensors = net::read_weights(&w, &sidecar.weights_sha256).map_err(|e| err(&w, e))?;
        let dev = Device::Cpu;
        let vb = VarBuilder::from_tensors(tensors.clone(), DType::F32, &dev);
        let nets = Nets::new(&sidecar.arch, width, vb).map_err(|e| err(&w, e.to_string()))?;
        Ok(Generator { sidecar, nets, tensors })
    }

    /// Whether the generator can sample `mode` (a bimanual mode needs a left hand).
    pub fn can_sample(&self, mode: ContactMode) -> bool {
        AVAILABILITY_MODES.contains(&mode) && (!mode.is_bimanual() || self.sidecar.joint_counts[1] > 0)
    }

    fn encode(&self, cloud: &[Vector3<Real>]) -> Result<(Tensor, Vector3<Real>), DistillError> {
        if cloud.is_empty() {
            return Err(DistillError::Config("an empty cloud".into()));
        }
        let c = cloud.iter().sum::<Vector3<Real>>() / cloud.len() as Real;
        let flat: Vec<f32> =
            cloud.iter().flat_map(|p| (p - c).iter().map(|v| *v as f32).collect::<Vec<_>>()).collect();
        let x = Tensor::from_vec(flat, (1, cloud.len(), 3), &Device::Cpu).map_err(cerr)?;
        Ok((self.nets.encoder.forward(&x).map_err(cerr)?, c))
    }

    /// The availability score (sigmoid) of each of the [`AVAILABILITY_MODES`] for a camera cloud
    /// (table frame).
    pub fn availability(&self, cloud: &[Vector3<Real>]) -> Result<[Real; 4], DistillError> {
        let (f, _) = self.encode(cloud)?;
        let v: Vec<f32> = self
            .nets
            .availability(&f)
            .and_then(|t| t.flatten_all())
            .and_then(|t| t.to_vec1())
            .map_err(cerr)?;
        Ok(std::array::from_fn(|k| 1.0 / (1.0 + (-Real::from(v[k])).exp())))
    }

    /// For each of `modes`, `n` grasps drawn for a camera cloud (table frame; the grasps in it
    /// too), the `keep` most likely first. The same cloud, modes, `n` and seed give the same
    /// grasps.
    pub fn sample(
        &self,
        cloud: &[Vector3<Real>],
        modes: &[ContactMode],
        n: usize,
        keep: usize,
        seed: u64,
    ) -> Result<Vec<(ContactMode, Vec<Sampled>)>, DistillError> {
        if let Some(m) = modes.iter().find(|m| !self.can_sample(**m)) {
            return Err(DistillError::Config(format!(
                "this generator cannot sample {m} (its hands: {:?})",
                self.sidecar.hands
            )));
        }
        let (feat, c) = self.encode(cloud)?;
        let n = n.max(1);
        let rows = modes.len() * n;
        let dev = Device::Cpu;
        if rows == 0 {
            return Ok(Vec::new());
        }
        let mode_ids: Vec<u32> = modes.iter().flat_map(|&m| std::iter::repeat_n(m as u32, n)).collect();
        let mode_ids = Tensor::from_vec(mode_ids, rows, &dev).map_err(cerr)?;
        let feats = feat
            .broadcast_as((rows, feat.dim(1).map_err(cerr)?))
            .and_then(|t| t.contiguous())
            .map_err(cerr)?;
        let cond = self.nets.denoiser.condition(&feats, &mode_ids).map_err(cerr)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let noise: Vec<f32> = (0..rows * POSE_DIM).map(|_| gauss(&mut rng) as f32).collect();
        let xt = Tensor::from_vec(noise, (rows, POSE_DIM), &dev).map_err(cerr)?;
        let x0 = net::ddim(&self.nets.denoiser, &cond, xt).map_err(cerr)?;
        let score = self.nets.denoiser.score(&x0, &cond, || gauss(&mut rng) as f32).map_err(cerr)?;
        // The kept rows of each mode, best first, through the regression.
        let mut kept = Vec::new();
        for k in 0..modes.len() {
            let mut order: Vec<usize> = (k * n..(k + 1) * n).collect();
            order.sort_by(|&a, &b| score[b].total_cmp(&score[a]).then(a.cmp(&b)));
            order.truncate(keep.min(n));
            kept.extend(order);
        }
        if kept.is_empty() {
            return Ok(modes.iter().map(|&m| (m, Vec::new())).collect());
        }
        let idx = Tensor::from_vec(kept.iter().map(|&i| i as u32).collect::<Vec<_>>(), kept.len(), &dev)
            .map_err(cerr)?;
        let x0k = x0.index_select(&idx, 0).map_err(cerr)?;
        let out = self
            .nets
            .regress(
                &feats.index_select(&idx, 0).map_err(cerr)?,
                &mode_ids.index_select(&idx, 0).map_err(cerr)?,
                &x0k,
            )
            .map_err(cerr)?;
        let norm = &self.sidecar.norm;
        let x0k: Vec<Vec<f32>> = x0k.to_vec2().map_err(cerr)?;
        let out: Vec<Vec<f32>> = out.to_vec2().map_err(cerr)?;
        let [nr, nl] = self.sidecar.joint_counts;
        let mut result: Vec<(ContactMode, Vec<Sampled>)> = modes.iter().map(|&m| (m, Vec::new())).collect();
        for (j, &i) in kept.iter().enumerate() {
            let k = i / n;
            let mode = modes[k];
            let hands = if mode.is_bimanual() { 2 } else { 1 };
            let sq: [f32; POSE_DIM] = std::array::from_fn(|d| x0k[j][d] * norm.pose_rms[d]);
            let pre: [f32; POSE_DIM] = std::array::from_fn(|d| sq[d] + out[j][d] * norm.offset_rms[d]);
            let gr: [f32; POSE_DIM] =
                std::array::from_fn(|d| sq[d] + out[j][POSE_DIM + d] * norm.offset_rms[POSE_DIM + d]);
            let q: Vec<Real> = (0..3 * (nr + nl))
                .map(|col| {
                    Real::from(out[j][2 * POSE_DIM + col] * norm.joint_std[col] + norm.joint_mean[col])
                })
                .collect();
            let stage = |s: usize, h: usize| -> Vec<Real> {
                let o = s * (nr + nl) + if h == 0 { 0 } else { nr };
                q[o..o + if h == 0 { nr } else { nl }].to_vec()
            };
            let (sqf, pref, grf) = (frames(&sq, hands, &c), frames(&pre, hands, &c), frames(&gr, hands, &c));
            let hand = |h: usize| HandSample {
                pregrasp: pref[h],
                grasp: grf[h],
                squeeze: sqf[h],
                qpos: [stage(0, h), stage(1, h), stage(2, h)],
            };
            result[k].1.push(Sampled {
                score: Real::from(score[i]),
                right: hand(0),
                left: mode.is_bimanual().then(|| hand(1)),
            });
        }
        Ok(result)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::{GraspTarget, SceneSample};
    use hugs_prior::data::pack_pose;
    use nalgebra::Matrix3;

    /// Six boxes of growing size: the small ones afford Single-Two and Single-Three, the large
    /// ones Both-Full; two grasps of each available mode, joints of two 3-joint hands.
    fn tiny_set() -> DistillSet {
        let mut ds = DistillSet {
            source: "test".into(),
            hands: [("right".to_string(), "r".to_string()), ("left".to_string(), "l".to_string())].into(),
            joint_counts: [3, 3],
            ..DistillSet::default()
        };
        for k in 0..6 {
            let a = 0.03 + 0.04 * k as Real;
            let solid = hugs_scene::Solid::convex(&hugs_scene::cuboid(a, 0.6 * a, 0.5 * a))
                .expect("box")
                .map(|p| p + Vector3::new(0.0, 0.0, 0.25 * a));
            let id = format!("box{k}/pose000/scale{k:03}");
            let cloud = crate::camera_cloud(&solid, &id);
            let centroid = cloud.iter().sum::<Vector3<Real>>() / cloud.len() as Real;
            let modes: Vec<ContactMode> = if k < 3 {
                vec![ContactMode::SingleTwo, ContactMode::SingleThree]
            } else {
                vec![ContactMode::BothFull]
            };
            let scene = hugs_schemas::SceneRow {
                scene_id: id,
                object_id: format!("box{k}"),
                mesh_path: String::new(),
                pose_index: 0,
                pose_probability: 1.0,
                position: [0.0; 3],
                quaternion: [1.0, 0.0, 0.0, 0.0],
                half_diagonal: a,
                scale_factor: 1.0,
                mass: 0.1,
                solid: Default::default(),
            };
            ds.scenes.push(SceneSample {
                scene,
                cloud: cloud.iter().map(|p| [p.x as f32, p.y as f32, p.z as f32]).collect(),
                centroid,
                available: crate::AVAILABILITY_MODES.map(|m| modes.contains(&m)),
            });
            for (j, &mode) in modes.iter().enumerate() {
                for i in 0..2 {
                    let p = Vector3::new(0.05 + 0.01 * i as Real, 0.02 * j as Real, 0.03);
                    let left = mode.is_bimanual().then(|| (Matrix3::identity(), -p));
                    let pose = |d: Real| {
                        let q = p + Vector3::new(d, 0.0, 0.0);
                        pack_pose((&Matrix3::identity(), &q), left.as_ref().map(|(r, p)| (r, p)))
                    };
                    let joints = (0..18).map(|c| 0.1 * (c % 6) as f32 + 0.05 * i as f32).collect();
                    ds.grasps.push(GraspTarget {
                        scene: k,
                        mode,
                        squeeze: pose(0.0),
                        pregrasp: pose(0.01),
                        grasp: pose(0.0),
                        joints,
                    });
                }
            }
        }
        ds
    }

    fn tiny_config(iterations: usize) -> TrainConfig {
        TrainConfig {
            arch: Architecture {
                net: net::Architecture {
                    point_widths: vec![16, 32],
                    feature: 64,
                    mode_hidden: 32,
                    mode_embedding: 16,
                    denoiser_hidden: 32,
                    denoiser_blocks: 1,
                },
                regress_hidden: 32,
            },
            iterations,
            scenes: 6,
            batch: 16,
            lr: [3e-3, 1e-4],
            ..TrainConfig::default()
        }
    }

    fn cloud(ds: &DistillSet, k: usize) -> Vec<Vector3<Real>> {
        ds.scenes[k].cloud.iter().map(|p| Vector3::new(p[0].into(), p[1].into(), p[2].into())).collect()
    }

    #[test]
    fn training_lowers_the_loss_and_sampling_has_its_shapes_and_seed() {
        let ds = tiny_set();
        let mut lines = Vec::new();
        let g = train(&ds, &tiny_config(120), Vec::new(), None, |l| lines.push(l)).expect("train");
        assert_eq!(lines.len(), 120);
        let mean = |v: &[LossLine]| v.iter().map(|l| l.total).sum::<f32>() / v.len() as f32;
        let (first, last) = (mean(&lines[..12]), mean(&lines[108..]));
        assert!(last < 0.7 * first, "loss {first} → {last}");
        assert!(lines.iter().all(|l| l.terms.iter().all(|t| t.is_finite() && *t >= 0.0)));
        assert_eq!(g.sidecar.counts, [6, 18]);
        assert_eq!(g.sidecar.norm.joint_mean.len(), 18);

        let c = cloud(&ds, 4);
        let a = g.availability(&c).expect("availability");
        assert!(a.iter().all(|s| (0.0..=1.0).contains(s)));
        let modes = [ContactMode::SingleTwo, ContactMode::BothFull];
        let s = g.sample(&c, &modes, 20, 5, 7).expect("sample");
        assert_eq!(
            s.iter().map(|(m, v)| (*m, v.len())).collect::<Vec<_>>(),
            vec![(modes[0], 5), (modes[1], 5)]
        );
        for (m, v) in &s {
            assert!(v.windows(2).all(|w| w[0].score >= w[1].score), "best first");
            for x in v {
                assert_eq!(x.left.is_some(), m.is_bimanual());
                assert!(x.right.qpos.iter().all(|q| q.len() == 3));
                assert!(x.right.squeeze.translation.vector.iter().all(|v| v.is_finite()));
            }
        }
        assert_eq!(s, g.sample(&c, &modes, 20, 5, 7).expect("again"), "the same seed draws the same");
        assert_ne!(s, g.sample(&c, &modes, 20, 5, 8).expect("other seed"));
        // A generator without a left hand refuses bimanual modes.
        let mut one = tiny_set();
        one.hands.remove("left");
        one.joint_counts = [3, 0];
        one.grasps.retain(|g| !g.mode.is_bimanual());
        for g in &mut one.grasps {
            g.joints = [0..3, 6..9, 12..15].into_iter().flat_map(|r| g.joints[r].to_vec()).collect();
        }
        let g1 = train(&one, &tiny_config(2), Vec::new(), None, |_| {}).expect("train one hand");
        assert!(!g1.can_sample(ContactMode::BothFull));
        assert!(g1.sample(&c, &[ContactMode::BothFull], 4, 2, 0).is_err());
    }

    #[test]
    fn a_saved_generator_loads_as_it_was_and_a_changed_one_is_refused() {
        let ds = tiny_set();
        let mut g = train(&ds, &tiny_config(5), vec!["box9".into()], Some("split.txt".into()), |_| {})
            .expect("train");
        let dir = tempfile::tempdir().expect("tempdir");
        g.save(dir.path()).expect("save");
        let back = Generator::load(dir.path()).expect("load");
        assert_eq!(back.sidecar, g.sidecar);
        let c = cloud(&ds, 1);
        assert_eq!(back.availability(&c).expect("a"), g.availability(&c).expect("a"));
        let modes = [ContactMode::SingleThree];
        assert_eq!(back.sample(&c, &modes, 8, 3, 1).expect("s"), g.sample(&c, &modes, 8, 3, 1).expect("s"));
        // Saved again, the weights are the same bytes.
        let again = tempfile::tempdir().expect("tempdir");
        let mut b = back;
        b.save(again.path()).expect("save again");
        let read = |d: &Path| std::fs::read(d.join(WEIGHTS_FILE)).expect("weights");
        assert_eq!(read(dir.path()), read(again.path()));
        // A changed weights file, another format, a wrong normalization: refused, naming why.
        let w = dir.path().join(WEIGHTS_FILE);
        let mut bytes = read(dir.path());
        let last = bytes.len() - 1;
        bytes[last] ^= 1;
        std::fs::write(&w, &bytes).expect("write");
        let e = Generator::load(dir.path()).expect_err("changed weights").to_string();
        assert!(e.contains("sha256") && e.contains(WEIGHTS_FILE), "{e}");
        let s = dir.path().join(SIDECAR_FILE);
        let text = std::fs::read_to_string(&s).expect("sidecar");
        std::fs::write(&s, text.replace("\"format\": 1", "\"format\": 9")).expect("write");
        let e = Generator::load(dir.path()).expect_err("format").to_string();
        assert!(e.contains("format 9"), "{e}");
        let mut sc: Sidecar = serde_json::from_str(&text).expect("parse");
        sc.norm.joint_std.pop();
        std::fs::write(&s, serde_json::to_string(&sc).expect("json")).expect("write");
        let e = Generator::load(dir.path()).expect_err("norm").to_string();
        assert!(e.contains("norm"), "{e}");
    }

    #[test]
    fn a_target_as_a_sample_is_the_target() {
        let ds = tiny_set();
        for g in &ds.grasps {
            let c = ds.scenes[g.scene].centroid;
            let s = g.as_sample(&c, ds.joint_counts);
            assert_eq!(s.left.is_some(), g.mode.is_bimanual());
            let back = |f: fn(&HandSample) -> Isometry3<Real>| {
                let r = f(&s.right);
                let l = s.left.as_ref().map(f);
                let rel = |m: &Isometry3<Real>| {
                    (m.rotation.to_rotation_matrix().into_inner(), m.translation.vector - c)
                };
                let (rr, rp) = rel(&r);
                let l = l.as_ref().map(rel);
                pack_pose((&rr, &rp), l.as_ref().map(|(a, b)| (a, b)))
            };
            for (got, want) in [(back(|h| h.squeeze), g.squeeze), (back(|h| h.pregrasp), g.pregrasp)] {
                assert!(got.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-6), "{got:?} {want:?}");
            }
            assert_eq!(s.right.qpos[1].len(), 3);
            assert!((s.right.qpos[2][1] - Real::from(g.joints[13])).abs() < 1e-12);
        }
    }
}
