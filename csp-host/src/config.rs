//! Training configuration: one typed, nested structure whose sections are the components' own
//! config types ([`SacConfig`], [`EncoderConfig`], [`CspConfig`], ...). Each section holds its
//! defaults once, in its `Default` impl (the authors' values, docs/design.md section 6). A preset
//! (`csp-host/presets/<env>/<name>.toml`, compiled into the binary) is a sparse override of those
//! defaults, and `--set section.key=value` overrides one value; errors name the key and the valid
//! choices.
//!
//! `config.toml` of run folders written before the sections existed (every key flat under
//! `[train]`) loads through [`migrate_flat`].

use crate::pearl::encoder::EncoderConfig;
use crate::pearl::protocol::EvalConfig;
use crate::pearl::sampler::CollectConfig;
use crate::policies::PolicyKind;
use crate::policies::csp::CspConfig;
use crate::policies::hyper::HyperConfig;
use crate::policies::pearl_mlp::PearlMlpConfig;
use crate::sac::SacConfig;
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
    #[error("unknown config key `{key}`{hint}; valid keys: {valid}")]
    UnknownKey {
        /// The key.
        key: String,
        /// ", did you mean `...`?" for a key of the flat format, else empty.
        hint: String,
        /// All keys.
        valid: String,
    },
    /// An override is not of the form KEY=VALUE.
    #[error("`--set {0}` is not of the form SECTION.KEY=VALUE")]
    Syntax(String),
    /// A value has the wrong type.
    #[error("config key `{key}`: `{value}` is not {expected}")]
    Type {
        /// The key.
        key: String,
        /// The value given.
        value: String,
        /// What the key takes.
        expected: String,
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

/// Range checks shared by the sections' `validate`.
pub mod check {
    use super::ConfigError;

    /// `v >= 1`.
    pub fn positive(key: &'static str, v: usize) -> Result<(), ConfigError> {
        holds(key, v, "at least 1", v > 0)
    }

    /// A finite `v` for which `ok` holds.
    pub fn real(
        key: &'static str,
        v: f32,
        range: &'static str,
        ok: bool,
    ) -> Result<(), ConfigError> {
        holds(key, v, range, ok && v.is_finite())
    }

    /// A non-empty list of positive layer sizes.
    pub fn sizes(key: &'static str, v: &[usize]) -> Result<(), ConfigError> {
        holds(
            key,
            format!("{v:?}"),
            "a non-empty list of positive sizes",
            !v.is_empty() && !v.contains(&0),
        )
    }

    /// `ok`, or a range error that shows `value`.
    pub fn holds(
        key: &'static str,
        value: impl ToString,
        range: &'static str,
        ok: bool,
    ) -> Result<(), ConfigError> {
        if ok {
            Ok(())
        } else {
            Err(ConfigError::Range {
                key,
                value: value.to_string(),
                range,
            })
        }
    }
}

/// Section `[schedule]`: the meta-training loop's sizes (rlkit's names).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScheduleConfig {
    /// Meta-training iterations.
    pub num_iterations: usize,
    /// Gradient steps per iteration.
    pub num_train_steps_per_itr: usize,
    /// Tasks per gradient step (with replacement).
    pub meta_batch: usize,
    /// RL transitions per task per gradient step.
    pub batch_size: usize,
    /// Capacity of each per-task replay buffer.
    pub replay_buffer_size: usize,
    /// Write a checkpoint every this many iterations (and at the end).
    pub checkpoint_every: usize,
}

impl Default for ScheduleConfig {
    fn default() -> Self {
        Self {
            num_iterations: 500,
            num_train_steps_per_itr: 4000,
            meta_batch: 10,
            batch_size: 256,
            replay_buffer_size: 1_000_000,
            checkpoint_every: 10,
        }
    }
}

impl ScheduleConfig {
    /// Checks every value's range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check::positive("schedule.num_iterations", self.num_iterations)?;
        check::positive("schedule.meta_batch", self.meta_batch)?;
        check::positive("schedule.batch_size", self.batch_size)?;
        check::positive("schedule.replay_buffer_size", self.replay_buffer_size)?;
        check::positive("schedule.checkpoint_every", self.checkpoint_every)
    }
}

/// Every training setting, one section per component.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// The loop's sizes.
    pub schedule: ScheduleConfig,
    /// Data collection.
    pub collect: CollectConfig,
    /// Evaluation protocol.
    pub eval: EvalConfig,
    /// Context encoder and its KL term.
    pub encoder: EncoderConfig,
    /// Critics and the SAC losses.
    pub sac: SacConfig,
    /// PEARL's MLP policy.
    pub pearl: PearlMlpConfig,
    /// The contextual symbolic policy.
    pub csp: CspConfig,
    /// The hypernetwork policy.
    pub hyper: HyperConfig,
}

