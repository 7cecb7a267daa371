//! The learned prior's networks (docs/design.md §5), in candle on the CPU.
//!
//! - [`Encoder`]: a PointNet-style point encoder in place of the paper's MinkowskiEngine sparse
//!   convolution (no sparse-convolution library runs in Rust on a CPU): a shared per-point MLP
//!   3 → 32 → 64 → 128, max pooling over the points, and a linear map to the 1024-d object
//!   feature. Max pooling is order-invariant and ignores duplicated points, which is how the
//!   point dropout of the augmentation is implemented.
//! - [`ModeNet`]: encoder + two-layer MLP (1024 → 256 → 5) → softmax = π(c|o).
//! - [`PoseNet`]: encoder + [`Denoiser`], whose learned 128-d mode embedding and the feature are
//!   the 1152-d condition of a Mish MLP denoiser over the 24-d pose, velocity prediction on a
//!   cosine schedule with [`DIFFUSION_STEPS`] steps; sampled with a deterministic DDIM of
//!   [`DDIM_STEPS`] steps.
//!
//! The two networks are trained separately, as in the paper (the mode head converges faster and
//! overfits more easily), each with its own encoder.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{D, Device, Module, Result, Tensor};
use candle_nn::{Embedding, Linear, VarBuilder, VarMap};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// Contact modes the mode head scores (all five of [`hugs_schemas::ContactMode::ALL`]).
pub const MODES: usize = 5;
/// The pose vector: [R_r (9), p_r (3), R_l (9), p_l (3)].
pub const POSE_DIM: usize = 24;
/// Diffusion training steps.
pub const DIFFUSION_STEPS: usize = 128;
/// Deterministic DDIM sampling steps.
pub const DDIM_STEPS: usize = 10;
/// Width of the sinusoidal timestep embedding.
const TIME_DIM: usize = 64;

/// Sizes of the networks (kept in the prior's JSON sidecar).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Architecture {
    /// Widths of the per-point MLP.
    pub point_widths: Vec<usize>,
    /// Object feature size.
    pub feature: usize,
    /// Hidden width of the mode head.
    pub mode_hidden: usize,
    /// Mode embedding size.
    pub mode_embedding: usize,
    /// Hidden width of the denoiser.
    pub denoiser_hidden: usize,
    /// Residual Mish blocks of the denoiser after its input layer.
    pub denoiser_blocks: usize,
}

impl Default for Architecture {
    fn default() -> Self {
        Architecture {
            point_widths: vec![32, 64, 128],
            feature: 1024,
            mode_hidden: 256,
            mode_embedding: 128,
            denoiser_hidden: 128,
            denoiser_blocks: 3,
        }
    }
}

/// Mish, x · tanh(softplus(x)), with one exponential an element: tanh(ln(1 + eˣ)) = n / (n + 2)
/// with n = eˣ (eˣ + 2). The exponent is clamped so that neither value nor gradient overflows
/// (the factor is 1 in f32 from x = 20 on). Transcendentals dominate the denoiser's cost on a
/// CPU: this form is three times cheaper than exp, log and tanh (see the prior bench).
pub fn mish(x: &Tensor) -> Result<Tensor> {
    let e = x.clamp(-30f32, 20f32)?.exp()?;
    let n = (&e * (&e + 2.0)?)?;
    x * (&n / (&n + 2.0)?)?
}

/// The point encoder: [B, N, 3] → [B, feature].
#[derive(Debug, Clone)]
pub struct Encoder {
    layers: Vec<Linear>,
    out: Linear,
}

impl Encoder {
    /// Creates (or loads, through `vb`) the encoder.
    pub fn new(arch: &Architecture, vb: VarBuilder) -> Result<Self> {
        let mut layers = Vec::new();
        let mut width = 3;
        for (i, &w) in arch.point_widths.iter().enumerate() {
            layers.push(candle_nn::linear(width, w, vb.pp(format!("point{i}")))?);
            width = w;
        }
        let out = candle_nn::linear(width, arch.feature, vb.pp("out"))?;
        Ok(Encoder { layers, out })
    }

    /// Encodes a batch of clouds [B, N, 3].
    pub fn forward(&self, points: &Tensor) -> Result<Tensor> {
        let (b, n, k) = points.dims3()?;
        let ones = Tensor::ones((b * n, 1), points.dtype(), points.device())?;
        let mut h = points.reshape((b * n, k))?;
        for l in &self.layers {
            h = per_point(l, &h, &ones)?.relu()?;
        }
        self.out.forward(&h.reshape((b, n, ()))?.max(D::Minus2)?)
    }
}

