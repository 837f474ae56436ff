//! The contextual symbolic policy (CSP): a parameter generator and a path selector, both MLPs of
//! the task latent z, produce the coefficients and the mask of a densely connected symbolic
//! network whose output is the policy's mean; a small neural net gives the exploration noise.
//!
//! As the authors ship it (docs/design.md sections 5.2 and 7 to 9):
//! - three ensembles with one member per action dimension, each `5 -> 64 -> 64 -> out` on a
//!   detached z: `constw` (W weights), `constb` (B biases, never masked), `score` (W logits, last
//!   bias 3, so about 95% of the paths start on);
//! - rollouts (and the critic target) use a Bernoulli mask sampled once per z;
//! - the policy loss uses `sample_num = 2` relaxed gumbel-sigmoid masks per step, soft as the code
//!   ships (`straight_through = true` gives the paper's estimator), with inverse temperature
//!   `1 / tau(t)`, `tau` falling linearly from 1 to 0.03 over `hard_epoch` iterations;
//! - loss terms: `spls * L_select` (hinge of the expected path count over a parabolic target),
//!   `constrain_scale * L_constrain` (logits kept in [-6, 6]), `penalty_scale * L_penalty` (the
//!   safe operators' penalties), `l1_scale * mean|w_g|`; gradient norm clipped at 0.5;
//! - log std from a neural net on `[s, z]` (64 x 3), clamped to [-20, 2]; action `tanh(u)`.
//!
//! The rollout path evaluates the network with csp-core's masked dense evaluation, so the host
//! acts exactly as the exported, compiled policy does on a device. The trainer's forwards run on
//! plain buffers with a hand-written backward (the `rows` module); the tensor forms here
//! ([`TrainPolicy::forward_train`], [`TrainPolicy::forward_target`]) are their tested reference.

mod rows;
pub mod symbolic;

use super::{
    Actor, PolicyKind, PolicyOutput, PolicySizes, RowsForward, TrainPolicy, tanh_gaussian_log_prob,
};
use crate::config::{ConfigError, check};
use crate::nn::rng::{Rng, normals, uniforms};
use crate::nn::{Device, Ensemble, Param, Parameters, Tensor, activation, tensor3, to_vec};
use csp_core::arch::{Arch, ArchKind};
use csp_core::dense::{NetworkParams, evaluate};
use rand::Rng as _;

pub use super::{LOG_STD_MAX, LOG_STD_MIN};
/// The authors' epsilon inside the gumbel-sigmoid logs.
const GUMBEL_EPS: f32 = 1e-20;

/// The logistic function, `1 / (1 + exp(-x))`: the selector's probability of a path.
pub(crate) fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// The selector's log-odds inside the relaxed mask, `log(p + eps) - log(1 - p + eps)`, of a
/// path's probability `p = sigmoid(x)`.
///
/// `1 - p` is formed before `eps` is added, in the authors' order. Where `p` rounds to 1 in
/// `f32` (a logit above about 16.6) that keeps the log-odds finite (46.1) and its slope 0;
/// `(1 + eps) - p` would be 0 there, the log-odds infinite and the slope `0 * inf = NaN`,
/// which reached every network within a step. Elsewhere the two orders give the same bits.
pub(crate) fn relaxed_log_odds(p: f32) -> f32 {
    (p + GUMBEL_EPS).ln() - ((1.0 - p) + GUMBEL_EPS).ln()
}

/// The derivative of [`relaxed_log_odds`]`(sigmoid(x))` in the logit `x`, from `p = sigmoid(x)`.
pub(crate) fn relaxed_log_odds_slope(p: f32) -> f32 {
    p * (1.0 - p) * (1.0 / (p + GUMBEL_EPS) + 1.0 / ((1.0 - p) + GUMBEL_EPS))
}

