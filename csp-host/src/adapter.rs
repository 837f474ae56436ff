//! Adapters on the host: `csp export --adapter` writes a trained CSP agent's encoder, generator
//! and selector as a csp-core adapter blob, and `csp adapt` runs csp-core's adaptation (the code
//! a device runs) on logged transitions to make a policy bank without a simulator.
//!
//! Transitions files are a JSON array of `{"obs": [...], "action": [...], "reward": r,
//! "next_obs": [...]}` (a one-dimensional action may be a plain number; other keys are ignored),
//! or a CSV file whose header names the columns `obs_0..obs_{n-1}`, `action_0..action_{A-1}`,
//! `reward` and `next_obs_0..next_obs_{n-1}`, in any order (other columns are ignored).

use crate::bank::{BankError, HostBank};
use crate::io::write_atomic;
use crate::pearl::encoder::{Belief, ContextEncoder};
use crate::policies::csp::{CspPolicy, Generated, MaskMode, Selector};
use csp_core::adapt::{AdaptError, Posterior, Transition, Workspace, adapt_into};
use csp_core::adapter::{
    Adapter, AdapterError, AdapterSpec, LayerParams, MemberParams, WeightFormat, encode,
    encoded_len,
};
use csp_core::bank::{ActionMap, Context, MAX_CONTEXT_VALUES};
use std::path::Path;

/// A workspace for any adapter csp-core decodes (eight action dimensions of arch 1 at 32
/// inputs); about 150 KB, always boxed.
pub type HostWorkspace = Workspace<{ 8 * 1991 }, { 8 * 48 }>;

/// Errors of adapter files, transitions files and host adaptation.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum AdapterFileError {
    /// File-system failure.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The bytes are not a valid adapter.
    #[error("{path}: {source}{hint}")]
    Format {
        /// The file.
        path: String,
        /// What is wrong.
        source: AdapterError,
        /// A hint at what the file is instead.
        hint: String,
    },
    /// The agent cannot be written as an adapter.
    #[error("cannot write an adapter: {0}")]
    Unsupported(String),
    /// A transitions file that cannot be read as transitions.
    #[error("{path}: {why}")]
    Transitions {
        /// The file.
        path: String,
        /// What is wrong, with the position.
        why: String,
    },
    /// Adaptation refused a transition or could not make the policy.
    #[error("{0}")]
    Adapt(String),
    /// Writing the bank failed.
    #[error(transparent)]
    Bank(#[from] BankError),
}

