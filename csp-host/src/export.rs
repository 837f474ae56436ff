//! `csp export`: from a trained CSP agent to a policy bank, one compiled policy per task.
//!
//! For each chosen task the agent collects context exactly as the evaluation protocol does
//! (docs/design.md section 11): trajectories with deterministic actions, z resampled from the current
//! belief after each, until `num_exp_traj_eval` trajectories are done; then the posterior is
//! inferred from the whole online context and z is sampled from it. The generator and selector
//! give the coefficients and selection probabilities for that z, and a mask is chosen:
//! - `bernoulli`: one Bernoulli sample, as the authors' rollouts do;
//! - `threshold`: the weights whose probability exceeds 0.5;
//! - `best-of-K`: K Bernoulli samples, the one with the highest mean `min(Q1, Q2)(s, a(s), z)` over
//!   the collected context's states (judged without new interaction);
//! - `rollout-best-of-K`: K Bernoulli samples, each compiled and run for one episode on the task,
//!   the one with the best return (judged by new interaction, as a host with the simulator can).
//!
//! Every choice is compiled with csp-core and run on its own task (deterministic, from fresh
//! resets), beside the full agent (the same posterior z, its own Bernoulli mask per episode).

use crate::adapt::{CrossMatrix, Posteriors, compiled_cross};
use crate::bank::{BankEntry, BankError, HostBank, build_bank};
use crate::envs::MetaEnv;
use crate::nn::rng::{Rng, seeded};
use crate::nn::{infer_device, tensor2, to_vec};
use crate::pearl::buffer::Batch;
use crate::pearl::encoder::Belief;
use crate::pearl::sampler::rollout;
use crate::policies::Actor;
use crate::policies::csp::{CspPolicy, Generated, MaskMode};
use crate::train::{CspAgent, RunDir, TrainError};
use csp_core::bank::{ActionMap, PolicyRef};
use rand::RngCore;
use std::path::Path;

/// Which tasks to export.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TaskSet {
    /// The test tasks (the last ones of the env's list).
    Test,
    /// The train tasks.
    Train,
    /// Every task.
    All,
}

/// Which online context a task's posterior is inferred from before its policy is made.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[non_exhaustive]
pub enum ContextSource {
    /// The evaluation protocol's exploration alone: `eval.num_exp_traj_eval` trajectories, each
    /// on a fresh prior sample of z.
    #[default]
    Exploration,
    /// The evaluation protocol's whole online context: the exploration trajectories, then
    /// trajectories on posterior samples (the posterior inferred again after each) until
    /// `eval.num_steps_per_eval` steps (and at least the exploration), as `csp eval` and the
    /// trainer's evaluation collect it.
    Protocol,
}

/// How the exported mask is chosen (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MaskChoice {
    /// One Bernoulli sample.
    Bernoulli,
    /// Probability above 0.5.
    Threshold,
    /// Best of K Bernoulli samples by the critics on the collected context.
    BestOf(usize),
    /// Best of K Bernoulli samples by the return of one episode of each, compiled, on the task
    /// (new interaction; the reported returns come from other episodes).
    RolloutBestOf(usize),
}

impl MaskChoice {
    /// Parses `bernoulli`, `threshold`, `best-of-K` or `rollout-best-of-K`.
    pub fn parse(s: &str) -> Option<Self> {
        let k = |rest: &str| rest.parse().ok().filter(|k: &usize| *k > 0);
        match s {
            "bernoulli" => Some(Self::Bernoulli),
            "threshold" => Some(Self::Threshold),
            _ => {
                if let Some(rest) = s.strip_prefix("rollout-best-of-") {
                    k(rest).map(Self::RolloutBestOf)
                } else {
                    s.strip_prefix("best-of-").and_then(k).map(Self::BestOf)
                }
            }
        }
    }

    /// The name [`MaskChoice::parse`] reads.
    pub fn name(&self) -> String {
        match self {
            Self::Bernoulli => "bernoulli".into(),
            Self::Threshold => "threshold".into(),
            Self::BestOf(k) => format!("best-of-{k}"),
            Self::RolloutBestOf(k) => format!("rollout-best-of-{k}"),
        }
    }
}

