//! Training configuration: presets kept as TOML files (`csp-host/presets/<env>/<name>.toml`,
//! compiled into the binary) and `--set KEY=VALUE` overrides, validated with errors that name the
//! key and the valid choices.

use serde::{Deserialize, Serialize};

/// Errors of configuration handling.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigError {
    /// No preset of that name for that env.
    #[error(
        "no preset `{preset}` for env `{env}`; valid presets: {valid}; envs with presets: {envs}"
    )]
    UnknownPreset {
        /// Env asked for.
        env: String,
        /// Preset asked for.
        preset: String,
        /// Valid preset names.
        valid: String,
        /// Envs that have presets.
        envs: String,
    },
    /// An override names a key that does not exist.
    #[error("unknown config key `{key}`; valid keys: {valid}")]
    UnknownKey {
        /// The key.
        key: String,
        /// All keys.
        valid: String,
    },
    /// An override is not of the form KEY=VALUE.
    #[error("`--set {0}` is not of the form KEY=VALUE")]
    Syntax(String),
    /// A value has the wrong type.
    #[error("config key `{key}`: `{value}` is not {expected}")]
    Type {
        /// The key.
        key: String,
        /// The value given.
        value: String,
        /// What the key takes.
        expected: &'static str,
    },
    /// A value is out of range.
    #[error("config key `{key}` = {value} is out of range: {range}")]
    Range {
        /// The key.
        key: &'static str,
        /// The value.
        value: String,
        /// The valid range.
        range: &'static str,
    },
    /// A TOML file does not parse.
    #[error("invalid config TOML: {0}")]
    Toml(String),
}

