//! `csp probe`: a fresh policy trained against a finished run's frozen critics, encoder and
//! replay data.
//!
//! A run that does not learn a skill leaves two questions: did it never see the data that shows
//! the skill's value (an exploration question), or could its policy not follow critics that do
//! know it (an optimisation question)? The probe separates them. It keeps everything of the
//! donor run but the policy: the critics and the encoder stay as trained and are never updated,
//! the replay buffers stay as collected, and a freshly initialised policy of any kind takes SAC's
//! policy steps ([`crate::sac::Sac::policy_step`]) against them, on the donor's schedule (CSP's
//! annealing advances one iteration per `schedule.num_train_steps_per_itr` steps). Its
//! evaluations use the donor's protocol and encoder on the donor's test tasks.
//!
//! Crossing donors and policies answers both questions: a fresh CSP policy against the critics
//! of a PEARL run that runs shows whether CSP's policy can follow them, and a fresh PEARL policy
//! against the critics of a CSP run that stood shows whether those critics know that running
//! pays.

use super::{
    Agent, STREAM_INIT, TrainError, Trainer, build_policy, evaluate_agent, mean_score, sample_batch,
};
use crate::config::RunConfig;
use crate::policies::{AnyPolicy, PolicyKind, PolicySizes};
use crate::sac::Sac;

/// The ChaCha stream of the probe's minibatches and policy noise (apart from the donor's).
pub const STREAM_PROBE: u64 = 7;

/// What to probe.
#[derive(Clone, Debug)]
pub struct ProbeOptions {
    /// The fresh policy's kind (a trained one: csp, pearl or hyper).
    pub policy: PolicyKind,
    /// Policy steps in all.
    pub steps: usize,
    /// Evaluate every this many steps (and before the first).
    pub eval_every: usize,
    /// Seed of the fresh policy's initialisation, the minibatches and the evaluations.
    pub seed: u64,
    /// Start from the donor's own policy and its optimiser state instead of a fresh policy (the
    /// same kind only): the run continued with its critics, encoder and data frozen.
    pub warm: bool,
    /// `SECTION.KEY=VALUE` overrides over the donor's configuration (the fresh policy's section,
    /// `sac.alpha`, `sac.policy_lr`, `eval.*`, `schedule.batch_size` or `schedule.meta_batch`).
    pub overrides: Vec<String>,
}