/// Errors of an export.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ExportError {
    /// Loading or running the agent failed.
    #[error(transparent)]
    Train(#[from] TrainError),
    /// Building the bank failed.
    #[error(transparent)]
    Bank(#[from] BankError),
    /// An env failure.
    #[error(transparent)]
    Env(#[from] crate::envs::EnvError),
    /// Measuring the adaptation gain failed.
    #[error(transparent)]
    Adapt(#[from] crate::adapt::AdaptError),
    /// A request that does not fit the run (an action dimension it lacks, a sweep of no axes).
    #[error("{0}")]
    Invalid(String),
}

/// The outcome on one task.
#[derive(Clone, Debug)]
pub struct ExportRow {
    /// Task index (the context id in the bank).
    pub task: usize,
    /// Task parameters, for display.
    pub task_name: String,
    /// Mean return of the full agent (posterior z, Bernoulli masks).
    pub agent_return: f64,
    /// Mean return of each compiled choice, in the order of [`ExportReport::choices`].
    pub exported_returns: Vec<f64>,
    /// Selected paths per action dimension of the chosen policy.
    pub selected_paths: Vec<usize>,
}

/// What an export measured.
#[derive(Clone, Debug)]
pub struct ExportReport {
    /// The mask choices that were compiled and run; the first is the one written to the bank.
    pub choices: Vec<MaskChoice>,
    /// One row per task.
    pub rows: Vec<ExportRow>,
    /// Episodes per return.
    pub episodes: usize,
    /// Table 2's "selected paths": valid edges per action dimension, averaged over tasks and
    /// action dimensions (of the exported mask).
    pub selected_paths: f64,
    /// Table 2's "mostly selected": per action dimension, the edges valid in at least 90% of the
    /// exported tasks, averaged over action dimensions.
    pub mostly_selected: f64,
    /// How far one Bernoulli mask (the authors' rollouts and evaluation) strays from the
    /// threshold mask, on the exported tasks' selection probabilities.
    pub mask_noise: MaskNoise,
    /// Each exported task run with each exported policy of the bank (the adaptation gain).
    pub cross: CrossMatrix,
    /// The full agent on each task with each task's inferred z, where asked for.
    pub agent_cross: Option<CrossMatrix>,
    /// The posterior inferred on each exported task.
    pub posteriors: Posteriors,
}

impl ExportReport {
    /// Mean agent return over tasks.
    pub fn agent_mean(&self) -> f64 {
        mean(self.rows.iter().map(|r| r.agent_return))
    }

    /// Mean return of choice `i` over tasks.
    pub fn exported_mean(&self, i: usize) -> f64 {
        mean(self.rows.iter().map(|r| r.exported_returns[i]))
    }
}

/// What one Bernoulli mask changes against the threshold mask (probability above 0.5), per
/// action dimension, averaged over the tasks: the full agent samples such a mask for every
/// trajectory, the threshold bank does not.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MaskNoise {
    /// Expected selected weights (probability above 0.5) that a sample drops.
    pub dropped: f64,
    /// Expected unselected weights that a sample switches on.
    pub switched_on: f64,
    /// The largest generated weight magnitude among the unselected weights of any task.
    pub largest_unselected: f32,
}

/// [`MaskNoise`] of generated probabilities and weights, `A x W` per task.
pub fn mask_noise<'g>(action_dim: usize, tasks: impl Iterator<Item = &'g Generated>) -> MaskNoise {
    let mut out = MaskNoise::default();
    let mut n = 0usize;
    for g in tasks {
        n += 1;
        for (&p, &w) in g.probs.iter().zip(&g.weights) {
            if p > 0.5 {
                out.dropped += f64::from(1.0 - p);
            } else {
                out.switched_on += f64::from(p);
                out.largest_unselected = out.largest_unselected.max(w.abs());
            }
        }
    }
    let per = (n * action_dim.max(1)).max(1) as f64;
    out.dropped /= per;
    out.switched_on /= per;
    out
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    s / n.max(1) as f64
}

/// The action boxes of the env's action dimensions. Every env takes `[-1, 1]^A` and maps it onto
/// its own box itself, so the exported policy emits `[-1, 1]`.
fn action_maps(env: &dyn MetaEnv) -> Vec<ActionMap> {
    vec![ActionMap::UNIT; env.action_dim()]
}

/// Runs a compiled policy on the env's current task for one episode from a reset seeded by `seed`.
pub fn run_compiled<const P: usize, const N: usize>(
    env: &mut dyn MetaEnv,
    policy: &PolicyRef<'_, P, N>,
    max_path_length: usize,
    seed: u64,
) -> Result<f64, crate::envs::EnvError> {
    let mut obs = env.reset(seed);
    let mut action = vec![0.0f32; env.action_dim()];
    let mut ret = 0.0;
    for _ in 0..max_path_length {
        if policy.act(&obs, &mut action).is_err() {
            // A non-finite observation ends the episode: the compiled policy has no action for it.
            break;
        }
        let step = env.step(&action)?;
        ret += step.reward;
        obs = step.obs;
        if step.terminated || step.truncated {
            break;
        }
    }
    Ok(ret)
}

/// Exports the CSP agent in `dir` for `tasks`. `choices[0]` goes into the bank; every choice is
/// measured, and the bank's policies are crossed with the tasks (each task run with every task's
/// policy). With `agent_cross` the full agent is crossed too (each task with every task's z).
/// Returns the bank and the report.
pub fn export_run(
    dir: &Path,
    tasks: TaskSet,
    choices: &[MaskChoice],
    episodes: usize,
    seed: u64,
    agent_cross: bool,
    source: ContextSource,
) -> Result<(Box<HostBank>, ExportReport), ExportError> {
    let CspAgent {
        cfg,
        mut env,
        policy: mut csp,
        nets,
    } = CspAgent::load(&RunDir::open(dir))?;
    let t = cfg.train.clone();
    let max_path_length = t.collect.max_path_length;
    let ntrain = env.num_train_tasks();
    let ntasks = env.tasks().len();
    let indices: Vec<usize> = match tasks {
        TaskSet::Test => (ntrain..ntasks).collect(),
        TaskSet::Train => (0..ntrain).collect(),
        TaskSet::All => (0..ntasks).collect(),
    };
    let mut rng = seeded(seed, 0xE9_0127);
    let maps = action_maps(env.as_ref());
    let mut entries_data: Vec<(usize, Vec<f32>, Generated, Vec<bool>)> = Vec::new();
    let mut rows = Vec::new();
    let mut zs = Vec::new();
    let mut beliefs = Vec::new();
    let (encoder, qf) = (&nets.encoder, &nets.qf);
    let episodes = episodes.max(1);
    for &task in &indices {
        env.set_task(task)?;
        let task_def = env.tasks()[task].clone();
        // Collect context as the protocol does, with the agent itself.
        let (z, context, belief) =
            posterior_sample(env.as_mut(), &mut csp, encoder, &t, source, &mut rng)?;
        beliefs.push(belief);
        // The full agent on the posterior z.
        let mut agent = 0.0;
        for _ in 0..episodes {
            csp.set_rollout_z(&z, &mut rng);
            agent += rollout(env.as_mut(), &mut csp, max_path_length, true, &mut rng)
                .map_err(TrainError::from)?
                .ret;
        }
        let g = csp.generate(&z);
        let judge = MaskJudge {
            states: &context.obs,
            z: &z,
            qf,
            maps: &maps,
            max_path_length,
        };
        let masks: Vec<Vec<bool>> = choices
            .iter()
            .map(|c| choose_mask(&csp, &g, *c, &judge, env.as_mut(), &mut rng))
            .collect::<Result<_, _>>()?;
        let values: Vec<f32> = task_def.params.iter().map(|(_, v)| *v as f32).collect();
        let mut exported = Vec::new();
        for mask in &masks {
            let bank = compile_one(&csp, &maps, task as u32, &values, &g, mask)?;
            let p = bank.policy(0).expect("one policy");
            let mut r = 0.0;
            for _ in 0..episodes {
                r += run_compiled(env.as_mut(), &p, max_path_length, rng.next_u64())?;
            }
            exported.push(r / episodes as f64);
        }
        let w = csp.arch().num_weights();
        let selected_paths = (0..maps.len())
            .map(|d| {
                csp_core::compile::selected_paths(csp.arch(), &masks[0][d * w..(d + 1) * w])
                    .unwrap_or(0)
            })
            .collect();
        rows.push(ExportRow {
            task,
            task_name: task_def.to_string(),
            agent_return: agent / episodes as f64,
            exported_returns: exported,
            selected_paths,
        });
        entries_data.push((
            task,
            values,
            g,
            masks.into_iter().next().unwrap_or_default(),
        ));
        zs.push(z);
    }
    let entries: Vec<BankEntry<'_>> = entries_data
        .iter()
        .map(|(task, values, g, mask)| BankEntry {
            id: *task as u32,
            values,
            weights: &g.weights,
            mask,
            biases: &g.biases,
        })
        .collect();
    let bank = build_bank(csp.arch(), &maps, &entries)?;
    let (selected_paths, mostly_selected) = path_statistics(
        csp.arch(),
        maps.len(),
        entries_data.iter().map(|(_, _, _, m)| m.as_slice()),
    );
    let mask_noise = mask_noise(maps.len(), entries_data.iter().map(|(_, _, g, _)| g));
    let report_names: Vec<String> = rows.iter().map(|r| r.task_name.clone()).collect();
    let cross = compiled_cross(
        env.as_mut(),
        &bank,
        &indices,
        max_path_length,
        episodes,
        seed,
    )?;
    let agent_cross = if agent_cross {
        let m = crate::adapt::agent_cross(
            env.as_mut(),
            &mut csp,
            crate::adapt::CrossBy::Latent(&zs),
            &indices,
            max_path_length,
            episodes,
            seed,
        )?;
        Some(m)
    } else {
        None
    };
    Ok((
        bank,
        ExportReport {
            choices: choices.to_vec(),
            rows,
            episodes,
            selected_paths,
            mostly_selected,
            mask_noise,
            posteriors: Posteriors {
                tasks: indices.clone(),
                names: report_names,
                beliefs,
            },
            cross,
            agent_cross,
        },
    ))
}

/// Collects context on the env's current task as the evaluation protocol does (trajectories with
/// deterministic actions; `source` says how many and on which z), infers the posterior from the
/// whole online context and samples z from it. Returns z, the context and the posterior.
pub(crate) fn posterior_sample(
    env: &mut dyn MetaEnv,
    policy: &mut dyn Actor,
    encoder: &crate::pearl::encoder::ContextEncoder,
    t: &crate::config::TrainConfig,
    source: ContextSource,
    rng: &mut Rng,
) -> Result<(Vec<f32>, Batch, Belief), TrainError> {
    let rows = |c: &Batch| c.context_rows(t.encoder.use_next_obs_in_context);
    let mut belief = encoder.prior();
    policy.set_rollout_z(&belief.sample(rng), rng);
    let mut context = Batch::default();
    let (mut trajectories, mut steps) = (0, 0);
    loop {
        let path =
            rollout(env, policy, t.collect.max_path_length, true, rng).map_err(TrainError::from)?;
        path.transitions.iter().for_each(|tr| context.push(tr));
        (trajectories, steps) = (trajectories + 1, steps + path.len());
        let explored = trajectories >= t.eval.num_exp_traj_eval;
        // The protocol's order: a sample of the current belief after every trajectory, then,
        // once the exploration is done, the posterior of everything so far.
        policy.set_rollout_z(&belief.sample(rng), rng);
        match source {
            ContextSource::Exploration if explored => break,
            ContextSource::Protocol if explored && steps >= t.eval.num_steps_per_eval => break,
            _ => {}
        }
        if explored {
            belief = encoder.belief(&rows(&context));
            policy.set_rollout_z(&belief.sample(rng), rng);
        }
    }
    let posterior = encoder.belief(&rows(&context));
    Ok((posterior.sample(rng), context, posterior))
}

/// Mean over `states` of `min(Q1, Q2)(s, tanh(mean(s)), z)` for a mask.
fn critic_score(
    csp: &CspPolicy,
    g: &Generated,
    mask: &[bool],
    states: &[f32],
    z: &[f32],
    qf: &crate::nn::Ensemble,
) -> f64 {
    let n = csp.sizes().obs_dim;
    let rows = states.len() / n;
    if rows == 0 {
        return 0.0;
    }
    let mut x = Vec::with_capacity(rows * (n + csp.sizes().action_dim + z.len()));
    for s in states.chunks(n) {
        x.extend_from_slice(s);
        x.extend(csp.symbolic_means(g, mask, s).iter().map(|m| m.tanh()));
        x.extend_from_slice(z);
    }
    let cols = x.len() / rows;
    let q = to_vec(qf.forward_shared(tensor2(x, rows, cols, &infer_device()), true));
    let (q1, q2) = q.split_at(rows);
    q1.iter()
        .zip(q2)
        .map(|(a, b)| a.min(*b) as f64)
        .sum::<f64>()
        / rows as f64
}

/// A bank of the one policy `g` with `mask` gives, context `id` with task `values`.
fn compile_one(
    csp: &CspPolicy,
    maps: &[ActionMap],
    id: u32,
    values: &[f32],
    g: &Generated,
    mask: &[bool],
) -> Result<Box<HostBank>, BankError> {
    build_bank(
        csp.arch(),
        maps,
        &[BankEntry {
            id,
            values,
            weights: &g.weights,
            mask,
            biases: &g.biases,
        }],
    )
}

/// What judges a mask: the collected context's states and the latent (for the critics), and the
/// env on the task with its episode limit (for rollouts).
/// Scores one candidate mask (higher is better), drawing what it needs from the stream.
type MaskScore<'s> = dyn FnMut(&[bool], &mut Rng) -> Result<f64, ExportError> + 's;

struct MaskJudge<'a> {
    states: &'a [f32],
    z: &'a [f32],
    qf: &'a crate::nn::Ensemble,
    maps: &'a [ActionMap],
    max_path_length: usize,
}