/// The adapter blob of a trained CSP policy and its encoder, with unit action maps (every env
/// takes `[-1, 1]^A` and maps it onto its own box itself, as for exported banks), its weights
/// stored in `format`.
pub fn adapter_bytes(
    policy: &CspPolicy,
    encoder: &ContextEncoder,
    format: WeightFormat,
) -> Result<Vec<u8>, AdapterFileError> {
    if policy.config().selector != Selector::Path {
        return Err(AdapterFileError::Unsupported(
            "the L1 ablation has no path selector".into(),
        ));
    }
    if encoder.is_context_free() {
        return Err(AdapterFileError::Unsupported(
            "a context-free run has no encoder to infer a task with".into(),
        ));
    }
    let sizes = policy.sizes();
    let (n, a) = (sizes.obs_dim, sizes.action_dim);
    let use_next_obs = match encoder.input_dim() {
        d if d == 2 * n + a + 1 => true,
        d if d == n + a + 1 => false,
        d => {
            return Err(AdapterFileError::Unsupported(format!(
                "the encoder reads {d} values per transition, neither [s, a, r] nor [s, a, r, s']"
            )));
        }
    };
    let mlp = encoder.mlp();
    if mlp.relu_last() {
        return Err(AdapterFileError::Unsupported(
            "the encoder ends in a ReLU".into(),
        ));
    }
    let enc_sizes = mlp.sizes();
    let [constw, constb, score] = policy.generator_nets();
    let gen_sizes = constw.sizes();
    let maps = vec![ActionMap::UNIT; a];
    let spec = AdapterSpec {
        arch: *policy.arch(),
        n_actions: a,
        latent_dim: encoder.latent_dim(),
        use_next_obs,
        format,
        encoder_hidden: &enc_sizes[1..enc_sizes.len() - 1],
        generator_hidden: &gen_sizes[1..gen_sizes.len() - 1],
        maps: &maps,
    };
    fn layer<'l>((weights, biases): (&'l [f32], &'l [f32])) -> LayerParams<'l> {
        LayerParams { weights, biases }
    }
    let enc: Vec<LayerParams<'_>> = (0..enc_sizes.len() - 1)
        .map(|l| layer(mlp.layer(l)))
        .collect();
    let gl = gen_sizes.len() - 1;
    let nets: Vec<[Vec<LayerParams<'_>>; 3]> = (0..a)
        .map(|m| {
            [constw, constb, score].map(|e| (0..gl).map(|l| layer(e.member_layer(m, l))).collect())
        })
        .collect();
    let members: Vec<MemberParams<'_>> = nets
        .iter()
        .map(|[w, b, s]| MemberParams {
            constw: w,
            constb: b,
            score: s,
        })
        .collect();
    let unsupported = |e: AdapterError| AdapterFileError::Unsupported(e.to_string());
    let mut buf = vec![0u8; encoded_len(&spec).map_err(unsupported)?];
    let len = encode(&spec, &enc, &members, &mut buf).map_err(unsupported)?;
    buf.truncate(len);
    Ok(buf)
}

/// Writes adapter bytes to `path` atomically.
pub fn write_adapter(path: &Path, bytes: &[u8]) -> Result<(), AdapterFileError> {
    write_atomic(path, bytes).map_err(|source| AdapterFileError::Io {
        path: path.display().to_string(),
        source,
    })
}

/// Reads an adapter file and validates it (the bytes come back; decode them with
/// [`Adapter::decode`], which then cannot fail).
pub fn read_adapter(path: &Path) -> Result<Vec<u8>, AdapterFileError> {
    let bytes = std::fs::read(path).map_err(|source| AdapterFileError::Io {
        path: path.display().to_string(),
        source,
    })?;
    if let Err(source) = Adapter::decode(&bytes) {
        let head = &bytes[..bytes.len().min(8)];
        let hint = if head.is_empty() {
            " (the file is empty)"
        } else if head.starts_with(b"CSPC") {
            " (this is a training checkpoint: write an adapter with `csp export RUN --adapter FILE`)"
        } else if head.first().is_some_and(|b| *b == b'{' || *b == b'[') {
            " (this looks like a JSON file)"
        } else {
            ""
        };
        return Err(AdapterFileError::Format {
            path: path.display().to_string(),
            source,
            hint: hint.into(),
        });
    }
    Ok(bytes)
}

/// One logged transition.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct LoggedTransition {
    /// Observation before the step.
    pub obs: Vec<f32>,
    /// Action taken, in `[-1, 1]^A`.
    pub action: Vec<f32>,
    /// Reward in the env's own scale.
    pub reward: f32,
    /// Observation after the step.
    pub next_obs: Vec<f32>,
}

impl LoggedTransition {
    /// The csp-core view of it.
    pub fn view(&self) -> Transition<'_> {
        Transition {
            obs: &self.obs,
            action: &self.action,
            reward: self.reward,
            next_obs: &self.next_obs,
        }
    }
}

/// Writes transitions as the JSON array [`read_transitions`] reads, atomically.
pub fn write_transitions(path: &Path, ts: &[LoggedTransition]) -> Result<(), AdapterFileError> {
    let lines: Vec<String> = ts
        .iter()
        .map(|t| serde_json::to_string(t).expect("numbers serialise"))
        .collect();
    let text = format!("[\n{}\n]\n", lines.join(",\n"));
    write_atomic(path, text.as_bytes()).map_err(|source| AdapterFileError::Io {
        path: path.display().to_string(),
        source,
    })
}

/// Reads a transitions file (JSON, or CSV with a header; see the module docs) for an observation
/// size `n` and `a` action dimensions, checking every size and number.
pub fn read_transitions(
    path: &Path,
    n: usize,
    a: usize,
) -> Result<Vec<LoggedTransition>, AdapterFileError> {
    let text = std::fs::read_to_string(path).map_err(|source| AdapterFileError::Io {
        path: path.display().to_string(),
        source,
    })?;
    let err = |why: String| AdapterFileError::Transitions {
        path: path.display().to_string(),
        why,
    };
    let trimmed = text.trim_start();
    let ts = if trimmed.starts_with('[') {
        parse_json(trimmed, n, a).map_err(err)?
    } else if trimmed.is_empty() {
        return Err(err("the file is empty".into()));
    } else {
        parse_csv(&text, n, a).map_err(err)?
    };
    if ts.is_empty() {
        return Err(err("the file holds no transitions".into()));
    }
    Ok(ts)
}

