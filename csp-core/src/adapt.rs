//! Adaptation on the device: from the device's own transitions to its own compiled policy, with
//! an [`Adapter`] and fixed buffers only.
//!
//! 1. Each transition `(s, a, r, s')` becomes a context row (`[s, a, r, s']`, or `[s, a, r]` for
//!    an encoder trained without the next observation) and the encoder gives its Gaussian factor
//!    `N(mu_i, var_i)`, `var_i = max(softplus(raw_i), 1e-7)`.
//! 2. The [`Posterior`] accumulates the factors online in O(1) memory: per latent dimension the
//!    sum of precisions `sum 1/var_i` and of precision-weighted means `sum mu_i/var_i`, in
//!    arrival order. Its variance is `1 / sum(1/var_i)` and its mean `var * sum(mu_i/var_i)`:
//!    the product of the factors, exactly the trainer's posterior (PEARL's), the same additions
//!    in the same order. Before any transition it is the unit prior `N(0, I)`. The trainer's
//!    posterior multiplies the factors only, not the prior as well, so neither does this one: the
//!    generator was trained on that z, and a prior factor would shift z by one unit of precision.
//! 3. z is the posterior mean (deterministic: no sample).
//! 4. The generator and selector give, per action dimension, W coefficients, B biases and W
//!    selection probabilities `sigmoid(logit)`.
//! 5. The mask keeps the paths whose selection probability exceeds 0.5: the export's
//!    `threshold` choice, the one deterministic choice that needs neither critics nor a
//!    simulator (`best-of-K` needs the critics, `rollout-best-of-K` new episodes).
//! 6. The masked network is compiled to its live paths and pushed into a bank; into a
//!    [`ServingBank`], the new bank is built in the spare slot and takes over in one step, and
//!    on any error the serving bank is unchanged.

use crate::adapter::{Adapter, MAX_CONTEXT, MAX_LATENT};
use crate::bank::{Context, MAX_ACTIONS, PolicyBank};
use crate::blob::ServingBank;
use crate::compile::CompileError;
use crate::dense::NetworkParams;

/// Why a transition was refused or a policy could not be made.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum AdaptError {
    /// The observation or next observation has the wrong number of values.
    ObservationLength,
    /// The action has the wrong number of values.
    ActionLength,
    /// A value of the transition is NaN or infinite, or the encoder's factor is (the
    /// transition is then not counted).
    NonFinite,
    /// An action value lies outside [-1, 1] (the policy's range; the env maps it onto its box).
    ActionOutOfRange,
    /// Fewer transitions than the caller asked for before trusting the posterior.
    TooFewTransitions {
        /// Transitions accumulated.
        have: u32,
        /// Transitions required.
        need: u32,
    },
    /// The posterior's latent size differs from the adapter's.
    LatentLength,
    /// The workspace's buffers are smaller than the adapter's networks need.
    Workspace,
    /// The generated policy could not be compiled into the bank.
    Compile(CompileError),
}

impl From<CompileError> for AdaptError {
    fn from(e: CompileError) -> Self {
        AdaptError::Compile(e)
    }
}

impl core::fmt::Display for AdaptError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            AdaptError::ObservationLength => {
                write!(f, "transition observation has the wrong length")
            }
            AdaptError::ActionLength => write!(f, "transition action has the wrong length"),
            AdaptError::NonFinite => write!(f, "transition holds a non-finite value"),
            AdaptError::ActionOutOfRange => write!(f, "transition action outside [-1, 1]"),
            AdaptError::TooFewTransitions { have, need } => write!(
                f,
                "too few transitions to adapt: {have}, at least {need} required"
            ),
            AdaptError::LatentLength => write!(f, "posterior size differs from the adapter's"),
            AdaptError::Workspace => write!(f, "adaptation workspace too small for the adapter"),
            AdaptError::Compile(e) => write!(f, "{e}"),
        }
    }
}

impl core::error::Error for AdaptError {}

/// One transition as the device sees it (or a log holds it).
#[derive(Clone, Copy, Debug)]
pub struct Transition<'t> {
    /// Observation before the step.
    pub obs: &'t [f32],
    /// Action taken, in `[-1, 1]^A`.
    pub action: &'t [f32],
    /// Reward in the env's own scale.
    pub reward: f32,
    /// Observation after the step.
    pub next_obs: &'t [f32],
}