fn choose_mask(
    csp: &CspPolicy,
    g: &Generated,
    choice: MaskChoice,
    judge: &MaskJudge<'_>,
    env: &mut dyn MetaEnv,
    rng: &mut Rng,
) -> Result<Vec<bool>, ExportError> {
    let mut best_of = |k: usize, score: &mut MaskScore<'_>| -> Result<Vec<bool>, ExportError> {
        let mut best: Option<(f64, Vec<bool>)> = None;
        for _ in 0..k {
            let m = csp.make_mask(g, MaskMode::Bernoulli, rng);
            let s = score(&m, rng)?;
            if best.as_ref().is_none_or(|(b, _)| s > *b) {
                best = Some((s, m));
            }
        }
        Ok(best.map(|(_, m)| m).unwrap_or_default())
    };
    match choice {
        MaskChoice::Bernoulli => Ok(csp.make_mask(g, MaskMode::Bernoulli, rng)),
        MaskChoice::Threshold => Ok(csp.make_mask(g, MaskMode::Threshold, rng)),
        MaskChoice::BestOf(k) => best_of(k, &mut |m, _| {
            Ok(critic_score(csp, g, m, judge.states, judge.z, judge.qf))
        }),
        MaskChoice::RolloutBestOf(k) => best_of(k, &mut |m, rng| {
            let bank = compile_one(csp, judge.maps, 0, &[], g, m)?;
            let p = bank.policy(0).expect("one policy");
            Ok(run_compiled(
                env,
                &p,
                judge.max_path_length,
                rng.next_u64(),
            )?)
        }),
    }
}