/// Every training hyper-parameter (csp-reference.md 5.3 names; flat keys for `--set`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Meta-training iterations.
    pub num_iterations: usize,
    /// Steps collected on every train task at iteration 0 (prior z, both buffers).
    pub num_initial_steps: usize,
    /// Train tasks visited for data collection per iteration (with replacement).
    pub num_tasks_sample: usize,
    /// Steps per visited task with z from the prior, into both buffers.
    pub num_steps_prior: usize,
    /// Steps per visited task with z from the posterior, RL buffer only.
    pub num_extra_rl_steps_posterior: usize,
    /// Gradient steps per iteration.
    pub num_train_steps_per_itr: usize,
    /// Tasks per gradient step (with replacement).
    pub meta_batch: usize,
    /// RL transitions per task per gradient step.
    pub batch_size: usize,
    /// Context transitions per task per posterior.
    pub embedding_batch_size: usize,
    /// Trajectory length limit.
    pub max_path_length: usize,
    /// Evaluation runs per task.
    pub num_evals: usize,
    /// Steps per evaluation run.
    pub num_steps_per_eval: usize,
    /// Evaluation trajectories on the prior before the posterior is used.
    pub num_exp_traj_eval: usize,
    /// Train tasks evaluated each iteration for the train-return column (0 skips it).
    pub eval_train_tasks: usize,
    /// Evaluate every this many iterations (and at the last).
    pub eval_every: usize,
    /// Latent size.
    pub latent_dim: usize,
    /// Hidden sizes of the policy network.
    pub policy_hidden: Vec<usize>,
    /// Hidden sizes of each critic.
    pub q_hidden: Vec<usize>,
    /// Hidden sizes of the encoder.
    pub encoder_hidden: Vec<usize>,
    /// Discount.
    pub discount: f32,
    /// Reward scale in the critic target.
    pub reward_scale: f32,
    /// Entropy weight (fixed).
    pub alpha: f32,
    /// Polyak rate of the target critics.
    pub soft_target_tau: f32,
    /// KL weight.
    pub kl_lambda: f32,
    /// Policy learning rate.
    pub policy_lr: f32,
    /// Critic learning rate.
    pub qf_lr: f32,
    /// Encoder learning rate.
    pub context_lr: f32,
    /// PEARL's policy mean regulariser.
    pub policy_mean_reg: f32,
    /// PEARL's policy log-std regulariser.
    pub policy_std_reg: f32,
    /// Context rows include the next observation.
    pub use_next_obs_in_context: bool,
    /// Capacity of each per-task buffer.
    pub replay_buffer_size: usize,
    /// Write a checkpoint every this many iterations (and at the end).
    pub checkpoint_every: usize,
    /// CSP: symbolic layout (`arch0`, `arch1`, or the ablations `dense`, `plain`, `tanh`, `relu`).
    #[serde(default = "d::csp_arch")]
    pub csp_arch: String,
    /// CSP: iteration at which the temperature and the sparsity target stop annealing.
    #[serde(default = "d::csp_hard_epoch")]
    pub csp_hard_epoch: usize,
    /// CSP: final temperature of the relaxed masks.
    #[serde(default = "d::csp_final_temp")]
    pub csp_final_temp: f32,
    /// CSP: final expected fraction of active paths.
    #[serde(default = "d::csp_target_ratio")]
    pub csp_target_ratio: f32,
    /// CSP: weight of the selection hinge (`spls`).
    #[serde(default = "d::csp_spls")]
    pub csp_spls: f32,
    /// CSP: weight of the logit box constraint.
    #[serde(default = "d::csp_constrain_scale")]
    pub csp_constrain_scale: f32,
    /// CSP: weight of the operator penalties.
    #[serde(default = "d::csp_penalty_scale")]
    pub csp_penalty_scale: f32,
    /// CSP: weight of the L1 term on the generated weights.
    #[serde(default = "d::csp_l1_scale")]
    pub csp_l1_scale: f32,
    /// CSP: policy gradient-norm clip.
    #[serde(default = "d::csp_grad_norm")]
    pub csp_grad_norm: f32,
    /// CSP: relaxed masks per gradient step.
    #[serde(default = "d::csp_sample_num")]
    pub csp_sample_num: usize,
    /// CSP: straight-through hard masks (the paper) instead of soft ones (the authors' code).
    #[serde(default)]
    pub csp_straight_through: bool,
    /// CSP: `path` (the path selector) or `l1` (the L1 ablation).
    #[serde(default = "d::csp_selector")]
    pub csp_selector: String,
    /// CSP: final L1 scale of the `l1` selector ablation.
    #[serde(default = "d::csp_l1_max_scale")]
    pub csp_l1_max_scale: f32,
    /// CSP: hidden width of the generator and selector MLPs.
    #[serde(default = "d::csp_context_hidden")]
    pub csp_context_hidden: usize,
    /// CSP: hidden width of the log-std net.
    #[serde(default = "d::csp_std_hidden")]
    pub csp_std_hidden: usize,
    /// Hyper: hidden width of the generated primary network.
    #[serde(default = "d::hyper_primary_hidden")]
    pub hyper_primary_hidden: usize,
    /// Hyper: width of the hypernetwork's residual trunk.
    #[serde(default = "d::hyper_hidden")]
    pub hyper_hidden: usize,
    /// Hyper: residual blocks of the hypernetwork.
    #[serde(default = "d::hyper_blocks")]
    pub hyper_blocks: usize,
}

/// Defaults of the policy-specific keys: the authors' CSP values (README launch line) and the
/// project's Hyper sizes.
mod d {
    pub fn csp_arch() -> String {
        "arch0".into()
    }
    pub fn csp_hard_epoch() -> usize {
        25
    }
    pub fn csp_final_temp() -> f32 {
        0.03
    }
    pub fn csp_target_ratio() -> f32 {
        0.002
    }
    pub fn csp_spls() -> f32 {
        0.25
    }
    pub fn csp_constrain_scale() -> f32 {
        0.001
    }
    pub fn csp_penalty_scale() -> f32 {
        1.0
    }
    pub fn csp_l1_scale() -> f32 {
        0.01
    }
    pub fn csp_grad_norm() -> f32 {
        0.5
    }
    pub fn csp_sample_num() -> usize {
        2
    }
    pub fn csp_selector() -> String {
        "path".into()
    }
    pub fn csp_l1_max_scale() -> f32 {
        0.1
    }
    pub fn csp_context_hidden() -> usize {
        64
    }
    pub fn csp_std_hidden() -> usize {
        64
    }
    pub fn hyper_primary_hidden() -> usize {
        256
    }
    pub fn hyper_hidden() -> usize {
        256
    }
    pub fn hyper_blocks() -> usize {
        2
    }
}

