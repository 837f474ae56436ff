//! A run's memory, estimated from its configuration before anything is allocated, so that a
//! setting the machine cannot hold (`--set schedule.meta_batch=100000000000`) is refused with
//! the key that asks for it, instead of the process aborting on an allocation failure halfway
//! through making the run folder.
//!
//! The estimate is an upper bound of the three parts that grow with the settings: parameters
//! (with their gradients and Adam moments, and the critics' targets), the activations one
//! gradient step keeps for backpropagation, and the replay buffers at the end of the run (they
//! grow with what they hold, up to their capacity).

use crate::config::RunConfig;
use crate::policies::PolicyKind;

/// What a run needs, by part.
#[derive(Clone, Debug, PartialEq)]
pub struct MemoryEstimate {
    /// Bytes of parameters, gradients, optimiser moments and target critics.
    pub parameters: f64,
    /// Bytes of one gradient step's activations (autodiff keeps them for the backward pass).
    pub activations: f64,
    /// Bytes of both replay buffers of every train task at the end of the run.
    pub buffers: f64,
}

impl MemoryEstimate {
    /// All parts.
    pub fn total(&self) -> f64 {
        self.parameters + self.activations + self.buffers
    }

    /// The configuration keys of the largest part, as an error names them.
    pub fn largest_part_keys(&self, policy: PolicyKind) -> &'static str {
        if self.buffers >= self.parameters && self.buffers >= self.activations {
            "schedule.replay_buffer_size"
        } else if self.activations >= self.parameters {
            "schedule.meta_batch / schedule.batch_size"
        } else {
            match policy {
                PolicyKind::Pearl => "sac.q_hidden / pearl.hidden",
                PolicyKind::Csp => "sac.q_hidden / csp.context_hidden",
                PolicyKind::Hyper => "sac.q_hidden / hyper.hidden",
                PolicyKind::Lqr => "sac.q_hidden",
            }
        }
    }
}

/// Weights and biases of a dense net of `sizes`, per member.
fn dense_params(sizes: &[f64]) -> f64 {
    sizes.windows(2).map(|w| (w[0] + 1.0) * w[1]).sum()
}

fn layers(first: usize, hidden: &[usize], last: usize) -> Vec<f64> {
    std::iter::once(first)
        .chain(hidden.iter().copied())
        .chain(std::iter::once(last))
        .map(|v| v as f64)
        .collect()
}

/// The estimate of `cfg` for an env of `obs_dim`, `action_dim` and `train_tasks` train tasks.
/// Sizes are `f64` so that absurd settings overflow nothing.
pub fn estimate(
    cfg: &RunConfig,
    obs_dim: usize,
    action_dim: usize,
    train_tasks: usize,
) -> MemoryEstimate {
    const F32: f64 = 4.0;
    let t = &cfg.train;
    let (n, a, l) = (
        obs_dim as f64,
        action_dim as f64,
        t.encoder.latent_dim as f64,
    );
    if cfg.policy == PolicyKind::Lqr {
        return MemoryEstimate {
            parameters: 0.0,
            activations: 0.0,
            buffers: 0.0,
        };
    }
    let ctx = t.encoder.context_dim(obs_dim, action_dim);
    let critic = 2.0
        * dense_params(&layers(
            obs_dim + action_dim + t.encoder.latent_dim,
            &t.sac.q_hidden,
            1,
        ));
    let encoder = dense_params(&layers(ctx, &t.encoder.hidden, 2 * t.encoder.latent_dim));
    // Policy parameters, and the widest per-row activation of its forward pass.
    let (policy, policy_row) = match cfg.policy {
        PolicyKind::Pearl => {
            let sizes = layers(
                obs_dim + t.encoder.latent_dim,
                &t.pearl.hidden,
                2 * action_dim,
            );
            (dense_params(&sizes), sizes.iter().sum::<f64>())
        }
        PolicyKind::Csp => {
            let c = &t.csp;
            // The arch's weight count grows as 48 n + 455 at most (arch1).
            let w = 48.0 * n + 455.0;
            let h = c.context_hidden as f64;
            let generators = 3.0 * a * dense_params(&[l, h, h, w]);
            let sh = c.std_hidden as f64;
            let std = dense_params(&[n + l, sh, sh, sh, a]);
            (generators + std, c.sample_num as f64 * a * (w + 3.0 * sh))
        }
        PolicyKind::Hyper => {
            let c = &t.hyper;
            let (h, r) = (c.primary_hidden as f64, c.hidden as f64);
            let heads = (r + 1.0) * (n * h + h + h * 2.0 * a + 2.0 * a);
            let trunk = (l + 1.0) * r + c.blocks as f64 * 2.0 * (r + 1.0) * r;
            (heads + trunk, h + 2.0 * a)
        }
        PolicyKind::Lqr => unreachable!("returned above"),
    };
    // Value, gradient and two Adam moments per parameter; the critics' targets once more.
    let parameters = F32 * (4.0 * (policy + critic + encoder) + critic);
    let rows = t.schedule.meta_batch as f64 * t.schedule.batch_size as f64;
    let q_width: f64 = t.sac.q_hidden.iter().map(|&h| h as f64).sum::<f64>() + n + a + l;
    let context_rows = t.schedule.meta_batch as f64 * t.encoder.embedding_batch_size as f64;
    let enc_width: f64 = t.encoder.hidden.iter().map(|&h| h as f64).sum::<f64>() + ctx as f64;
    // Three critic passes (target, loss, policy loss) of two members, pre- and post-activation.
    let activations = F32
        * (rows * (3.0 * 2.0 * 2.0 * q_width + 2.0 * policy_row) + 2.0 * context_rows * enc_width);
    // Rows the buffers can hold: what the whole run collects (each trajectory may overshoot a
    // request by one path), and never more than their capacity.
    let c = &t.collect;
    let (tasks, cap) = (train_tasks as f64, t.schedule.replay_buffer_size as f64);
    let path = c.max_path_length as f64;
    let initial = tasks * (c.num_initial_steps as f64 + path);
    let visits = t.schedule.num_iterations as f64 * c.num_tasks_sample as f64;
    let per_visit = c.num_steps_prior as f64 + c.num_extra_rl_steps_posterior as f64 + 2.0 * path;
    let rl_rows = (tasks * cap).min(initial + visits * per_visit);
    // The encoder buffer of a task is cleared before each visit's prior data.
    let enc_rows = (tasks * cap).min(initial + tasks * (c.num_steps_prior as f64 + path));
    let row_bytes = F32 * (2.0 * n + a + 2.0);
    let buffers = (rl_rows + enc_rows) * row_bytes;
    MemoryEstimate {
        parameters,
        activations,
        buffers,
    }
}