/// Table 2's path statistics over a set of masks (each `A x W`): mean selected paths per action
/// dimension, and the mean over action dimensions of the edges valid in at least 90% of masks.
pub fn path_statistics<'m>(
    arch: &csp_core::Arch,
    action_dim: usize,
    masks: impl Iterator<Item = &'m [bool]>,
) -> (f64, f64) {
    let w = arch.num_weights();
    let mut counts = vec![0usize; action_dim * w];
    let mut total = 0usize;
    let mut tasks = 0usize;
    let mut flags = vec![false; w];
    for mask in masks {
        tasks += 1;
        for d in 0..action_dim {
            total += csp_core::compile::valid_edges(arch, &mask[d * w..(d + 1) * w], &mut flags)
                .unwrap_or(0);
            for (c, f) in counts[d * w..(d + 1) * w].iter_mut().zip(&flags) {
                *c += usize::from(*f);
            }
        }
    }
    if tasks == 0 {
        return (0.0, 0.0);
    }
    let selected = total as f64 / (tasks * action_dim) as f64;
    let mostly = counts
        .iter()
        .filter(|c| (**c as f64) >= 0.9 * tasks as f64)
        .count() as f64
        / action_dim as f64;
    (selected, mostly)
}

#[cfg(test)]
mod tests {
    use super::*;
    use csp_core::{Arch, ArchKind};