/// How paths are selected.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Selector {
    /// The paper's path selector: a learned Bernoulli mask per weight.
    Path,
    /// The Figure 6 ablation: no selector; an L1 penalty on the generated weights that rises
    /// linearly to `l1_max_scale` over `hard_epoch` iterations, after which weights below 0.01 in
    /// magnitude are set to zero.
    L1,
}

/// Section `[csp]`: every setting of [`CspPolicy`] (the authors' values by default).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CspConfig {
    /// Symbolic-network layout (`arch0`, `arch1`, or the ablations `dense`, `plain`, `tanh`,
    /// `relu`).
    #[serde(with = "arch_name")]
    pub arch: ArchKind,
    /// Hidden width of the generator and selector MLPs (64).
    pub context_hidden: usize,
    /// Hidden width of the log-std net (64).
    pub std_hidden: usize,
    /// Iteration at which the temperature and the sparsity target stop annealing (25).
    pub hard_epoch: usize,
    /// Final temperature (0.03).
    pub final_temp: f32,
    /// Final expected fraction of active paths (0.002).
    pub target_ratio: f32,
    /// Weight of the selection hinge (0.25).
    pub spls: f32,
    /// Weight of the logit box constraint (0.001).
    pub constrain_scale: f32,
    /// Half-width of the logit box (6, the authors'): logits are held in `[-b, b]`, so a
    /// Bernoulli mask keeps a selected path with probability `sigmoid(b)` and switches a dead
    /// weight on with `sigmoid(-b)` (0.25% at 6: about 1.7 of LunarLander's 691 weights per
    /// action dimension in every sampled mask). At most 15, where `sigmoid` in `f32` still
    /// stays below 1.
    pub logit_bound: f32,
    /// Weight of the operator penalties (1).
    pub penalty_scale: f32,
    /// Weight of the L1 term on the generated weights (0.01).
    pub l1_scale: f32,
    /// Policy gradient-norm clip (0.5).
    pub grad_norm: f32,
    /// Relaxed masks per gradient step (2).
    pub sample_num: usize,
    /// Straight-through hard masks in the policy loss (the paper) instead of soft ones (the code).
    pub straight_through: bool,
    /// Path selector or the L1 ablation.
    pub selector: Selector,
    /// Final L1 scale of the L1 ablation.
    pub l1_max_scale: f32,
}

impl Default for CspConfig {
    /// The authors' settings (their README's launch line).
    fn default() -> Self {
        Self {
            arch: ArchKind::Arranged0,
            context_hidden: 64,
            std_hidden: 64,
            hard_epoch: 25,
            final_temp: 0.03,
            target_ratio: 0.002,
            spls: 0.25,
            constrain_scale: 0.001,
            logit_bound: 6.0,
            penalty_scale: 1.0,
            l1_scale: 0.01,
            grad_norm: 0.5,
            sample_num: 2,
            straight_through: false,
            selector: Selector::Path,
            l1_max_scale: 0.1,
        }
    }
}

impl CspConfig {
    /// A freshly initialised policy of `sizes` (see [`CspPolicy::new`]).
    pub fn init(&self, sizes: PolicySizes, rng: &mut Rng, device: &Device) -> CspPolicy {
        CspPolicy::new(self.clone(), sizes, rng, device)
    }

    /// Checks every value's range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check::positive("csp.hard_epoch", self.hard_epoch)?;
        check::positive("csp.sample_num", self.sample_num)?;
        check::positive("csp.context_hidden", self.context_hidden)?;
        check::positive("csp.std_hidden", self.std_hidden)?;
        let t = self.final_temp;
        check::real("csp.final_temp", t, "in (0, 1]", t > 0.0 && t <= 1.0)?;
        let r = self.target_ratio;
        check::real("csp.target_ratio", r, "in [0, 1]", (0.0..=1.0).contains(&r))?;
        for (key, v) in [
            ("csp.spls", self.spls),
            ("csp.constrain_scale", self.constrain_scale),
            ("csp.penalty_scale", self.penalty_scale),
            ("csp.l1_scale", self.l1_scale),
            ("csp.l1_max_scale", self.l1_max_scale),
        ] {
            check::real(key, v, ">= 0", v >= 0.0)?;
        }
        let b = self.logit_bound;
        check::real("csp.logit_bound", b, "in (0, 15]", b > 0.0 && b <= 15.0)?;
        let g = self.grad_norm;
        check::real("csp.grad_norm", g, "> 0", g > 0.0)
    }
}