/// A whole run's configuration, as `config.toml` records it: who and what at the top, then the
/// sections of [`TrainConfig`].
#[derive(Clone, Debug, PartialEq)]
pub struct RunConfig {
    /// Environment id.
    pub env: String,
    /// Policy kind.
    pub policy: PolicyKind,
    /// Preset the values started from.
    pub preset: String,
    /// The seed of everything (task list, initialisation, data, minibatches, evaluation).
    pub seed: u64,
    /// Worker threads of the run's pool (matrix products and large reductions). Results are
    /// byte-identical for the same seed and thread count; docs/design.md says what else may
    /// change them.
    pub threads: usize,
    /// The `--set` overrides applied, in order.
    pub overrides: Vec<String>,
    /// The resolved values.
    pub train: TrainConfig,
}

/// `config.toml`'s layout: [`RunConfig`] with the sections at the top level.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RunConfigFile {
    env: String,
    policy: PolicyKind,
    preset: String,
    seed: u64,
    /// Absent in runs written before the setting existed, which ran on one thread.
    #[serde(default = "one_thread")]
    threads: usize,
    overrides: Vec<String>,
    schedule: ScheduleConfig,
    collect: CollectConfig,
    eval: EvalConfig,
    encoder: EncoderConfig,
    sac: SacConfig,
    pearl: PearlMlpConfig,
    csp: CspConfig,
    hyper: HyperConfig,
}

fn one_thread() -> usize {
    1
}

macro_rules! preset {
    ($env:literal, $name:literal) => {
        (
            $env,
            $name,
            include_str!(concat!("../presets/", $env, "/", $name, ".toml")),
        )
    };
}
/// The presets compiled into the binary: (env, name, TOML).
pub const PRESETS: &[(&str, &str, &str)] = &[
    preset!("cartpole-fl-ood", "paper"),
    preset!("cartpole-fl-ood", "quick"),
    preset!("cartpole-fl-ood", "standard"),
    preset!("pendulum-params", "paper"),
    preset!("pendulum-params", "quick"),
    preset!("pendulum-params", "standard"),
    preset!("lunarlander-g", "paper"),
    preset!("lunarlander-g", "quick"),
    preset!("lunarlander-g", "standard"),
    preset!("inverted-double-pendulum-params", "paper"),
    preset!("inverted-double-pendulum-params", "quick"),
    preset!("inverted-double-pendulum-params", "standard"),
    preset!("hopper-params", "paper"),
    preset!("hopper-params", "quick"),
    preset!("hopper-params", "standard"),
    preset!("walker2d-params", "paper"),
    preset!("walker2d-params", "quick"),
    preset!("walker2d-params", "standard"),
    preset!("cheetah-vel-ood", "paper"),
    preset!("cheetah-vel-ood", "quick"),
    preset!("cheetah-vel-ood", "standard"),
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
                    "paper, quick, standard".into()
                } else {
                    valid.join(", ")
                },
                envs: envs.join(", "),
            }
        })
}

fn to_table<T: Serialize>(v: &T) -> toml::Table {
    match toml::Value::try_from(v).expect("config serialises") {
        toml::Value::Table(t) => t,
        _ => unreachable!("a struct serialises to a table"),
    }
}

/// A value as a person writes it: TOML's text, except that a float that came from an `f32`
/// is written at `f32` precision (`0.05`, not `0.05000000074505806`).
fn value_text(v: &toml::Value) -> String {
    match v {
        toml::Value::Float(f) if f64::from(*f as f32) == *f => format!("{:?}", *f as f32),
        v => v.to_string(),
    }
}

fn from_table<T: serde::de::DeserializeOwned>(t: toml::Table) -> Result<T, ConfigError> {
    toml::Value::Table(t)
        .try_into()
        .map_err(|e: toml::de::Error| ConfigError::Toml(e.message().to_string()))
}

impl TrainConfig {
    /// Parses a (sparse) config from TOML over the defaults and validates it.
    pub fn from_toml(text: &str) -> Result<Self, ConfigError> {
        let c: Self = toml::from_str(text).map_err(|e| ConfigError::Toml(e.to_string()))?;
        c.validate()?;
        Ok(c)
    }

    /// A preset with `overrides` (`SECTION.KEY=VALUE`) applied, validated.
    pub fn resolve(env: &str, preset: &str, overrides: &[String]) -> Result<Self, ConfigError> {
        Self::from_toml(preset_toml(env, preset)?)?.with_overrides(overrides)
    }

    /// Every key, `section.key`, with its value as TOML writes it (`5.0`, `[128, 128]`, `true`),
    /// in declaration order.
    pub fn flat_values(&self) -> Vec<(String, String)> {
        to_table(self)
            .iter()
            .flat_map(|(section, v)| {
                let pairs: Vec<(String, String)> = v
                    .as_table()
                    .map(|t| {
                        t.iter()
                            .map(|(k, v)| (format!("{section}.{k}"), value_text(v)))
                            .collect()
                    })
                    .unwrap_or_default();
                pairs
            })
            .collect()
    }