    #[test]
    fn mask_choices_parse_and_name_themselves() {
        for c in [
            MaskChoice::Bernoulli,
            MaskChoice::Threshold,
            MaskChoice::BestOf(8),
            MaskChoice::RolloutBestOf(3),
        ] {
            assert_eq!(MaskChoice::parse(&c.name()), Some(c));
        }
        assert_eq!(
            MaskChoice::parse("rollout-best-of-16"),
            Some(MaskChoice::RolloutBestOf(16))
        );
        for bad in [
            "best-of-0",
            "rollout-best-of-0",
            "rollout-best-of-",
            "best-of-x",
            "best",
        ] {
            assert_eq!(MaskChoice::parse(bad), None, "{bad}");
        }
    }

    #[test]
    fn path_statistics_count_selected_and_mostly_selected() {
        let arch = Arch::new(ArchKind::Arranged0, 4).unwrap();
        let out = arch.weight_offset(6);
        let mut a = vec![false; arch.num_weights()];
        a[out + 2] = true; // theta
        a[out + 3] = true; // theta_dot
        let mut b = a.clone();
        b[out] = true; // x, in one task of two
        let mut dead = a.clone();
        dead[0] = true; // a layer-1 weight whose mul never reaches the output: not a path
        let (sel, mostly) = path_statistics(&arch, 1, [a.as_slice(), b.as_slice()].into_iter());
        assert_eq!((sel, mostly), (2.5, 2.0));
        let (sel, mostly) = path_statistics(&arch, 1, [dead.as_slice()].into_iter());
        assert_eq!((sel, mostly), (2.0, 2.0));
    }