/// Bytes of memory this machine has available (Linux's `MemAvailable`), if known.
pub fn available_bytes() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024.0)
}

/// `bytes` for a person: `1.2 GB`, `340 MB`.
pub fn human(bytes: f64) -> String {
    if bytes >= 1e12 {
        format!("{:.1} TB", bytes / 1e12)
    } else if bytes >= 1e9 {
        format!("{:.1} GB", bytes / 1e9)
    } else {
        format!("{:.0} MB", bytes / 1e6)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::TrainConfig;

    fn cfg(policy: PolicyKind, sets: &[&str]) -> RunConfig {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        RunConfig {
            env: "cartpole-fl-ood".into(),
            policy,
            preset: "quick".into(),
            seed: 0,
            threads: 1,
            overrides: sets.clone(),
            train: TrainConfig::resolve("cartpole-fl-ood", "quick", &sets).unwrap(),
        }
    }

    #[test]
    fn the_presets_fit_and_absurd_settings_do_not() {
        for p in [PolicyKind::Pearl, PolicyKind::Csp, PolicyKind::Hyper] {
            let e = estimate(&cfg(p, &[]), 4, 1, 40);
            assert!(e.total() < 200e6, "{p}: {e:?}");
        }
        let e = estimate(
            &cfg(PolicyKind::Csp, &["schedule.meta_batch=100000000000"]),
            4,
            1,
            40,
        );
        assert!(e.activations > 800e9, "{e:?}");
        assert_eq!(
            e.largest_part_keys(PolicyKind::Csp),
            "schedule.meta_batch / schedule.batch_size"
        );
        let e = estimate(
            &cfg(PolicyKind::Pearl, &["sac.q_hidden=100000,100000"]),
            4,
            1,
            40,
        );
        assert!(e.parameters > 40e9, "{e:?}");
        assert_eq!(
            e.largest_part_keys(PolicyKind::Pearl),
            "sac.q_hidden / pearl.hidden"
        );
        let e = estimate(
            &cfg(PolicyKind::Csp, &["schedule.num_iterations=1000000000"]),
            4,
            1,
            40,
        );
        // The buffers stop at their capacity: 10^6 rows per task, two buffers.
        assert!(e.buffers <= 2.0 * 40.0 * 1e6 * 4.0 * 11.0, "{e:?}");
        assert_eq!(
            e.largest_part_keys(PolicyKind::Csp),
            "schedule.replay_buffer_size"
        );
        assert_eq!(human(8.0e11), "800.0 GB");
    }
}