/// A whole run's configuration, as `config.toml` records it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// Environment id.
    pub env: String,
    /// Policy kind.
    pub policy: String,
    /// Preset the values started from.
    pub preset: String,
    /// The seed of everything (task list, initialisation, data, minibatches, evaluation).
    pub seed: u64,
    /// The `--set` overrides applied, in order.
    pub overrides: Vec<String>,
    /// The resolved values.
    pub train: TrainConfig,
}

/// The presets compiled into the binary: (env, name, TOML).
pub const PRESETS: &[(&str, &str, &str)] = &[
    (
        "cartpole-fl-ood",
        "paper",
        include_str!("../presets/cartpole-fl-ood/paper.toml"),
    ),
    (
        "cartpole-fl-ood",
        "quick",
        include_str!("../presets/cartpole-fl-ood/quick.toml"),
    ),
    (
        "pendulum-params",
        "paper",
        include_str!("../presets/pendulum-params/paper.toml"),
    ),
    (
        "pendulum-params",
        "quick",
        include_str!("../presets/pendulum-params/quick.toml"),
    ),
    (
        "lunarlander-g",
        "paper",
        include_str!("../presets/lunarlander-g/paper.toml"),
    ),
    (
        "lunarlander-g",
        "quick",
        include_str!("../presets/lunarlander-g/quick.toml"),
    ),
    (
        "inverted-double-pendulum-params",
        "paper",
        include_str!("../presets/inverted-double-pendulum-params/paper.toml"),
    ),
    (
        "inverted-double-pendulum-params",
        "quick",
        include_str!("../presets/inverted-double-pendulum-params/quick.toml"),
    ),
    (
        "hopper-params",
        "paper",
        include_str!("../presets/hopper-params/paper.toml"),
    ),
    (
        "hopper-params",
        "quick",
        include_str!("../presets/hopper-params/quick.toml"),
    ),
    (
        "walker2d-params",
        "paper",
        include_str!("../presets/walker2d-params/paper.toml"),
    ),
    (
        "walker2d-params",
        "quick",
        include_str!("../presets/walker2d-params/quick.toml"),
    ),
    (
        "cheetah-vel-ood",
        "paper",
        include_str!("../presets/cheetah-vel-ood/paper.toml"),
    ),
    (
        "cheetah-vel-ood",
        "quick",
        include_str!("../presets/cheetah-vel-ood/quick.toml"),
    ),
];

/// The TOML text of a preset.
pub fn preset_toml(env: &str, preset: &str) -> Result<&'static str, ConfigError> {
    PRESETS
        .iter()
        .find(|(e, p, _)| *e == env && *p == preset)
        .map(|(_, _, t)| *t)
        .ok_or_else(|| {
            let mut envs: Vec<&str> = PRESETS.iter().map(|(e, _, _)| *e).collect();
            envs.dedup();
            let valid: Vec<&str> = PRESETS
                .iter()
                .filter(|(e, _, _)| *e == env)
                .map(|(_, p, _)| *p)
                .collect();
            ConfigError::UnknownPreset {
                env: env.into(),
                preset: preset.into(),
                valid: if valid.is_empty() {
                    "paper, quick".into()
                } else {
                    valid.join(", ")
                },
                envs: envs.join(", "),
            }
        })
}

impl TrainConfig {
    /// Parses a config from TOML and validates it.
    pub fn from_toml(text: &str) -> Result<Self, ConfigError> {
        let c: Self = toml::from_str(text).map_err(|e| ConfigError::Toml(e.to_string()))?;
        c.validate()?;
        Ok(c)
    }

    /// A preset with `overrides` (`KEY=VALUE`) applied, validated.
    pub fn resolve(env: &str, preset: &str, overrides: &[String]) -> Result<Self, ConfigError> {
        let base = Self::from_toml(preset_toml(env, preset)?)?;
        base.with_overrides(overrides)
    }

    /// The valid keys, comma separated.
    pub fn keys() -> Vec<String> {
        let v = toml::Value::try_from(Self::example()).expect("config serialises");
        v.as_table().expect("a table").keys().cloned().collect()
    }