    #[test]
    fn mask_noise_counts_what_a_sample_changes() {
        // Two tasks, two action dims of three weights each.
        let task = |probs: [f32; 6], weights: [f32; 6]| Generated {
            weights: weights.to_vec(),
            probs: probs.to_vec(),
            biases: Vec::new(),
        };
        let a = task(
            [0.9, 0.01, 0.02, 0.75, 0.5, 0.0],
            [1.0, -0.4, 0.1, 2.0, 0.3, 9.0],
        );
        let b = task(
            [0.99, 0.1, 0.0, 1.0, 0.25, 0.0],
            [1.0, 0.2, -0.7, 2.0, 0.1, 0.0],
        );
        let n = mask_noise(2, [&a, &b].into_iter());
        // Dropped: (0.1 + 0.25) + (0.01 + 0) over 4 task-dims; switched on: (0.03 + 0.5) +
        // (0.1 + 0.25) over 4; 0.5 is not above the threshold, so it counts as unselected.
        assert!((n.dropped - 0.36 / 4.0).abs() < 1e-6, "{n:?}");
        assert!((n.switched_on - 0.88 / 4.0).abs() < 1e-6, "{n:?}");
        assert_eq!(n.largest_unselected, 9.0);
        assert_eq!(mask_noise(2, std::iter::empty()), MaskNoise::default());
    }
}

/// A sweep axis: a task parameter and its grid values.
#[derive(Clone, Debug, PartialEq)]
pub struct SweepAxis {
    /// Task parameter name.
    pub name: String,
    /// Grid values, ascending.
    pub values: Vec<f64>,
}

impl SweepAxis {
    /// Parses `name=lo:hi:count`.
    pub fn parse(s: &str) -> Option<Self> {
        let (name, range) = s.split_once('=')?;
        let mut it = range.split(':');
        let lo: f64 = it.next()?.parse().ok()?;
        let hi: f64 = it.next()?.parse().ok()?;
        let count: usize = it.next()?.parse().ok()?;
        if it.next().is_some() || count == 0 || lo.is_nan() || hi.is_nan() || lo > hi {
            return None;
        }
        let values = (0..count)
            .map(|i| {
                if count == 1 {
                    lo
                } else {
                    lo + (hi - lo) * i as f64 / (count - 1) as f64
                }
            })
            .collect();
        Some(Self {
            name: name.to_string(),
            values,
        })
    }
}

/// One grid point of a sweep: the task values and the compiled policy's linear coefficients on
/// each observation input (of one action dimension's output unit) and its constant.
#[derive(Clone, Debug, PartialEq)]
pub struct SweepPoint {
    /// Value of each axis.
    pub at: Vec<f64>,
    /// Coefficient per observation input (0 where the formula has no direct term).
    pub coefs: Vec<f32>,
    /// The constant: folded terms plus the bias.
    pub constant: f32,
    /// Whether the formula has operator nodes beyond the linear terms.
    pub nonlinear: bool,
    /// Selected paths of the action dimension.
    pub paths: usize,
    /// Mean return of the compiled policy on the point's task (`episodes` deterministic
    /// episodes).
    pub ret: f64,
}