/// One row of the probe's curve: the policy terms averaged over the steps since the last row,
/// and the evaluation at `step`.
#[derive(Clone, Debug, PartialEq)]
pub struct ProbeRow {
    /// Policy steps done.
    pub step: usize,
    /// The schedule's iteration at `step` (CSP's annealing; with `warm` it continues the
    /// donor's).
    pub iteration: usize,
    /// `policy_loss`, `log_pi`, `q_pi` and the policy's own terms, averaged over the block
    /// (empty in the row before the first step).
    pub terms: Vec<(&'static str, f64)>,
    /// Mean test return.
    pub test_return: Option<f64>,
    /// Mean return on `eval.train_tasks` random train tasks.
    pub train_return: Option<f64>,
    /// CSP: mean selected paths per action dimension of the last evaluated rollout mask.
    pub selected_paths: Option<f64>,
}

impl ProbeRow {
    /// The block's mean of the term `name` (none in the row before the first step).
    pub fn term(&self, name: &str) -> Option<f64> {
        self.terms.iter().find(|(n, _)| *n == name).map(|(_, v)| *v)
    }
}

/// A donor run with a fresh policy in place of its own.
pub struct Probe {
    donor: Trainer,
    cfg: RunConfig,
    agent: Agent,
    sac: Sac,
    opts: ProbeOptions,
    rng: crate::nn::rng::Rng,
    /// The schedule's iteration at step 0: the donor's next one with `warm`, otherwise 0.
    first_iteration: usize,
}

impl Probe {
    /// The fresh policy of `opts` beside the donor's critics, encoder and buffers. Refuses an
    /// untrained donor or policy kind, and bad overrides, before anything runs.
    pub fn new(donor: Trainer, opts: ProbeOptions) -> Result<Self, TrainError> {
        let Some(donor_nets) = donor.agent.nets.clone() else {
            return Err(TrainError::Probe(format!(
                "the donor run's policy ({}) has no critics to probe",
                donor.cfg.policy.name()
            )));
        };
        let mut cfg = donor.cfg.clone();
        cfg.policy = opts.policy;
        cfg.seed = opts.seed;
        cfg.train = cfg.train.with_overrides(&opts.overrides)?;
        cfg.overrides.extend(opts.overrides.iter().cloned());
        cfg.validate()?;
        if opts.steps == 0 || opts.eval_every == 0 {
            return Err(TrainError::Probe(
                "--steps and --eval-every must be at least 1".into(),
            ));
        }
        let sizes = PolicySizes {
            obs_dim: donor.env.obs_dim(),
            action_dim: donor.env.action_dim(),
            latent_dim: donor_nets.encoder.latent_dim(),
        };
        let policy = if opts.warm {
            if opts.policy != donor.cfg.policy {
                return Err(TrainError::Probe(format!(
                    "--warm continues the donor's own policy ({}), not a {} policy",
                    donor.cfg.policy.name(),
                    opts.policy.name()
                )));
            }
            let mut p = donor.agent.policy.clone();
            // The donor's policy keeps its parameters but takes the probe's settings; only CSP
            // has settings that leave the shapes alone.
            match &mut p {
                AnyPolicy::Csp(csp) => csp
                    .set_config(cfg.train.csp.clone())
                    .map_err(TrainError::Probe)?,
                _ if cfg.train.pearl != donor.cfg.train.pearl
                    || cfg.train.hyper != donor.cfg.train.hyper =>
                {
                    return Err(TrainError::Probe(
                        "--warm keeps the donor's pearl and hyper settings".into(),
                    ));
                }
                _ => {}
            }
            p
        } else {
            let mut init = crate::nn::rng::seeded(opts.seed, STREAM_INIT);
            build_policy(
                opts.policy,
                &cfg.env,
                &cfg.train,
                sizes,
                &mut init,
                &donor.device,
            )?
        };
        let Some(p) = policy.trainable() else {
            return Err(TrainError::Probe(format!(
                "{} is not a trained policy; probe csp, pearl or hyper",
                opts.policy.name()
            )));
        };
        let mut sac = Sac::new(&cfg.train.sac, &cfg.train.encoder, &donor_nets, p);
        if opts.warm
            && let Some(state) = donor.state.sac.as_ref().map(Sac::state)
        {
            sac.load_state(&state)?;
        } else if let Some(donor_sac) = donor.state.sac.as_ref() {
            // A fresh policy still meets the critics at the entropy weight they learned with.
            sac.adopt_alpha(donor_sac);
        }
        let agent = Agent {
            policy,
            nets: Some(donor_nets),
        };
        let rng = crate::nn::rng::seeded(opts.seed, STREAM_PROBE);
        let first_iteration = if opts.warm { donor.state.iteration } else { 0 };
        Ok(Self {
            first_iteration,
            donor,
            cfg,
            agent,
            sac,
            opts,
            rng,
        })
    }

    /// The probe's configuration (the donor's, with the fresh policy's kind, seed and overrides).
    pub fn config(&self) -> &RunConfig {
        &self.cfg
    }

    /// The agent: the fresh policy with the donor's critics and encoder.
    pub fn agent(&self) -> &Agent {
        &self.agent
    }

    /// Runs every step on the donor's worker threads, calling `progress` after each row.
    pub fn run(
        &mut self,
        mut progress: impl FnMut(&ProbeRow) + Send,
    ) -> Result<Vec<ProbeRow>, TrainError> {
        let pool = std::sync::Arc::clone(&self.donor.pool);
        pool.install(|| {
            let mut rows = vec![self.evaluate(0, Vec::new())?];
            progress(&rows[0]);
            let mut done = 0;
            while done < self.opts.steps {
                let block = self.opts.eval_every.min(self.opts.steps - done);
                let terms = self.steps(done, block)?;
                done += block;
                let row = self.evaluate(done, terms)?;
                progress(&row);
                rows.push(row);
            }
            Ok(rows)
        })
    }