/// `ArchKind` by its name in `config.toml` (`arch0`, `arch1`, `dense`, ...).
mod arch_name {
    use csp_core::arch::ArchKind;
    use serde::{Deserialize, Deserializer, Serializer, de::Error};

    pub fn serialize<S: Serializer>(a: &ArchKind, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(a.name())
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<ArchKind, D::Error> {
        let name = String::deserialize(d)?;
        ArchKind::from_name(&name).ok_or_else(|| {
            let valid: Vec<&str> = ArchKind::ALL.iter().map(|k| k.name()).collect();
            D::Error::custom(format!("one of {}", valid.join(", ")))
        })
    }
}

/// `tau(t) = (1 - tau_end) (1 - min(t, H) / H) + tau_end`: 1 at t = 0, `tau_end` from t = H on.
pub fn temperature(t: usize, hard_epoch: usize, tau_end: f32) -> f32 {
    let h = hard_epoch.max(1);
    let frac = t.min(h) as f32 / h as f32;
    (1.0 - tau_end) * (1.0 - frac) + tau_end
}

/// `ratio(t) = r_T + (1 - r_T) (1 - (min(t, H) / H)^2)`: 1 at t = 0, `r_T` from t = H on.
pub fn target_ratio(t: usize, hard_epoch: usize, r_end: f32) -> f32 {
    let h = hard_epoch.max(1);
    let frac = t.min(h) as f32 / h as f32;
    r_end + (1.0 - r_end) * (1.0 - frac * frac)
}

/// One generated policy: per action dimension, W weights, W mask flags and B biases.
#[derive(Clone, Debug, PartialEq)]
pub struct Generated {
    /// Generated weights, `A x W`.
    pub weights: Vec<f32>,
    /// Selection probabilities `sigmoid(logit)`, `A x W` (1 for the L1 ablation).
    pub probs: Vec<f32>,
    /// Biases, `A x B`.
    pub biases: Vec<f32>,
}

/// How a mask is made from selection probabilities.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum MaskMode {
    /// A Bernoulli sample per weight (the authors' rollouts and evaluation).
    Bernoulli,
    /// Keep the weights with probability above 0.5.
    Threshold,
}

/// The CSP policy.
#[derive(Clone, Debug)]
pub struct CspPolicy {
    cfg: CspConfig,
    sizes: PolicySizes,
    arch: Arch,
    constw: Ensemble,
    constb: Ensemble,
    score: Ensemble,
    std_net: Ensemble,
    iteration: usize,
    rollout_z: Vec<f32>,
    rollout: Generated,
    rollout_mask: Vec<bool>,
}

impl CspPolicy {
    /// A freshly initialised policy.
    ///
    /// # Panics
    /// If the observation size does not fit csp-core's capacities (32 values).
    pub fn new(cfg: CspConfig, sizes: PolicySizes, rng: &mut Rng, device: &Device) -> Self {
        let arch = Arch::new(cfg.arch, sizes.obs_dim).expect("observation size fits csp-core");
        let (w, b) = (arch.num_weights(), arch.num_biases());
        let h = cfg.context_hidden;
        let a = sizes.action_dim;
        let l = sizes.latent_dim;
        let constw = Ensemble::new("csp.constw", a, &[l, h, h, w], None, rng, device);
        let constb = Ensemble::new("csp.constb", a, &[l, h, h, b], None, rng, device);
        let score = Ensemble::new("csp.score", a, &[l, h, h, w], Some(3.0), rng, device);
        let sh = cfg.std_hidden;
        let std_net = Ensemble::new(
            "csp.std",
            1,
            &[sizes.obs_dim + l, sh, sh, sh, a],
            None,
            rng,
            device,
        );
        let rollout_z = vec![0.0; l];
        let mut p = Self {
            cfg,
            sizes,
            arch,
            constw,
            constb,
            score,
            std_net,
            iteration: 0,
            rollout_z: rollout_z.clone(),
            rollout: Generated {
                weights: Vec::new(),
                probs: Vec::new(),
                biases: Vec::new(),
            },
            rollout_mask: Vec::new(),
        };
        p.rollout = p.generate(&rollout_z);
        p.rollout_mask = vec![true; a * w];
        p
    }