    /// The valid keys, `section.key`, in declaration order.
    pub fn keys() -> Vec<String> {
        to_table(&Self::default())
            .iter()
            .flat_map(|(section, v)| {
                let keys: Vec<String> = v
                    .as_table()
                    .map(|t| t.keys().map(|k| format!("{section}.{k}")).collect())
                    .unwrap_or_default();
                keys
            })
            .collect()
    }

    /// Applies `SECTION.KEY=VALUE` overrides; the value takes the key's type (integer, float,
    /// bool, a list of integers written `300,300` or `[300, 300]`, or a name such as `arch1`).
    pub fn with_overrides(&self, overrides: &[String]) -> Result<Self, ConfigError> {
        let mut table = to_table(self);
        let mut resolved = self.clone();
        for o in overrides {
            let (key, value) = o
                .split_once('=')
                .ok_or_else(|| ConfigError::Syntax(o.clone()))?;
            let (key, value) = (key.trim(), value.trim());
            let slot = key
                .split_once('.')
                .and_then(|(s, k)| table.get_mut(s)?.as_table_mut()?.get_mut(k))
                .ok_or_else(|| ConfigError::UnknownKey {
                    key: key.into(),
                    hint: FLAT_KEYS
                        .iter()
                        .find(|(old, _)| *old == key)
                        .map(|(_, new)| format!(", did you mean `{new}`?"))
                        .unwrap_or_default(),
                    valid: Self::keys().join(", "),
                })?;
            let err = |expected: &str| ConfigError::Type {
                key: key.into(),
                value: value.into(),
                expected: expected.into(),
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
                _ => toml::Value::String(value.trim_matches('"').into()),
            };
            // Parsed per override, so that a bad name (an unknown architecture) is reported
            // against the key that set it.
            resolved = from_table::<Self>(table.clone()).map_err(|e| match e {
                ConfigError::Toml(why) => err(&why),
                e => e,
            })?;
        }
        resolved.validate()?;
        Ok(resolved)
    }

    /// The evaluation protocol of these settings: `[eval]` over trajectories of
    /// `collect.max_path_length` steps, with context rows as the encoder reads them.
    pub fn protocol(&self) -> crate::pearl::protocol::Protocol {
        self.eval.protocol(
            self.collect.max_path_length,
            self.encoder.use_next_obs_in_context,
        )
    }

    /// Checks every value's range, section by section.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.schedule.validate()?;
        self.collect.validate()?;
        self.eval.validate()?;
        self.encoder.validate()?;
        self.sac.validate()?;
        self.pearl.validate()?;
        self.csp.validate()?;
        self.hyper.validate()
    }
}

/// The most worker threads a run may ask for.
pub const MAX_THREADS: usize = 256;

impl RunConfig {
    /// Checks the thread count and every section.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check::holds(
            "threads",
            self.threads,
            "in 1..=256",
            (1..=MAX_THREADS).contains(&self.threads),
        )?;
        self.train.validate()
    }

    /// Serialises as `config.toml`.
    pub fn to_toml(&self) -> String {
        let t = self.train.clone();
        let file = RunConfigFile {
            env: self.env.clone(),
            policy: self.policy,
            preset: self.preset.clone(),
            seed: self.seed,
            threads: self.threads,
            overrides: self.overrides.clone(),
            schedule: t.schedule,
            collect: t.collect,
            eval: t.eval,
            encoder: t.encoder,
            sac: t.sac,
            pearl: t.pearl,
            csp: t.csp,
            hyper: t.hyper,
        };
        toml::to_string(&file).expect("config serialises")
    }

    /// Parses `config.toml` (either format; see [`migrate_flat`]).
    pub fn from_toml(text: &str) -> Result<Self, ConfigError> {
        let table: toml::Table =
            toml::from_str(text).map_err(|e| ConfigError::Toml(e.to_string()))?;
        let f: RunConfigFile = from_table(migrate_flat(table)?)?;
        let c = Self {
            env: f.env,
            policy: f.policy,
            preset: f.preset,
            seed: f.seed,
            threads: f.threads,
            overrides: f.overrides,
            train: TrainConfig {
                schedule: f.schedule,
                collect: f.collect,
                eval: f.eval,
                encoder: f.encoder,
                sac: f.sac,
                pearl: f.pearl,
                csp: f.csp,
                hyper: f.hyper,
            },
        };
        c.validate()?;
        Ok(c)
    }
}

mod migrate;
#[cfg(test)]
mod tests;

pub use migrate::{FLAT_KEYS, migrate_flat};