/// `l` applied to every row of `x` [M, in], with the bias added as `ones` [M, 1] × bias: the
/// same values as [`Linear::forward`], but the bias's gradient is then one matrix product
/// instead of candle's single-threaded strided sum over the M rows, which took a third of a
/// training iteration (the prior bench times an iteration of each head).
fn per_point(l: &Linear, x: &Tensor, ones: &Tensor) -> Result<Tensor> {
    let y = x.matmul(&l.weight().t()?)?;
    match l.bias() {
        Some(b) => y + ones.matmul(&b.unsqueeze(0)?)?,
        None => Ok(y),
    }
}

/// π(c|o): encoder + two-layer MLP.
#[derive(Debug, Clone)]
pub struct ModeNet {
    encoder: Encoder,
    hidden: Linear,
    logits: Linear,
}

impl ModeNet {
    /// Creates (or loads) the mode network.
    pub fn new(arch: &Architecture, vb: VarBuilder) -> Result<Self> {
        Ok(ModeNet {
            encoder: Encoder::new(arch, vb.pp("encoder"))?,
            hidden: candle_nn::linear(arch.feature, arch.mode_hidden, vb.pp("hidden"))?,
            logits: candle_nn::linear(arch.mode_hidden, MODES, vb.pp("logits"))?,
        })
    }

    /// Mode logits [B, 5] of clouds [B, N, 3].
    pub fn forward(&self, points: &Tensor) -> Result<Tensor> {
        let f = self.encoder.forward(points)?;
        self.logits.forward(&self.hidden.forward(&f)?.relu()?)
    }
}

/// π(T0|c,o): encoder and [`Denoiser`].
#[derive(Debug, Clone)]
pub struct PoseNet {
    encoder: Encoder,
    denoiser: Denoiser,
}

impl PoseNet {
    /// Creates (or loads) the pose network.
    pub fn new(arch: &Architecture, vb: VarBuilder) -> Result<Self> {
        Ok(PoseNet { encoder: Encoder::new(arch, vb.pp("encoder"))?, denoiser: Denoiser::new(arch, vb)? })
    }

    /// Object features [B, feature] of clouds [B, N, 3].
    pub fn encode(&self, points: &Tensor) -> Result<Tensor> {
        self.encoder.forward(points)
    }

    /// The denoiser.
    pub fn denoiser(&self) -> &Denoiser {
        &self.denoiser
    }
}

/// The mode-conditioned denoiser of a 24-d pose: a learned mode embedding joins the object
/// feature as the condition of a Mish MLP with residual blocks that predicts the velocity.
#[derive(Debug, Clone)]
pub struct Denoiser {
    modes: Embedding,
    x_in: Linear,
    t_in: Linear,
    c_in: Linear,
    blocks: Vec<Linear>,
    out: Linear,
}

impl Denoiser {
    /// Creates (or loads) the denoiser; its variables are named directly under `vb`.
    pub fn new(arch: &Architecture, vb: VarBuilder) -> Result<Self> {
        let h = arch.denoiser_hidden;
        Ok(Denoiser {
            modes: candle_nn::embedding(MODES, arch.mode_embedding, vb.pp("mode_embedding"))?,
            x_in: candle_nn::linear(POSE_DIM, h, vb.pp("x_in"))?,
            t_in: candle_nn::linear_no_bias(TIME_DIM, h, vb.pp("t_in"))?,
            c_in: candle_nn::linear_no_bias(arch.feature + arch.mode_embedding, h, vb.pp("c_in"))?,
            blocks: (0..arch.denoiser_blocks)
                .map(|i| candle_nn::linear(h, h, vb.pp(format!("block{i}"))))
                .collect::<Result<_>>()?,
            out: candle_nn::linear(h, POSE_DIM, vb.pp("out"))?,
        })
    }

    /// The mode embedding [M, mode_embedding] of mode indices [M] (u32).
    pub fn embed(&self, modes: &Tensor) -> Result<Tensor> {
        self.modes.forward(modes)
    }

    /// The condition's contribution to the denoiser's first layer, [M, hidden], for features
    /// [M, feature] and mode indices [M] (u32). Computed once per query and reused at every step.
    pub fn condition(&self, features: &Tensor, modes: &Tensor) -> Result<Tensor> {
        let cond = Tensor::cat(&[features, &self.modes.forward(modes)?], 1)?;
        self.c_in.forward(&cond)
    }

    /// Predicted velocity [M, 24] of noised poses `x` [M, 24] at timesteps `t` (f32; [M], or
    /// [1] for one timestep shared by every row, as in sampling) under the precomputed condition.
    pub fn velocity(&self, x: &Tensor, t: &Tensor, condition: &Tensor) -> Result<Tensor> {
        let h = self.x_in.forward(x)?.broadcast_add(&self.t_in.forward(&time_embedding(t)?)?)?;
        let mut h = mish(&(h + condition)?)?;
        for b in &self.blocks {
            h = (&h + mish(&b.forward(&h)?)?)?;
        }
        self.out.forward(&h)
    }