    /// Replaces the settings that leave the parameters' shapes alone (losses, schedules, clip,
    /// mask sampling), for `csp probe --warm`; refuses a `cfg` of another layout or selector.
    pub fn set_config(&mut self, cfg: CspConfig) -> Result<(), String> {
        let c = &self.cfg;
        if cfg.arch != c.arch
            || cfg.context_hidden != c.context_hidden
            || cfg.std_hidden != c.std_hidden
            || cfg.selector != c.selector
        {
            return Err(
                "csp.arch, csp.context_hidden, csp.std_hidden and csp.selector shape the \
                 trained parameters and cannot change"
                    .into(),
            );
        }
        self.cfg = cfg;
        Ok(())
    }

    /// The configuration.
    pub fn config(&self) -> &CspConfig {
        &self.cfg
    }

    /// The sizes it was built for.
    pub fn sizes(&self) -> PolicySizes {
        self.sizes
    }

    /// The symbolic-network architecture (observation size included).
    pub fn arch(&self) -> &Arch {
        &self.arch
    }

    /// The generator and selector ensembles, one member per action dimension: coefficients
    /// (`constw`), biases (`constb`) and selection logits (`score`).
    pub fn generator_nets(&self) -> [&Ensemble; 3] {
        [&self.constw, &self.constb, &self.score]
    }

    /// Whether the L1 ablation prunes now (from `hard_epoch` on).
    fn l1_pruning(&self) -> bool {
        self.cfg.selector == Selector::L1 && self.iteration >= self.cfg.hard_epoch
    }

    /// The weight of the L1 term now: `l1_scale`, or the L1 ablation's rising scale.
    fn l1_weight(&self) -> f32 {
        match self.cfg.selector {
            Selector::Path => self.cfg.l1_scale,
            Selector::L1 => {
                let h = self.cfg.hard_epoch.max(1);
                self.cfg.l1_max_scale * self.iteration.min(h) as f32 / h as f32
            }
        }
    }

    /// Coefficients and selection probabilities for latent `z` (plain Rust, no tensors).
    pub fn generate(&self, z: &[f32]) -> Generated {
        let mut g = Generated {
            weights: Vec::new(),
            probs: Vec::new(),
            biases: Vec::new(),
        };
        for m in 0..self.sizes.action_dim {
            g.weights.extend(self.constw.forward_row(m, z));
            g.biases.extend(self.constb.forward_row(m, z));
            match self.cfg.selector {
                Selector::Path => g.probs.extend(
                    self.score
                        .forward_row(m, z)
                        .into_iter()
                        .map(|l| 1.0 / (1.0 + (-l).exp())),
                ),
                Selector::L1 => g
                    .probs
                    .extend(std::iter::repeat_n(1.0, self.arch.num_weights())),
            }
        }
        g
    }

    /// A mask for `g`: Bernoulli samples or the 0.5 threshold; the L1 ablation's pruning applies.
    pub fn make_mask(&self, g: &Generated, mode: MaskMode, rng: &mut Rng) -> Vec<bool> {
        let prune = self.l1_pruning();
        g.probs
            .iter()
            .zip(&g.weights)
            .map(|(&p, &w)| {
                let on = match mode {
                    MaskMode::Bernoulli => rng.random::<f32>() < p,
                    MaskMode::Threshold => p > 0.5,
                };
                on && !(prune && w.abs() < 0.01)
            })
            .collect()
    }