/// Parses the JSON form.
pub fn parse_json(text: &str, n: usize, a: usize) -> Result<Vec<LoggedTransition>, String> {
    let value: serde_json::Value =
        serde_json::from_str(text).map_err(|e| format!("not valid JSON: {e}"))?;
    let list = value
        .as_array()
        .ok_or("expected a JSON array of transitions")?;
    list.iter()
        .enumerate()
        .map(|(i, v)| {
            let field = |key: &str| {
                v.get(key)
                    .ok_or_else(|| format!("transition {i}: no \"{key}\""))
            };
            let number = |key: &str, x: &serde_json::Value| {
                x.as_f64()
                    .map(|x| x as f32)
                    .ok_or_else(|| format!("transition {i}: \"{key}\" holds `{x}`, not a number"))
            };
            let vector = |key: &str, len: usize| -> Result<Vec<f32>, String> {
                match field(key)? {
                    serde_json::Value::Array(xs) if xs.len() == len => {
                        xs.iter().map(|x| number(key, x)).collect()
                    }
                    serde_json::Value::Array(xs) => Err(format!(
                        "transition {i}: \"{key}\" has {} values, the adapter takes {len}",
                        xs.len()
                    )),
                    x if len == 1 && key == "action" => Ok(vec![number(key, x)?]),
                    x => Err(format!(
                        "transition {i}: \"{key}\" must be an array of {len} numbers, not `{x}`"
                    )),
                }
            };
            if !v.is_object() {
                return Err(format!("transition {i} is `{v}`, not an object"));
            }
            Ok(LoggedTransition {
                obs: vector("obs", n)?,
                action: vector("action", a)?,
                reward: number("reward", field("reward")?)?,
                next_obs: vector("next_obs", n)?,
            })
        })
        .collect()
}

/// Parses the CSV form (header first).
pub fn parse_csv(text: &str, n: usize, a: usize) -> Result<Vec<LoggedTransition>, String> {
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    let (_, header) = lines.next().ok_or("the file is empty")?;
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    let column = |name: &str| {
        names.iter().position(|c| *c == name).ok_or_else(|| {
            format!(
                "the CSV header has no column `{name}` (it needs obs_0..obs_{}, action_0..action_{}, reward, next_obs_0..next_obs_{})",
                n - 1,
                a - 1,
                n - 1
            )
        })
    };
    let cols = |prefix: &str, len: usize| -> Result<Vec<usize>, String> {
        (0..len)
            .map(|k| {
                let name = format!("{prefix}_{k}");
                match column(&name) {
                    Err(_) if len == 1 && prefix == "action" => column("action"),
                    r => r,
                }
            })
            .collect()
    };
    let (obs, act, next) = (cols("obs", n)?, cols("action", a)?, cols("next_obs", n)?);
    let reward = column("reward")?;
    lines
        .map(|(ln, line)| {
            let cells: Vec<&str> = line.split(',').map(str::trim).collect();
            if cells.len() != names.len() {
                return Err(format!(
                    "line {}: {} values, the header names {}",
                    ln + 1,
                    cells.len(),
                    names.len()
                ));
            }
            let num = |c: usize| {
                cells[c].parse::<f32>().map_err(|_| {
                    format!(
                        "line {}, column `{}`: `{}` is not a number",
                        ln + 1,
                        names[c],
                        cells[c]
                    )
                })
            };
            let many = |cs: &[usize]| cs.iter().map(|&c| num(c)).collect::<Result<Vec<_>, _>>();
            Ok(LoggedTransition {
                obs: many(&obs)?,
                action: many(&act)?,
                reward: num(reward)?,
                next_obs: many(&next)?,
            })
        })
        .collect()
}

/// What one host adaptation made and measured.
#[derive(Debug)]
pub struct Adapted {
    /// The bank with the adapted policy.
    pub bank: Box<HostBank>,
    /// Transitions the posterior holds.
    pub transitions: u32,
    /// z, the posterior mean.
    pub z: Vec<f32>,
    /// The posterior variance per latent dimension (1 is the prior's).
    pub variance: Vec<f32>,
    /// The generated coefficients, `A x W`.
    pub weights: Vec<f32>,
    /// The selection probabilities, `A x W`.
    pub probs: Vec<f32>,
    /// The mask (`probability > 0.5`), `A x W`.
    pub mask: Vec<bool>,
    /// The generated biases, `A x B`.
    pub biases: Vec<f32>,
}