    fn example() -> Self {
        Self::from_toml(PRESETS[0].2).expect("the built-in presets are valid")
    }

    /// Applies `KEY=VALUE` overrides; the value takes the key's type (integer, float, bool, or a
    /// list of integers written `300,300` or `[300, 300]`).
    pub fn with_overrides(&self, overrides: &[String]) -> Result<Self, ConfigError> {
        let mut table = match toml::Value::try_from(self.clone()).expect("config serialises") {
            toml::Value::Table(t) => t,
            _ => unreachable!("a struct serialises to a table"),
        };
        for o in overrides {
            let (key, value) = o
                .split_once('=')
                .ok_or_else(|| ConfigError::Syntax(o.clone()))?;
            let (key, value) = (key.trim(), value.trim());
            let slot = table.get_mut(key).ok_or_else(|| ConfigError::UnknownKey {
                key: key.into(),
                valid: Self::keys().join(", "),
            })?;
            let err = |expected| ConfigError::Type {
                key: key.into(),
                value: value.into(),
                expected,
            };
            *slot = match slot {
                toml::Value::Integer(_) => {
                    toml::Value::Integer(value.parse().map_err(|_| err("a non-negative integer"))?)
                }
                toml::Value::Float(_) => {
                    toml::Value::Float(value.parse().map_err(|_| err("a number"))?)
                }
                toml::Value::Boolean(_) => {
                    toml::Value::Boolean(value.parse().map_err(|_| err("true or false"))?)
                }
                toml::Value::Array(_) => {
                    let inner = value.trim_start_matches('[').trim_end_matches(']');
                    let items: Result<Vec<toml::Value>, _> = inner
                        .split(',')
                        .map(|s| s.trim())
                        .filter(|s| !s.is_empty())
                        .map(|s| s.parse::<i64>().map(toml::Value::Integer))
                        .collect();
                    toml::Value::Array(
                        items.map_err(|_| err("a list of integers such as 300,300"))?,
                    )
                }
                _ => toml::Value::String(value.into()),
            };
        }
        let c: Self = toml::Value::Table(table)
            .try_into()
            .map_err(|e: toml::de::Error| ConfigError::Toml(e.to_string()))?;
        c.validate()?;
        Ok(c)
    }