    /// The current rollout policy: generated coefficients and the sampled mask.
    pub fn rollout_policy(&self) -> (&Generated, &[bool]) {
        (&self.rollout, &self.rollout_mask)
    }

    /// Mean selected paths per action dimension of the current rollout mask (Table 2's count).
    pub fn rollout_selected_paths(&self) -> f64 {
        let w = self.arch.num_weights();
        let total: usize = (0..self.sizes.action_dim)
            .map(|a| {
                csp_core::compile::selected_paths(
                    &self.arch,
                    &self.rollout_mask[a * w..(a + 1) * w],
                )
                .unwrap_or(0)
            })
            .sum();
        total as f64 / self.sizes.action_dim as f64
    }

    /// The compiled formula of generated coefficients under a mask, one line per action dim.
    pub fn formula(&self, g: &Generated, mask: &[bool], input_names: &[&str]) -> String {
        let maps = vec![csp_core::bank::ActionMap::UNIT; self.sizes.action_dim];
        let entry = crate::bank::BankEntry {
            id: 0,
            values: &[],
            weights: &g.weights,
            mask,
            biases: &g.biases,
        };
        match crate::bank::build_bank(&self.arch, &maps, &[entry]) {
            Ok(bank) => {
                let p = bank.policy(0).expect("one policy");
                (0..self.sizes.action_dim)
                    .filter_map(|d| p.expression(d, input_names).map(|e| format!("a{d} = {e}")))
                    .collect::<Vec<_>>()
                    .join("; ")
            }
            Err(e) => format!("(not compilable: {e})"),
        }
    }

    /// Pre-squash means of `obs` under generated coefficients and a mask, via csp-core.
    pub fn symbolic_means(&self, g: &Generated, mask: &[bool], obs: &[f32]) -> Vec<f32> {
        let (w, b) = (self.arch.num_weights(), self.arch.num_biases());
        (0..self.sizes.action_dim)
            .map(|a| {
                let p = NetworkParams {
                    weights: &g.weights[a * w..(a + 1) * w],
                    mask: &mask[a * w..(a + 1) * w],
                    biases: &g.biases[a * b..(a + 1) * b],
                };
                // A non-finite observation has no defined action; the mean falls back to 0.
                evaluate(&self.arch, &p, obs).unwrap_or(0.0)
            })
            .collect()
    }

    /// Generator outputs for `z: [T, L]` as `[A, T, W]`, `[A, T, B]`, `[A, T, W]` logits.
    fn generator_outputs(&self, z: Tensor<2>, constant: bool) -> (Tensor<3>, Tensor<3>, Tensor<3>) {
        let [t, l] = z.dims();
        let a = self.sizes.action_dim;
        let ze: Tensor<3> = z.reshape([1, t, l]).expand([a, t, l]);
        let w = self.constw.forward(ze.clone(), constant);
        let b = self.constb.forward(ze.clone(), constant);
        // The L1 ablation never uses the selector's logits in a loss: computed with autodiff they
        // would stay in the graph unconsumed and every later step would pay to sweep them (the
        // iteration time grew from 23 s to 109 s in three iterations before this).
        let logits = self
            .score
            .forward(ze, constant || self.cfg.selector == Selector::L1);
        (w, b, logits)
    }