    /// Approximate log-likelihood of samples `x0` [M, 24] (normalized) under `condition`: minus
    /// the denoising error of the velocity at four noise levels (the terms of the diffusion
    /// ELBO), with noise from `noise` (one value a call).
    pub fn score(&self, x0: &Tensor, condition: &Tensor, mut noise: impl FnMut() -> f32) -> Result<Vec<f32>> {
        let dev = x0.device().clone();
        let rows = x0.dim(0)?;
        let mut err = Tensor::zeros(rows, x0.dtype(), &dev)?;
        for t in [16usize, 48, 80, 112] {
            let eps: Vec<f32> = (0..rows * POSE_DIM).map(|_| noise()).collect();
            let eps = Tensor::from_vec(eps, (rows, POSE_DIM), &dev)?;
            let (xt, v) = noised(x0, &eps, &vec![t; rows])?;
            let pred = self.velocity(&xt, &Tensor::full(t as f32, 1, &dev)?, condition)?;
            err = (err + (pred - v)?.sqr()?.sum(1)?)?;
        }
        err.neg()?.to_vec1()
    }
}

/// Sinusoidal embedding [M, 64] of timesteps [M] (f32).
fn time_embedding(t: &Tensor) -> Result<Tensor> {
    let half = TIME_DIM / 2;
    let freqs: Vec<f32> = (0..half).map(|i| (-(10_000f32).ln() * i as f32 / half as f32).exp()).collect();
    let freqs = Tensor::from_vec(freqs, (1, half), t.device())?;
    let args = t.unsqueeze(1)?.broadcast_mul(&freqs)?;
    Tensor::cat(&[args.sin()?, args.cos()?], 1)
}

/// The cosine noise schedule (Nichol & Dhariwal): ᾱ_t for t = 0..T−1, ᾱ_t = f(t+1)/f(0) with
/// f(t) = cos²((t/T + s)/(1 + s) · π/2), s = 0.008, each step's β clipped at 0.999.
pub fn alpha_bar() -> Vec<f64> {
    let s = 0.008;
    let f =
        |t: f64| ((t / DIFFUSION_STEPS as f64 + s) / (1.0 + s) * std::f64::consts::FRAC_PI_2).cos().powi(2);
    let mut out = Vec::with_capacity(DIFFUSION_STEPS);
    let mut prev = 1.0;
    for t in 0..DIFFUSION_STEPS {
        let beta = (1.0 - f(t as f64 + 1.0) / f(t as f64)).min(0.999);
        prev *= 1.0 - beta;
        out.push(prev);
    }
    out
}

/// The DDIM timesteps, from the noisiest down to 0.
pub fn ddim_timesteps() -> Vec<usize> {
    (0..DDIM_STEPS).rev().map(|i| i * (DIFFUSION_STEPS - 1) / (DDIM_STEPS - 1)).collect()
}

/// Runs the deterministic DDIM sampler from `x` = x_T [M, 24] under `condition` and returns x̂_0.
pub fn ddim(net: &Denoiser, condition: &Tensor, mut x: Tensor) -> Result<Tensor> {
    let ab = alpha_bar();
    let steps = ddim_timesteps();
    let dev = x.device().clone();
    for (k, &t) in steps.iter().enumerate() {
        let tt = Tensor::full(t as f32, 1, &dev)?;
        let v = net.velocity(&x, &tt, condition)?;
        let (a, s) = (ab[t].sqrt(), (1.0 - ab[t]).sqrt());
        let x0 = ((&x * a)? - (&v * s)?)?;
        if k + 1 == steps.len() {
            return Ok(x0);
        }
        let eps = ((&x * s)? + (&v * a)?)?;
        let p = ab[steps[k + 1]];
        x = ((x0 * p.sqrt())? + (eps * (1.0 - p).sqrt())?)?;
    }
    Ok(x)
}

/// Noises clean poses `x0` [M, 24] at timesteps `t` with noise `eps` and returns (x_t, v), the
/// input and the velocity target of the denoiser.
pub fn noised(x0: &Tensor, eps: &Tensor, t: &[usize]) -> Result<(Tensor, Tensor)> {
    let ab = alpha_bar();
    let dev = x0.device();
    let a: Vec<f32> = t.iter().map(|&k| ab[k].sqrt() as f32).collect();
    let s: Vec<f32> = t.iter().map(|&k| (1.0 - ab[k]).sqrt() as f32).collect();
    let a = Tensor::from_vec(a, (t.len(), 1), dev)?;
    let s = Tensor::from_vec(s, (t.len(), 1), dev)?;
    let xt = (x0.broadcast_mul(&a)? + eps.broadcast_mul(&s)?)?;
    let v = (eps.broadcast_mul(&a)? - x0.broadcast_mul(&s)?)?;
    Ok((xt, v))
}