/// The online product-of-Gaussians posterior over the latent, O(1) in the transitions.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Posterior {
    precision: [f32; MAX_LATENT],
    weighted_mean: [f32; MAX_LATENT],
    latent: u8,
    count: u32,
}

impl Posterior {
    /// The unit prior over a latent of `latent_dim` values (clamped to `1..=MAX_LATENT`).
    pub const fn new(latent_dim: usize) -> Self {
        let l = if latent_dim == 0 {
            1
        } else if latent_dim > MAX_LATENT {
            MAX_LATENT
        } else {
            latent_dim
        };
        Self {
            precision: [0.0; MAX_LATENT],
            weighted_mean: [0.0; MAX_LATENT],
            latent: l as u8,
            count: 0,
        }
    }

    /// The prior for `adapter`'s latent.
    pub fn for_adapter(adapter: &Adapter<'_>) -> Self {
        Self::new(adapter.latent_dim())
    }

    /// Latent size.
    pub fn latent_dim(&self) -> usize {
        self.latent as usize
    }

    /// Transitions accumulated.
    pub fn count(&self) -> u32 {
        self.count
    }

    /// Forgets every transition: the prior again.
    pub fn reset(&mut self) {
        *self = Self::new(self.latent_dim());
    }

    /// Multiplies in one factor `N(mu, var)` (variances already clamped). A factor that would
    /// make a sum non-finite is refused and nothing changes.
    pub fn push_factor(&mut self, mu: &[f32], var: &[f32]) -> Result<(), AdaptError> {
        let l = self.latent_dim();
        if mu.len() != l || var.len() != l {
            return Err(AdaptError::LatentLength);
        }
        let (mut p, mut w) = (self.precision, self.weighted_mean);
        for d in 0..l {
            // The trainer's order: `1 / v` and `m / v`, each added to its sum.
            p[d] += 1.0 / var[d];
            w[d] += mu[d] / var[d];
            if !(p[d].is_finite() && w[d].is_finite()) {
                return Err(AdaptError::NonFinite);
            }
        }
        self.precision = p;
        self.weighted_mean = w;
        self.count = self.count.saturating_add(1);
        Ok(())
    }

    /// The posterior variance per latent dimension (1 before any transition).
    pub fn variance(&self, out: &mut [f32]) {
        for (o, p) in out.iter_mut().zip(&self.precision[..self.latent_dim()]) {
            *o = if self.count == 0 { 1.0 } else { 1.0 / p };
        }
    }

    /// The posterior mean per latent dimension (0 before any transition): the latent z the
    /// device adapts with.
    pub fn mean(&self, out: &mut [f32]) {
        let l = self.latent_dim();
        for ((o, p), w) in out
            .iter_mut()
            .zip(&self.precision[..l])
            .zip(&self.weighted_mean[..l])
        {
            *o = if self.count == 0 { 0.0 } else { (1.0 / p) * w };
        }
    }
}

impl Adapter<'_> {
    /// The context row of a transition: `[s, a, r, s']` (or `[s, a, r]`), checked.
    pub fn context_row(
        &self,
        t: &Transition<'_>,
        row: &mut [f32; MAX_CONTEXT],
    ) -> Result<usize, AdaptError> {
        let n = self.n_obs();
        if t.obs.len() != n || (self.use_next_obs() && t.next_obs.len() != n) {
            return Err(AdaptError::ObservationLength);
        }
        if t.action.len() != self.n_actions() {
            return Err(AdaptError::ActionLength);
        }
        let next: &[f32] = if self.use_next_obs() { t.next_obs } else { &[] };
        let values = t.obs.iter().chain(t.action).chain([&t.reward]).chain(next);
        let mut len = 0;
        for (r, v) in row.iter_mut().zip(values) {
            if !v.is_finite() {
                return Err(AdaptError::NonFinite);
            }
            *r = *v;
            len += 1;
        }
        if t.action.iter().any(|a| !(-1.0..=1.0).contains(a)) {
            return Err(AdaptError::ActionOutOfRange);
        }
        Ok(len)
    }

    /// Encodes one transition and multiplies its factor into `posterior`. A refused transition
    /// (wrong length, non-finite value, action out of range) leaves the posterior unchanged.
    pub fn observe(&self, posterior: &mut Posterior, t: &Transition<'_>) -> Result<(), AdaptError> {
        let l = self.latent_dim();
        if posterior.latent_dim() != l {
            return Err(AdaptError::LatentLength);
        }
        let mut row = [0.0f32; MAX_CONTEXT];
        let len = self.context_row(t, &mut row)?;
        let (mut mu, mut var) = ([0.0f32; MAX_LATENT], [0.0f32; MAX_LATENT]);
        if !self.encode_row(&row[..len], &mut mu[..l], &mut var[..l]) {
            return Err(AdaptError::ObservationLength);
        }
        if mu[..l].iter().chain(&var[..l]).any(|v| !v.is_finite()) {
            return Err(AdaptError::NonFinite);
        }
        posterior.push_factor(&mu[..l], &var[..l])
    }
}