    /// Mean and log std `[S*T, B, A]` of the symbolic network under masks `m: [S, A, T, W]`,
    /// and the operator penalty (training forward only: `constant` is the target forward).
    fn mean_and_log_std(
        &self,
        obs: Tensor<3>,
        z: Tensor<2>,
        w_g: Tensor<3>,
        b_g: Tensor<3>,
        mask: Tensor<4>,
        constant: bool,
    ) -> (Tensor<3>, Tensor<3>, Tensor<1>) {
        // Penalties belong to the training forward only (the authors' mode 1).
        let with_penalty = !constant;
        let [t, bsz, n] = obs.dims();
        let [s, a, _, w] = mask.dims();
        let bn = self.arch.num_biases();
        let l = self.sizes.latent_dim;
        // Networks ordered (sample, task, action dim).
        let w_eff: Tensor<2> = (w_g.unsqueeze_dim::<4>(0) * mask)
            .permute([0, 2, 1, 3])
            .reshape([s * t * a, w]);
        let b_eff: Tensor<2> = b_g
            .swap_dims(0, 1)
            .unsqueeze_dim::<4>(0)
            .expand([s, t, a, bn])
            .reshape([s * t * a, bn]);
        let x: Tensor<3> = obs
            .clone()
            .unsqueeze_dim::<4>(1)
            .expand([t, a, bsz, n])
            .unsqueeze_dim::<5>(0)
            .expand([s, t, a, bsz, n])
            .reshape([s * t * a, bsz, n]);
        let out = symbolic::forward(&self.arch, x, w_eff, b_eff, with_penalty);
        let mean: Tensor<3> = out
            .output
            .reshape([s, t, a, bsz])
            .permute([0, 1, 3, 2])
            .reshape([s * t, bsz, a]);
        let zb: Tensor<3> = z.reshape([t, 1, l]).expand([t, bsz, l]);
        // The log std does not depend on the mask: computed once and shared by the samples
        // (the backward sums the samples' gradients, as a per-sample forward would).
        let sx: Tensor<3> = Tensor::cat(vec![obs, zb], 2).reshape([1, t * bsz, n + l]);
        let log_std = self
            .std_net
            .forward(sx, constant)
            .clamp(LOG_STD_MIN, LOG_STD_MAX)
            .expand([s, t * bsz, a])
            .reshape([s * t, bsz, a]);
        (mean, log_std, out.penalty)
    }
}

impl Parameters for CspPolicy {
    fn params(&self) -> Vec<&Param> {
        let mut p = self.constw.params();
        p.extend(self.constb.params());
        p.extend(self.score.params());
        p.extend(self.std_net.params());
        p
    }
    fn params_mut(&mut self) -> Vec<&mut Param> {
        let mut p = self.constw.params_mut();
        p.extend(self.constb.params_mut());
        p.extend(self.score.params_mut());
        p.extend(self.std_net.params_mut());
        p
    }
}

impl CspPolicy {
    /// Per-iteration metrics of the current rollout policy, as (column name, value): its mean
    /// selected paths per action dimension.
    pub fn rollout_metrics(&self) -> Vec<(&'static str, f64)> {
        vec![("csp_selected_paths", self.rollout_selected_paths())]
    }

    /// The current rollout policy as a readable formula.
    pub fn rollout_formula(&self, input_names: &[&str]) -> String {
        self.formula(&self.rollout, &self.rollout_mask, input_names)
    }
}

impl Actor for CspPolicy {
    fn kind(&self) -> PolicyKind {
        PolicyKind::Csp
    }

    fn set_rollout_z(&mut self, z: &[f32], rng: &mut Rng) {
        assert_eq!(z.len(), self.sizes.latent_dim, "latent size");
        self.rollout_z = z.to_vec();
        self.rollout = self.generate(z);
        self.rollout_mask = self.make_mask(&self.rollout, MaskMode::Bernoulli, rng);
    }

    fn act(&mut self, obs: &[f32], deterministic: bool, rng: &mut Rng) -> Vec<f32> {
        let means = self.symbolic_means(&self.rollout, &self.rollout_mask, obs);
        if deterministic {
            return means.iter().map(|m| m.tanh()).collect();
        }
        let mut x = obs.to_vec();
        x.extend_from_slice(&self.rollout_z);
        let log_std = self.std_net.forward_row(0, &x);
        super::sample_tanh_gaussian(&means, &log_std, rng)
    }
}