/// Re-initializes every variable from `seed` (candle's CPU initialization is not seedable):
/// weight matrices Kaiming-normal in their fan-in, embeddings standard normal, biases zero.
pub fn reseed(vars: &VarMap, seed: u64) -> Result<()> {
    let data = vars.data().lock().map_err(|_| candle_core::Error::Msg("variable map poisoned".into()))?;
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for name in names {
        let var = &data[name];
        let dims = var.dims().to_vec();
        let n: usize = dims.iter().product();
        let std = if name.ends_with("embeddings") {
            1.0
        } else if dims.len() == 2 {
            (2.0 / dims[1] as f64).sqrt()
        } else {
            0.0
        };
        let v: Vec<f32> = (0..n).map(|_| (crate::data::gauss(&mut rng) * std) as f32).collect();
        var.set(&Tensor::from_vec(v, dims, &Device::Cpu)?)?;
    }
    Ok(())
}

/// Writes `tensors` to `path` as safetensors; returns the file's SHA-256 (hex), which the
/// sidecar written next records.
pub fn write_weights(path: &Path, tensors: &HashMap<String, Tensor>) -> std::result::Result<String, String> {
    candle_core::safetensors::save(tensors, path).map_err(|e| e.to_string())?;
    let bytes = std::fs::read(path).map_err(|e| e.to_string())?;
    Ok(format!("{:x}", Sha256::digest(&bytes)))
}

/// The tensors of the safetensors file at `path`, whose SHA-256 must be `sha256` (the sidecar's):
/// a file changed or replaced since is refused.
pub fn read_weights(path: &Path, sha256: &str) -> std::result::Result<HashMap<String, Tensor>, String> {
    let bytes = std::fs::read(path).map_err(|e| e.to_string())?;
    let sha = format!("{:x}", Sha256::digest(&bytes));
    if sha != sha256 {
        return Err(format!("sha256 {sha} does not match the sidecar's {sha256}"));
    }
    candle_core::safetensors::load_buffer(&bytes, &Device::Cpu).map_err(|e| e.to_string())
}

/// SmoothL1 (β = 1) between two tensors, averaged: 0.5 d² below 1, d − 0.5 above.
pub fn smooth_l1(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    let d = (a - b)?.abs()?;
    let q = d.clamp(0f32, 1f32)?;
    (&q * (&d - (&q * 0.5)?)?)?.mean_all()
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn schedule_and_sampler_are_consistent() {
        let ab = alpha_bar();
        assert_eq!(ab.len(), DIFFUSION_STEPS);
        assert!(ab[0] > 0.99 && ab[DIFFUSION_STEPS - 1] < 1e-3);
        assert!(ab.windows(2).all(|w| w[1] < w[0]));
        let t = ddim_timesteps();
        assert_eq!(t.len(), DDIM_STEPS);
        assert_eq!((t[0], t[DDIM_STEPS - 1]), (DIFFUSION_STEPS - 1, 0));
        // With the exact velocity, x0 = a x_t − s v recovers the clean pose.
        let dev = Device::Cpu;
        let x0 = Tensor::randn(0f32, 1f32, (4, POSE_DIM), &dev).expect("x0");
        let eps = Tensor::randn(0f32, 1f32, (4, POSE_DIM), &dev).expect("eps");
        let (xt, v) = noised(&x0, &eps, &[0, 40, 90, 127]).expect("noised");
        let a: Vec<f32> = [0usize, 40, 90, 127].iter().map(|&k| ab[k].sqrt() as f32).collect();
        let s: Vec<f32> = [0usize, 40, 90, 127].iter().map(|&k| (1.0 - ab[k]).sqrt() as f32).collect();
        let a = Tensor::from_vec(a, (4, 1), &dev).expect("a");
        let s = Tensor::from_vec(s, (4, 1), &dev).expect("s");
        let back = (xt.broadcast_mul(&a).expect("m") - v.broadcast_mul(&s).expect("m")).expect("sub");
        let err: f32 =
            (back - x0).expect("d").abs().expect("abs").max_all().expect("max").to_scalar().expect("s");
        assert!(err < 1e-5, "{err}");
        let m = mish(&Tensor::new(&[-100f32, 0.0, 1.0, 100.0], &dev).expect("t")).expect("mish");
        let m: Vec<f32> = m.to_vec1().expect("v");
        assert!(
            m[0].abs() < 1e-6
                && m[1] == 0.0
                && (m[2] - 0.865_098).abs() < 1e-5
                && (m[3] - 100.0).abs() < 1e-3
        );
    }
}