    /// Checks every value's range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        fn pos(key: &'static str, v: usize) -> Result<(), ConfigError> {
            if v == 0 {
                Err(ConfigError::Range {
                    key,
                    value: v.to_string(),
                    range: "at least 1",
                })
            } else {
                Ok(())
            }
        }
        fn unit(
            key: &'static str,
            v: f32,
            range: &'static str,
            ok: bool,
        ) -> Result<(), ConfigError> {
            if ok && v.is_finite() {
                Ok(())
            } else {
                Err(ConfigError::Range {
                    key,
                    value: v.to_string(),
                    range,
                })
            }
        }
        fn hidden(key: &'static str, v: &[usize]) -> Result<(), ConfigError> {
            if v.is_empty() || v.contains(&0) {
                Err(ConfigError::Range {
                    key,
                    value: format!("{v:?}"),
                    range: "a non-empty list of positive sizes",
                })
            } else {
                Ok(())
            }
        }
        pos("num_iterations", self.num_iterations)?;
        pos("meta_batch", self.meta_batch)?;
        pos("batch_size", self.batch_size)?;
        pos("embedding_batch_size", self.embedding_batch_size)?;
        pos("max_path_length", self.max_path_length)?;
        pos("num_evals", self.num_evals)?;
        pos("num_steps_per_eval", self.num_steps_per_eval)?;
        pos("num_exp_traj_eval", self.num_exp_traj_eval)?;
        pos("eval_every", self.eval_every)?;
        pos("latent_dim", self.latent_dim)?;
        pos("replay_buffer_size", self.replay_buffer_size)?;
        pos("checkpoint_every", self.checkpoint_every)?;
        if self.num_initial_steps == 0 && self.num_steps_prior == 0 {
            return Err(ConfigError::Range {
                key: "num_initial_steps",
                value: "0".into(),
                range: "at least 1 when num_steps_prior is 0 (the buffers would stay empty)",
            });
        }
        if self.num_extra_rl_steps_posterior > 0 && self.num_steps_prior == 0 {
            return Err(ConfigError::Range {
                key: "num_steps_prior",
                value: "0".into(),
                range: "at least 1 when num_extra_rl_steps_posterior > 0 (posterior context comes from it)",
            });
        }
        hidden("policy_hidden", &self.policy_hidden)?;
        hidden("q_hidden", &self.q_hidden)?;
        hidden("encoder_hidden", &self.encoder_hidden)?;
        unit(
            "discount",
            self.discount,
            "in [0, 1]",
            (0.0..=1.0).contains(&self.discount),
        )?;
        unit(
            "reward_scale",
            self.reward_scale,
            "> 0",
            self.reward_scale > 0.0,
        )?;
        unit("alpha", self.alpha, ">= 0", self.alpha >= 0.0)?;
        unit(
            "soft_target_tau",
            self.soft_target_tau,
            "in (0, 1]",
            self.soft_target_tau > 0.0 && self.soft_target_tau <= 1.0,
        )?;
        unit("kl_lambda", self.kl_lambda, ">= 0", self.kl_lambda >= 0.0)?;
        unit("policy_lr", self.policy_lr, "> 0", self.policy_lr > 0.0)?;
        unit("qf_lr", self.qf_lr, "> 0", self.qf_lr > 0.0)?;
        unit("context_lr", self.context_lr, "> 0", self.context_lr > 0.0)?;
        unit(
            "policy_mean_reg",
            self.policy_mean_reg,
            ">= 0",
            self.policy_mean_reg >= 0.0,
        )?;
        unit(
            "policy_std_reg",
            self.policy_std_reg,
            ">= 0",
            self.policy_std_reg >= 0.0,
        )?;
        if csp_core::ArchKind::from_name(&self.csp_arch).is_none() {
            return Err(ConfigError::Range {
                key: "csp_arch",
                value: self.csp_arch.clone(),
                range: "one of arch0, arch1, dense, plain, tanh, relu",
            });
        }
        if !matches!(self.csp_selector.as_str(), "path" | "l1") {
            return Err(ConfigError::Range {
                key: "csp_selector",
                value: self.csp_selector.clone(),
                range: "path or l1",
            });
        }
        pos("csp_hard_epoch", self.csp_hard_epoch)?;
        pos("csp_sample_num", self.csp_sample_num)?;
        pos("csp_context_hidden", self.csp_context_hidden)?;
        pos("csp_std_hidden", self.csp_std_hidden)?;
        pos("hyper_primary_hidden", self.hyper_primary_hidden)?;
        pos("hyper_hidden", self.hyper_hidden)?;
        unit(
            "csp_final_temp",
            self.csp_final_temp,
            "in (0, 1]",
            self.csp_final_temp > 0.0 && self.csp_final_temp <= 1.0,
        )?;
        unit(
            "csp_target_ratio",
            self.csp_target_ratio,
            "in [0, 1]",
            (0.0..=1.0).contains(&self.csp_target_ratio),
        )?;
        for (key, v) in [
            ("csp_spls", self.csp_spls),
            ("csp_constrain_scale", self.csp_constrain_scale),
            ("csp_penalty_scale", self.csp_penalty_scale),
            ("csp_l1_scale", self.csp_l1_scale),
            ("csp_l1_max_scale", self.csp_l1_max_scale),
        ] {
            unit(key, v, ">= 0", v >= 0.0)?;
        }
        unit(
            "csp_grad_norm",
            self.csp_grad_norm,
            "> 0",
            self.csp_grad_norm > 0.0,
        )?;
        Ok(())
    }
}