/// The generated policy of one latent: per action dimension (one after another) coefficients,
/// selection probabilities, the mask and biases, in fixed buffers of `NW >= A x W` and
/// `NB >= A x B` values.
#[derive(Clone, Debug)]
pub struct Workspace<const NW: usize, const NB: usize> {
    weights: [f32; NW],
    probs: [f32; NW],
    mask: [bool; NW],
    biases: [f32; NB],
    z: [f32; MAX_LATENT],
    n_weights: usize,
    n_biases: usize,
    latent: usize,
}

impl<const NW: usize, const NB: usize> Workspace<NW, NB> {
    /// An empty workspace.
    pub const fn new() -> Self {
        Self {
            weights: [0.0; NW],
            probs: [0.0; NW],
            mask: [false; NW],
            biases: [0.0; NB],
            z: [0.0; MAX_LATENT],
            n_weights: 0,
            n_biases: 0,
            latent: 0,
        }
    }

    /// Generates the policy of latent `z`: coefficients, biases, selection probabilities and the
    /// mask `probability > 0.5` for every action dimension.
    pub fn generate(&mut self, adapter: &Adapter<'_>, z: &[f32]) -> Result<(), AdaptError> {
        let (w, b, a) = (
            adapter.arch().num_weights(),
            adapter.arch().num_biases(),
            adapter.n_actions(),
        );
        if a * w > NW || a * b > NB {
            return Err(AdaptError::Workspace);
        }
        if z.len() != adapter.latent_dim() {
            return Err(AdaptError::LatentLength);
        }
        for d in 0..a {
            let (ws, bs) = (d * w..(d + 1) * w, d * b..(d + 1) * b);
            let ok = adapter.generator(d, 0, z, &mut self.weights[ws.clone()])
                && adapter.generator(d, 1, z, &mut self.biases[bs])
                && adapter.generator(d, 2, z, &mut self.probs[ws.clone()]);
            if !ok {
                return Err(AdaptError::Workspace);
            }
            for (p, m) in self.probs[ws.clone()]
                .iter_mut()
                .zip(&mut self.mask[ws.clone()])
            {
                // The trainer's `1 / (1 + exp(-logit))`.
                *p = 1.0 / (1.0 + libm::expf(-*p));
                *m = *p > 0.5;
            }
        }
        self.n_weights = a * w;
        self.n_biases = a * b;
        self.latent = z.len();
        self.z[..z.len()].copy_from_slice(z);
        Ok(())
    }

    /// Generates the policy of `posterior`'s mean (see [`Workspace::generate`]).
    pub fn generate_from(
        &mut self,
        adapter: &Adapter<'_>,
        posterior: &Posterior,
    ) -> Result<(), AdaptError> {
        let mut z = [0.0f32; MAX_LATENT];
        let l = posterior.latent_dim();
        posterior.mean(&mut z[..l]);
        self.generate(adapter, &z[..l])
    }

    /// The latent of the last generation.
    pub fn z(&self) -> &[f32] {
        &self.z[..self.latent]
    }

    /// Generated coefficients, `A x W`.
    pub fn weights(&self) -> &[f32] {
        &self.weights[..self.n_weights]
    }

    /// Selection probabilities, `A x W`.
    pub fn probs(&self) -> &[f32] {
        &self.probs[..self.n_weights]
    }

    /// The mask (`probability > 0.5`), `A x W`.
    pub fn mask(&self) -> &[bool] {
        &self.mask[..self.n_weights]
    }

    /// Generated biases, `A x B`.
    pub fn biases(&self) -> &[f32] {
        &self.biases[..self.n_biases]
    }