/// Adapts with csp-core on `transitions` (all of them, in order) into a new bank holding one
/// policy for context `id` with task `values`. Fewer than `min_transitions` is an error.
pub fn adapt_transitions(
    adapter_bytes: &[u8],
    transitions: &[LoggedTransition],
    min_transitions: u32,
    id: u32,
    values: &[f32],
) -> Result<Adapted, AdapterFileError> {
    let adapter = Adapter::decode(adapter_bytes).map_err(|source| AdapterFileError::Format {
        path: "adapter".into(),
        source,
        hint: String::new(),
    })?;
    let mut posterior = Posterior::for_adapter(&adapter);
    for (i, t) in transitions.iter().enumerate() {
        adapter
            .observe(&mut posterior, &t.view())
            .map_err(|e| AdapterFileError::Adapt(format!("transition {i}: {e}")))?;
    }
    if values.len() > MAX_CONTEXT_VALUES {
        return Err(AdapterFileError::Adapt(format!(
            "{} context values, a bank keeps at most {MAX_CONTEXT_VALUES}",
            values.len()
        )));
    }
    let mut ctx_values = heapless::Vec::new();
    for v in values {
        let _ = ctx_values.push(*v);
    }
    let context = Context {
        id,
        values: ctx_values,
    };
    let mut bank = Box::new(
        HostBank::new(*adapter.arch(), adapter.n_actions())
            .map_err(|e| AdapterFileError::Adapt(e.to_string()))?,
    );
    let mut ws = Box::new(HostWorkspace::new());
    adapt_into(
        &adapter,
        &posterior,
        min_transitions,
        &mut ws,
        &mut bank,
        context,
    )
    .map_err(|e| match e {
        AdaptError::TooFewTransitions { .. } => AdapterFileError::Adapt(format!(
            "{e} (--min-transitions sets the floor; a posterior from fewer is barely narrower than the prior)"
        )),
        e => AdapterFileError::Adapt(e.to_string()),
    })?;
    let l = adapter.latent_dim();
    let (mut z, mut variance) = (vec![0.0; l], vec![0.0; l]);
    posterior.mean(&mut z);
    posterior.variance(&mut variance);
    Ok(Adapted {
        bank,
        transitions: posterior.count(),
        z,
        variance,
        weights: ws.weights().to_vec(),
        probs: ws.probs().to_vec(),
        mask: ws.mask().to_vec(),
        biases: ws.biases().to_vec(),
    })
}

/// The trainer's own path for the same transitions, for comparison with csp-core's: the
/// encoder's batched posterior (its gemm forward), the generator at its mean and the 0.5
/// threshold mask.
pub fn trainer_reference(
    policy: &CspPolicy,
    encoder: &ContextEncoder,
    transitions: &[LoggedTransition],
) -> (Belief, Generated, Vec<bool>) {
    let use_next =
        encoder.input_dim() == 2 * policy.sizes().obs_dim + policy.sizes().action_dim + 1;
    let mut rows = Vec::new();
    for t in transitions {
        rows.extend_from_slice(&t.obs);
        rows.extend_from_slice(&t.action);
        rows.push(t.reward);
        if use_next {
            rows.extend_from_slice(&t.next_obs);
        }
    }
    let belief = encoder.belief(&rows);
    let g = policy.generate(&belief.mu);
    let mut rng = crate::nn::rng::seeded(0, 0);
    let mask = policy.make_mask(&g, MaskMode::Threshold, &mut rng);
    (belief, g, mask)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_and_csv_read_the_same_transitions() {
        let json = r#"[{"obs": [1, 2], "action": 0.5, "reward": 1, "next_obs": [3, 4], "x": 0},
                       {"obs": [5, 6], "action": [-1], "reward": -2.5, "next_obs": [7, 8]}]"#;
        let csv = "reward,obs_0,obs_1,action_0,next_obs_0,next_obs_1\n\
                   1,1,2,0.5,3,4\n\n-2.5,5,6,-1,7,8\n";
        let a = parse_json(json, 2, 1).unwrap();
        assert_eq!(a, parse_csv(csv, 2, 1).unwrap());
        assert_eq!(a[1].next_obs, vec![7.0, 8.0]);
        assert_eq!(a[0].action, vec![0.5]);
    }

    #[test]
    fn bad_transitions_are_named_by_position() {
        let bad = |text: &str| parse_json(text, 2, 1).unwrap_err();
        assert!(bad("{}").contains("array"));
        assert!(
            bad(r#"[{"obs": [1], "action": 0, "reward": 0, "next_obs": [1, 2]}]"#)
                .contains("transition 0: \"obs\" has 1 values")
        );
        assert!(
            bad(r#"[{"obs": [1, 2], "action": 0, "next_obs": [1, 2]}]"#).contains("no \"reward\"")
        );
        assert!(bad(r#"[1]"#).contains("not an object"));
        let csv = |text: &str| parse_csv(text, 2, 1).unwrap_err();
        assert!(csv("obs_0,obs_1,action_0,reward\n").contains("next_obs_0"));
        assert!(
            csv("obs_0,obs_1,action,reward,next_obs_0,next_obs_1\n1,2,x,0,1,2\n")
                .contains("line 2, column `action`: `x`")
        );
        assert!(csv("obs_0,obs_1,action,reward,next_obs_0,next_obs_1\n1,2\n").contains("line 2"));
    }
}