/// What a sweep reads: one or two axes, the mask choice, the action dimension whose formula is
/// taken apart, and the episodes each point's compiled policy runs.
#[derive(Clone, Debug)]
pub struct SweepSpec {
    /// One or two task parameters with their grid values; parameters not on an axis keep their
    /// Gymnasium default.
    pub axes: Vec<SweepAxis>,
    /// How the mask is chosen.
    pub choice: MaskChoice,
    /// The action dimension whose coefficients are recorded.
    pub action_dim: usize,
    /// Episodes per point for the return.
    pub episodes: usize,
    /// Seed of the context collection, masks and episodes.
    pub seed: u64,
    /// Which online context each point's posterior is inferred from.
    pub context: ContextSource,
}

/// Sweeps a CSP run over a grid of one or two task parameters: at each point the task is made,
/// z is inferred from experience collected in it (as the protocol does), and the generated policy
/// (mask by `spec.choice`) is compiled, its coefficients recorded (the paper's Figure 5) and its
/// return measured. Points run with the last axis outermost.
pub fn sweep(dir: &Path, spec: &SweepSpec) -> Result<Vec<SweepPoint>, ExportError> {
    let CspAgent {
        cfg,
        mut env,
        policy: mut csp,
        nets,
    } = CspAgent::load(&RunDir::open(dir))?;
    let t = cfg.train.clone();
    let env_spec = crate::envs::env_spec(&cfg.env)?;
    if spec.action_dim >= env.action_dim() {
        return Err(ExportError::Invalid(format!(
            "action dimension {} does not exist: {} has {} (0..{})",
            spec.action_dim,
            cfg.env,
            env.action_dim(),
            env.action_dim()
        )));
    }
    let (encoder, qf) = (&nets.encoder, &nets.qf);
    let maps = action_maps(env.as_ref());
    let mut rng = seeded(spec.seed, 0x5EE9);
    let grid: Vec<Vec<f64>> = match spec.axes.as_slice() {
        [x] => x.values.iter().map(|&v| vec![v]).collect(),
        [x, y] => y
            .values
            .iter()
            .flat_map(|&yv| x.values.iter().map(move |&xv| vec![xv, yv]))
            .collect(),
        _ => {
            return Err(ExportError::Invalid("a sweep takes one or two axes".into()));
        }
    };
    let mut points = Vec::with_capacity(grid.len());
    for at in grid {
        let obj = spec
            .axes
            .iter()
            .zip(&at)
            .map(|(a, v)| (a.name.clone(), serde_json::Value::from(*v)))
            .collect();
        let task = env_spec.task_from_json(&serde_json::Value::Object(obj))?;
        env.set_task_params(&task)?;
        let (z, context, _) =
            posterior_sample(env.as_mut(), &mut csp, encoder, &t, spec.context, &mut rng)?;
        let g = csp.generate(&z);
        let judge = MaskJudge {
            states: &context.obs,
            z: &z,
            qf,
            maps: &maps,
            max_path_length: t.collect.max_path_length,
        };
        let mask = choose_mask(&csp, &g, spec.choice, &judge, env.as_mut(), &mut rng)?;
        let bank = compile_one(&csp, &maps, 0, &[], &g, &mask)?;
        let policy = bank.policy(0).expect("one policy");
        let episodes = spec.episodes.max(1);
        let mut ret = 0.0;
        for _ in 0..episodes {
            ret += run_compiled(
                env.as_mut(),
                &policy,
                t.collect.max_path_length,
                rng.next_u64(),
            )?;
        }
        let mut point = linear_part(&bank, spec.action_dim, at);
        point.ret = ret / episodes as f64;
        points.push(point);
    }
    Ok(points)
}

/// The linear coefficients of the first policy's action dimension `dim`.
fn linear_part(bank: &HostBank, dim: usize, at: Vec<f64>) -> SweepPoint {
    let n = bank.n_obs();
    let p = bank.policy(0).expect("one policy");
    let prog = p.program(dim).expect("the action dim exists");
    let out = bank.units()[prog.output_unit as usize];
    let mut coefs = vec![0.0f32; n];
    let mut constant = out.init;
    let s = out.first_term as usize;
    for t in &bank.terms()[s..s + out.n_terms as usize] {
        if t.src == csp_core::bank::CONST_SRC {
            constant += t.coef;
        } else if (t.src as usize) < n {
            coefs[t.src as usize] += t.coef;
        }
    }
    SweepPoint {
        at,
        coefs,
        constant: constant + out.bias,
        nonlinear: prog.n_nodes > 0,
        paths: p.selected_paths(dim).unwrap_or(0),
        ret: 0.0,
    }
}