    /// Compiles the last generated policy for `context` and appends it to `bank`, whose
    /// architecture and action dimensions must be the adapter's. On error the bank is unchanged.
    pub fn push_into<const P: usize, const N: usize>(
        &self,
        adapter: &Adapter<'_>,
        bank: &mut PolicyBank<P, N>,
        context: Context,
    ) -> Result<usize, AdaptError> {
        let arch = adapter.arch();
        let (w, b, a) = (arch.num_weights(), arch.num_biases(), adapter.n_actions());
        if self.n_weights != a * w || self.n_biases != a * b {
            return Err(AdaptError::Workspace);
        }
        if bank.n_actions() != a {
            return Err(AdaptError::Compile(CompileError::Shape));
        }
        let nets: [NetworkParams<'_>; MAX_ACTIONS] = core::array::from_fn(|d| {
            let d = d.min(a - 1);
            NetworkParams {
                weights: &self.weights[d * w..(d + 1) * w],
                mask: &self.mask[d * w..(d + 1) * w],
                biases: &self.biases[d * b..(d + 1) * b],
            }
        });
        Ok(bank.push_compiled(arch, context, &nets[..a], adapter.maps())?)
    }
}

impl<const NW: usize, const NB: usize> Default for Workspace<NW, NB> {
    fn default() -> Self {
        Self::new()
    }
}

/// What the new serving bank holds besides the adapted policy.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Keep {
    /// Only the adapted policy.
    Nothing,
    /// Every policy of the serving bank too (a duplicate context id is an error).
    Serving,
}

impl<const P: usize, const N: usize> PolicyBank<P, N> {
    /// Makes this bank an empty one for `adapter`'s architecture and action dimensions, or a
    /// copy of `from` (whose header must match), without moving a bank through the stack.
    fn reset_for(&mut self, adapter: &Adapter<'_>, from: Option<&Self>) -> Result<(), AdaptError> {
        self.clear();
        self.header.arch = *adapter.arch();
        self.header.n_actions = adapter.n_actions() as u8;
        let Some(src) = from else {
            return Ok(());
        };
        if src.header != self.header {
            return Err(AdaptError::Compile(CompileError::ArchMismatch));
        }
        // Same capacities, so the copies always fit.
        for p in &src.policies {
            let _ = self.policies.push(p.clone());
        }
        let _ = self.programs.extend_from_slice(&src.programs);
        let _ = self.nodes.extend_from_slice(&src.nodes);
        let _ = self.units.extend_from_slice(&src.units);
        let _ = self.terms.extend_from_slice(&src.terms);
        Ok(())
    }
}

/// Adapts into `bank`: checks that `posterior` holds at least `min_transitions`, generates the
/// policy of its mean into `ws` and pushes it for `context`. On error the bank is unchanged.
pub fn adapt_into<const P: usize, const N: usize, const NW: usize, const NB: usize>(
    adapter: &Adapter<'_>,
    posterior: &Posterior,
    min_transitions: u32,
    ws: &mut Workspace<NW, NB>,
    bank: &mut PolicyBank<P, N>,
    context: Context,
) -> Result<usize, AdaptError> {
    if posterior.count() < min_transitions {
        return Err(AdaptError::TooFewTransitions {
            have: posterior.count(),
            need: min_transitions,
        });
    }
    if posterior.latent_dim() != adapter.latent_dim() {
        return Err(AdaptError::LatentLength);
    }
    ws.generate_from(adapter, posterior)?;
    ws.push_into(adapter, bank, context)
}

impl<const P: usize, const N: usize> ServingBank<P, N> {
    /// Adapts into the spare bank (see [`adapt_into`]), which holds the adapted policy and, with
    /// [`Keep::Serving`], the serving bank's policies; on success it becomes the serving bank in
    /// one step. On any error the serving bank is unchanged and goes on serving.
    pub fn adapt<const NW: usize, const NB: usize>(
        &mut self,
        adapter: &Adapter<'_>,
        posterior: &Posterior,
        min_transitions: u32,
        ws: &mut Workspace<NW, NB>,
        context: Context,
        keep: Keep,
    ) -> Result<(), AdaptError> {
        self.update_with(|serving, spare| {
            let from = (keep == Keep::Serving).then_some(serving);
            spare.reset_for(adapter, from)?;
            adapt_into(adapter, posterior, min_transitions, ws, spare, context).map(|_| ())
        })
    }
}