impl TrainPolicy for CspPolicy {
    fn forward_train(&mut self, obs: Tensor<3>, z: Tensor<2>, rng: &mut Rng) -> PolicyOutput {
        let [t, bsz, _] = obs.dims();
        let a = self.sizes.action_dim;
        let w = self.arch.num_weights();
        let s = self.cfg.sample_num.max(1);
        let device = obs.device();
        let z = z.detach();
        let (w_g, b_g, logits) = self.generator_outputs(z.clone(), false);
        let mask: Tensor<4> = match self.cfg.selector {
            Selector::Path => {
                let kappa =
                    1.0 / temperature(self.iteration, self.cfg.hard_epoch, self.cfg.final_temp);
                let p = activation::sigmoid(logits.clone());
                // `(1 - p) + eps`, in this order: see `relaxed_log_odds`.
                let logit_p = p.clone().add_scalar(GUMBEL_EPS).log()
                    - p.neg().add_scalar(1.0).add_scalar(GUMBEL_EPS).log();
                let samples: Vec<Tensor<3>> = (0..s)
                    .map(|_| {
                        let count = a * t * w;
                        let (u0, u1) = (uniforms(rng, count), uniforms(rng, count));
                        // Logistic noise -log(log(u0 + eps) / log(u1 + eps) + eps).
                        let noise: Vec<f32> = u0
                            .iter()
                            .zip(&u1)
                            .map(|(&x, &y)| {
                                -(((x + GUMBEL_EPS).ln() / (y + GUMBEL_EPS).ln()) + GUMBEL_EPS).ln()
                            })
                            .collect();
                        let noise = tensor3(noise, [a, t, w], &device);
                        let soft = activation::sigmoid((logit_p.clone() + noise).mul_scalar(kappa));
                        if self.cfg.straight_through {
                            let hard = soft.clone().greater_elem(0.5).float();
                            (hard - soft.clone().detach()) + soft
                        } else {
                            soft
                        }
                    })
                    .collect();
                Tensor::stack(samples, 0)
            }
            Selector::L1 => {
                let keep = if self.l1_pruning() {
                    w_g.clone().abs().greater_elem(0.01).float().detach()
                } else {
                    Tensor::ones([a, t, w], &device)
                };
                Tensor::stack(vec![keep; s], 0)
            }
        };
        let (mean, log_std, penalty) = self.mean_and_log_std(obs, z, w_g.clone(), b_g, mask, false);
        let eps = tensor3(normals(rng, s * t * bsz * a), [s * t, bsz, a], &device);
        let u = mean.clone() + log_std.clone().exp() * eps;
        let action = u.clone().tanh();
        let log_prob = tanh_gaussian_log_prob(u.clone(), mean, log_std, action.clone());

        let l1 = w_g.abs().mean();
        let (select, constrain) = match self.cfg.selector {
            Selector::Path => {
                let ratio =
                    target_ratio(self.iteration, self.cfg.hard_epoch, self.cfg.target_ratio);
                let expected: Tensor<1> = activation::sigmoid(logits.clone())
                    .swap_dims(0, 1)
                    .reshape([t, a * w])
                    .sum_dim(1)
                    .reshape([t]);
                let hinge = activation::relu(expected.sub_scalar(ratio * (w * a) as f32))
                    .mean()
                    .div_scalar(a as f32);
                let bound = self.cfg.logit_bound;
                let box_c = (activation::relu(logits.clone().sub_scalar(bound))
                    + activation::relu(logits.neg().sub_scalar(bound)))
                .sum()
                .div_scalar(t as f32);
                (hinge, box_c)
            }
            Selector::L1 => (Tensor::zeros([1], &device), Tensor::zeros([1], &device)),
        };
        let l1_weight = self.l1_weight();
        PolicyOutput {
            action,
            pre_tanh: u,
            log_prob,
            samples: s,
            extra_losses: vec![
                select.mul_scalar(self.cfg.spls),
                constrain.mul_scalar(self.cfg.constrain_scale),
                penalty.mul_scalar(self.cfg.penalty_scale),
                l1.mul_scalar(l1_weight),
            ],
        }
    }