impl RunConfig {
    /// Serialises as `config.toml`.
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("config serialises")
    }

    /// Parses `config.toml`.
    pub fn from_toml(text: &str) -> Result<Self, ConfigError> {
        let c: Self = toml::from_str(text).map_err(|e| ConfigError::Toml(e.to_string()))?;
        c.train.validate()?;
        Ok(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn all_presets_parse() {
        for (env, name, text) in PRESETS {
            TrainConfig::from_toml(text).unwrap_or_else(|e| panic!("{env}/{name}: {e}"));
        }
    }

    #[test]
    fn paper_preset_has_the_authors_values() {
        let c = TrainConfig::resolve("cartpole-fl-ood", "paper", &[]).unwrap();
        assert_eq!(c.num_iterations, 500);
        assert_eq!(c.num_train_steps_per_itr, 4000);
        assert_eq!(c.meta_batch, 10);
        assert_eq!(c.batch_size, 256);
        assert_eq!(c.embedding_batch_size, 100);
        assert_eq!(c.q_hidden, vec![300, 300, 300]);
        assert_eq!(c.encoder_hidden, vec![200, 200, 200]);
        assert_eq!((c.reward_scale, c.alpha, c.kl_lambda), (5.0, 0.2, 0.1));
    }

    #[test]
    fn every_env_has_both_presets() {
        for spec in crate::envs::env_specs() {
            for name in ["paper", "quick"] {
                let c = TrainConfig::resolve(spec.id, name, &[])
                    .unwrap_or_else(|e| panic!("{}/{name}: {e}", spec.id));
                assert_eq!(
                    c.max_path_length, spec.max_path_length,
                    "{}/{name}",
                    spec.id
                );
            }
        }
    }

    /// The per-env rows of csp-reference.md 5.3 (the authors' configs).
    #[test]
    fn paper_presets_follow_the_authors_table() {
        // env, iterations, initial steps, prior, extra posterior, train steps, path length,
        // evals, steps per eval, meta-batch, next obs in context
        #[rustfmt::skip]
        let rows = [
            ("cartpole-fl-ood", 500, 2000, 400, 600, 4000, 200, 2, 600, 10, true),
            ("lunarlander-g", 500, 4000, 2000, 3000, 8000, 1000, 2, 3000, 10, true),
            ("inverted-double-pendulum-params", 500, 2000, 400, 600, 4000, 200, 2, 600, 10, true),
            ("hopper-params", 500, 2000, 400, 600, 4000, 200, 2, 600, 10, true),
            ("walker2d-params", 700, 2000, 400, 600, 4000, 200, 2, 600, 10, true),
            ("cheetah-vel-ood", 500, 2000, 400, 600, 2000, 200, 1, 600, 16, false),
        ];
        for (env, its, init, prior, extra, train, path, evals, per_eval, mb, next) in rows {
            let c = TrainConfig::resolve(env, "paper", &[]).unwrap();
            let got = (
                c.num_iterations,
                c.num_initial_steps,
                c.num_steps_prior,
                c.num_extra_rl_steps_posterior,
                c.num_train_steps_per_itr,
                c.max_path_length,
                c.num_evals,
                c.num_steps_per_eval,
                c.meta_batch,
                c.use_next_obs_in_context,
            );
            let want = (
                its, init, prior, extra, train, path, evals, per_eval, mb, next,
            );
            assert_eq!(got, want, "{env}");
            assert_eq!((c.reward_scale, c.batch_size), (5.0, 256), "{env}");
        }
    }

    #[test]
    fn overrides_apply_and_errors_name_the_key() {
        let c = TrainConfig::resolve(
            "cartpole-fl-ood",
            "quick",
            &[
                "meta_batch=3".into(),
                "q_hidden=16,16".into(),
                "alpha=0.1".into(),
            ],
        )
        .unwrap();
        assert_eq!(c.meta_batch, 3);
        assert_eq!(c.q_hidden, vec![16, 16]);
        assert_eq!(c.alpha, 0.1);
        let e = TrainConfig::resolve("cartpole-fl-ood", "quick", &["metabatch=3".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("metabatch") && e.contains("meta_batch"), "{e}");
        let e = TrainConfig::resolve("cartpole-fl-ood", "quick", &["discount=1.5".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("discount") && e.contains("[0, 1]"), "{e}");
        let e = TrainConfig::resolve("cartpole-fl-ood", "quick", &["meta_batch=x".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("meta_batch") && e.contains("integer"), "{e}");
        let e = TrainConfig::resolve("cartpole-fl-ood", "fast", &[])
            .unwrap_err()
            .to_string();
        assert!(e.contains("paper, quick"), "{e}");
    }
}