    /// `block` policy steps from step `first`; each term averaged over them, or an error at the
    /// first step whose loss is not finite (the fresh policy diverged).
    fn steps(
        &mut self,
        first: usize,
        block: usize,
    ) -> Result<Vec<(&'static str, f64)>, TrainError> {
        let per_itr = self.cfg.train.schedule.num_train_steps_per_itr.max(1);
        let ntrain = self.donor.env.num_train_tasks();
        let nets = self.agent.nets.as_ref().expect("the donor's critics");
        let policy = self.agent.policy.trainable_mut().expect("a trained policy");
        let mut sums: Vec<(&'static str, f64)> = Vec::new();
        for k in first..first + block {
            policy.begin_iteration(self.first_iteration + k / per_itr);
            let s = &self.donor.state;
            let batch = sample_batch(
                &self.cfg.train,
                (&s.rl_buffer, &s.enc_buffer),
                &mut self.rng,
                ntrain,
            );
            let stats =
                self.sac
                    .policy_step(policy, nets, &batch, &mut self.rng, &self.donor.device);
            if let Some((term, value)) = stats.first_non_finite() {
                return Err(TrainError::Probe(format!(
                    "the fresh policy diverged at step {k}: `{term}` is {value} ({}); a smaller \
                     `sac.policy_lr` trains more gently",
                    super::batch_note(batch.is_finite())
                )));
            }
            if sums.is_empty() {
                sums = stats.terms.iter().map(|(n, _)| (*n, 0.0)).collect();
            }
            for ((_, acc), (_, v)) in sums.iter_mut().zip(&stats.terms) {
                *acc += f64::from(*v);
            }
        }
        let n = block.max(1) as f64;
        Ok(sums.into_iter().map(|(name, s)| (name, s / n)).collect())
    }

    /// The evaluation row at `step`.
    fn evaluate(
        &mut self,
        step: usize,
        terms: Vec<(&'static str, f64)>,
    ) -> Result<ProbeRow, TrainError> {
        let per_itr = self.cfg.train.schedule.num_train_steps_per_itr.max(1);
        let iteration = self.first_iteration + step / per_itr;
        if let Some(p) = self.agent.policy.trainable_mut() {
            p.begin_iteration(iteration);
        }
        let (test, train) = evaluate_agent(
            &self.cfg,
            self.donor.env.as_mut(),
            &mut self.agent,
            step as u64 + 1,
            true,
        )?;
        let selected_paths = match &self.agent.policy {
            AnyPolicy::Csp(csp) => Some(csp.rollout_selected_paths()),
            _ => None,
        };
        Ok(ProbeRow {
            step,
            iteration,
            terms,
            test_return: mean_score(&test),
            train_return: mean_score(&train),
            selected_paths,
        })
    }
}

/// The rows as CSV: `step,iteration,test_return,train_return,selected_paths`, then each term.
pub fn csv(rows: &[ProbeRow]) -> String {
    let names: Vec<&str> = rows
        .iter()
        .find(|r| !r.terms.is_empty())
        .map(|r| r.terms.iter().map(|(n, _)| *n).collect())
        .unwrap_or_default();
    let mut out = String::from("step,iteration,test_return,train_return,selected_paths");
    for n in &names {
        out.push(',');
        out.push_str(n);
    }
    out.push('\n');
    let opt = |v: Option<f64>| v.map(|x| x.to_string()).unwrap_or_default();
    for r in rows {
        out.push_str(&format!(
            "{},{},{},{},{}",
            r.step,
            r.iteration,
            opt(r.test_return),
            opt(r.train_return),
            opt(r.selected_paths)
        ));
        for n in &names {
            out.push(',');
            out.push_str(&opt(r.term(n)));
        }
        out.push('\n');
    }
    out
}