    fn forward_target(
        &mut self,
        obs: Tensor<3>,
        z: Tensor<2>,
        rng: &mut Rng,
    ) -> (Tensor<3>, Tensor<3>) {
        let obs = obs.inner();
        let z = z.inner();
        let [t, bsz, _] = obs.dims();
        let a = self.sizes.action_dim;
        let w = self.arch.num_weights();
        let device = obs.device();
        let (w_g, b_g, logits) = self.generator_outputs(z.clone(), true);
        // Mode 0: a hard Bernoulli mask per task and action dimension.
        let keep: Tensor<3> = match self.cfg.selector {
            Selector::Path => {
                let u = tensor3(uniforms(rng, a * t * w), [a, t, w], &device);
                u.lower(activation::sigmoid(logits)).float()
            }
            Selector::L1 if self.l1_pruning() => w_g.clone().abs().greater_elem(0.01).float(),
            Selector::L1 => Tensor::ones([a, t, w], &device),
        };
        let mask: Tensor<4> = keep.unsqueeze_dim(0);
        let (mean, log_std, _) = self.mean_and_log_std(obs, z, w_g, b_g, mask, true);
        let eps = tensor3(normals(rng, t * bsz * a), [t, bsz, a], &device);
        let u = mean.clone() + log_std.clone().exp() * eps;
        let action = u.clone().tanh();
        let log_prob = tanh_gaussian_log_prob(u, mean, log_std, action.clone());
        (action, log_prob)
    }

    fn forward_train_rows(
        &mut self,
        obs: &[f32],
        z: &[f32],
        tasks: usize,
        rng: &mut Rng,
    ) -> Option<RowsForward> {
        Some(self.train_rows(obs, z, tasks, rng))
    }

    fn backward_train_rows(
        &self,
        fwd: &RowsForward,
        d_action: &[f32],
        d_log_prob: f32,
    ) -> Vec<Option<Vec<f32>>> {
        let tape = fwd.tape().expect("a forward of this policy");
        self.train_rows_backward((tape, &fwd.action), d_action, d_log_prob)
    }

    fn forward_target_rows(
        &mut self,
        obs: &[f32],
        z: &[f32],
        tasks: usize,
        rng: &mut Rng,
    ) -> Option<(Vec<f32>, Vec<f32>)> {
        Some(self.target_rows(obs, z, tasks, rng))
    }

    fn loss_terms(&self) -> &'static [&'static str] {
        &["csp_select", "csp_constrain", "csp_penalty", "csp_l1"]
    }

    fn grad_clip(&self) -> Option<f32> {
        Some(self.cfg.grad_norm)
    }

    fn begin_iteration(&mut self, iteration: usize) {
        self.iteration = iteration;
    }

    fn extra_state(&self) -> Vec<u8> {
        (self.iteration as u64).to_le_bytes().to_vec()
    }

    fn load_extra_state(&mut self, bytes: &[u8]) -> Result<(), super::PolicyError> {
        let arr: [u8; 8] = bytes.try_into().map_err(|_| {
            super::PolicyError::State(crate::nn::NnError::Mismatch(
                "csp policy state is 8 bytes".into(),
            ))
        })?;
        self.iteration = u64::from_le_bytes(arr) as usize;
        Ok(())
    }
}

/// Reads a rank-3 tensor into a flat vector (test helper re-export).
#[doc(hidden)]
pub fn values3(t: Tensor<3>) -> Vec<f32> {
    to_vec(t)
}

#[cfg(test)]
mod tests;
