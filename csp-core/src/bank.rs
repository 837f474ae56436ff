//! Compiled policies and the bank that holds one per context.
//!
//! A compiled policy keeps only the live paths of the masked network (see [`crate::compile`]). Each
//! action dimension is a small program: a list of operator nodes, each fed by linear units, each a
//! list of terms `coef * slot` (or a folded constant), and one output unit. All policies of a bank
//! share fixed-capacity pools, so the bank needs no allocator and switching context is an index
//! change: no allocation, no decoding.

use crate::arch::{Arch, MAX_OPS};
use crate::error::{CapacityError, EvalError};
use crate::ops::Op;
use crate::softfloat::{fadd, fmul};
use heapless::Vec;
use serde::{Deserialize, Serialize};

/// Largest number of action dimensions of one policy.
pub const MAX_ACTIONS: usize = 8;
/// Largest number of context values recorded with a policy.
pub const MAX_CONTEXT_VALUES: usize = 8;
/// `Term::src` value that marks a folded constant (its `coef` is the constant).
pub const CONST_SRC: u16 = u16::MAX;

/// Affine map from the squashed action `tanh(expr)` in `[-1, 1]` onto the env's action box, as
/// rlkit's `NormalizedBoxEnv` maps it: `low + (a + 1) * 0.5 * (high - low)`, then clipped. A
/// symmetric box `[-h, h]` maps as `a * h`, the same value without the rounding of the general
/// form, so the unit box is exactly the identity (the host envs map the same way).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActionMap {
    /// Lower end of the env's action box.
    pub low: f32,
    /// Upper end of the env's action box.
    pub high: f32,
}

impl ActionMap {
    /// The identity map onto `[-1, 1]`.
    pub const UNIT: Self = Self {
        low: -1.0,
        high: 1.0,
    };

    /// Maps `a` in `[-1, 1]` onto `[low, high]`.
    #[inline]
    // Not `f32::clamp`: it panics on an inverted box, and this must not panic on any input.
    #[allow(clippy::manual_clamp)]
    pub fn apply(&self, a: f32) -> f32 {
        let a = if a < -1.0 {
            -1.0
        } else if a > 1.0 {
            1.0
        } else {
            a
        };
        if self.low == -self.high {
            // |a| <= 1, so a * high lies in the box: no second clip.
            return a * self.high;
        }
        let y = self.low + (a + 1.0) * 0.5 * (self.high - self.low);
        if y < self.low {
            self.low
        } else if y > self.high {
            self.high
        } else {
            y
        }
    }

    /// Whether this is the identity onto `[-1, 1]` (the printer then leaves it out).
    pub fn is_unit(&self) -> bool {
        *self == Self::UNIT
    }
}

/// One term of a linear unit: `coef * value[src]`, or the constant `coef` when `src == CONST_SRC`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Term {
    /// Value slot: `< n_obs` an observation, else `n_obs + node` an earlier node's output.
    pub src: u16,
    /// The weight (or the folded constant).
    pub coef: f32,
}

/// A linear unit: `((init + terms...) + bias)`, summed in order as the dense network sums.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Unit {
    /// Accumulator start: 0 plus the constant terms that precede the first live term.
    pub init: f32,
    /// Index of the first term in the bank's term pool.
    pub first_term: u32,
    /// Number of terms.
    pub n_terms: u16,
    /// The unit's bias, added last.
    pub bias: f32,
}

/// An operator node fed by `op.arity()` consecutive units.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Node {
    /// The operator.
    pub op: Op,
    /// Index of its first unit in the bank's unit pool.
    pub first_unit: u32,
}

/// The program of one action dimension.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Program {
    /// Index of the first node in the bank's node pool.
    pub first_node: u32,
    /// Number of nodes; node `i` writes slot `n_obs + i`.
    pub n_nodes: u16,
    /// Index of the output unit in the unit pool.
    pub output_unit: u32,
    /// Map of `tanh(output)` onto the env's action box.
    pub map: ActionMap,
}

/// What a policy was made for: the task id and the task's context values (for example force and
/// length for CartPole).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Context {
    /// Context id the application selects the policy by.
    pub id: u32,
    /// The task parameters the policy was generated for.
    pub values: Vec<f32, MAX_CONTEXT_VALUES>,
}

/// One policy of the bank: its context and its first action program.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyEntry {
    /// The context.
    pub context: Context,
    /// Index of its first program; the policy has `n_actions` consecutive programs.
    pub first_program: u32,
}

/// Architecture and sizes shared by every policy of a bank.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BankHeader {
    /// The architecture the policies were compiled from (observation size included).
    pub arch: Arch,
    /// Action dimensions per policy.
    pub n_actions: u8,
}

/// How [`PolicyRef::act`] runs one program, worked out once when the program enters the bank
/// (built or decoded), so that `act` does only the arithmetic and the checks that depend on the
/// input. Only where floats are in hardware: there a multiply-add is one instruction, and a dense
/// row that also multiplies the observations a program does not read costs less than the
/// sparse term loop's lookups. Where floats are soft every multiply is a library call, so the
/// sparse loop stays.
#[cfg(csp_hard_float)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Form {
    /// Start of the program's dense row in the bank's `dense` pool, or [`NO_DENSE`].
    at: u16,
    /// End of the row: `n_obs` coefficients, then the output unit's trailing constant terms in
    /// order, then its bias.
    end: u16,
    /// The observation size the row was made for.
    n_obs: u8,
    /// The action map, classified.
    map: MapKind,
}

/// [`Form::at`] of a program that has no dense row (it has operator nodes, its sum does not
/// start from `+0.0`, its terms are out of slot order, or the pool was full).
#[cfg(csp_hard_float)]
const NO_DENSE: u16 = u16::MAX;

/// The three ways a program's action map is applied (see [`squash`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum MapKind {
    /// `[-1, 1]`: the identity.
    Unit,
    /// `[-h, h]`: `a * h`.
    Symmetric,
    /// Any other box: [`ActionMap::apply`].
    General,
}

impl MapKind {
    #[inline(always)]
    fn of(m: &ActionMap) -> Self {
        if m.high.to_bits() == 1.0f32.to_bits() && m.low.to_bits() == (-1.0f32).to_bits() {
            MapKind::Unit
        } else if m.low == -m.high {
            MapKind::Symmetric
        } else {
            MapKind::General
        }
    }
}

/// A bank of up to `P` compiled policies whose programs, nodes, units and terms share pools of `N`
/// entries each.
#[derive(Clone, Debug)]
pub struct PolicyBank<const P: usize, const N: usize> {
    pub(crate) header: BankHeader,
    pub(crate) policies: Vec<PolicyEntry, P>,
    pub(crate) programs: Vec<Program, N>,
    pub(crate) nodes: Vec<Node, N>,
    pub(crate) units: Vec<Unit, N>,
    pub(crate) terms: Vec<Term, N>,
    /// One [`Form`] per program, worked out when the program enters the bank.
    #[cfg(csp_hard_float)]
    pub(crate) forms: Vec<Form, N>,
    /// The dense rows of the forms that have one.
    #[cfg(csp_hard_float)]
    pub(crate) dense: Vec<f32, N>,
}

/// The capacity of every bank the host builds, exports and reads: up to 128 policies sharing 8192
/// entries per pool (about 430 KB, always boxed; a Walker-sized policy uses about 500 pool
/// entries). It is declared here, beside the bank, so that whatever decodes an exported bank with
/// csp-core alone (the firmware's build script, the test kit) uses the very capacity csp-host
/// exports with.
pub type HostBank = PolicyBank<128, 8192>;

/// A view of one policy of a [`HostBank`].
pub type HostPolicyRef<'a> =
    PolicyRef<'a, { HostBank::POLICY_CAPACITY }, { HostBank::POOL_CAPACITY }>;

impl<const P: usize, const N: usize> PolicyBank<P, N> {
    /// How many policies the bank holds at most.
    pub const POLICY_CAPACITY: usize = P;
    /// How many entries each shared pool (programs, nodes, units, terms) holds at most.
    pub const POOL_CAPACITY: usize = N;

    /// An empty bank for policies of `arch` with `n_actions` action dimensions.
    pub fn new(arch: Arch, n_actions: usize) -> Result<Self, CapacityError> {
        if n_actions == 0 || n_actions > MAX_ACTIONS {
            return Err(CapacityError::Actions);
        }
        Ok(Self {
            header: BankHeader {
                arch,
                n_actions: n_actions as u8,
            },
            ..Self::empty()
        })
    }

    /// The header.
    pub fn header(&self) -> &BankHeader {
        &self.header
    }

    /// Observation size.
    pub fn n_obs(&self) -> usize {
        self.header.arch.n_inputs()
    }

    /// Action dimensions.
    pub fn n_actions(&self) -> usize {
        self.header.n_actions as usize
    }

    /// Number of policies.
    pub fn len(&self) -> usize {
        self.policies.len()
    }

    /// Whether the bank holds no policy.
    pub fn is_empty(&self) -> bool {
        self.policies.is_empty()
    }

    /// Pool entries in use: (programs, nodes, units, terms).
    pub fn pool_usage(&self) -> (usize, usize, usize, usize) {
        (
            self.programs.len(),
            self.nodes.len(),
            self.units.len(),
            self.terms.len(),
        )
    }

    /// The program pool (every policy's action programs, policy after policy).
    pub fn programs(&self) -> &[Program] {
        &self.programs
    }

    /// The node pool.
    pub fn nodes(&self) -> &[Node] {
        &self.nodes
    }

    /// The unit pool.
    pub fn units(&self) -> &[Unit] {
        &self.units
    }

    /// The term pool.
    pub fn terms(&self) -> &[Term] {
        &self.terms
    }

    /// An empty bank of arch 0 for one observation and one action dimension, to
    /// [`PolicyBank::decode_into`] a blob into without moving a bank through the stack.
    pub const fn empty() -> Self {
        Self {
            header: BankHeader {
                arch: Arch::EMPTY,
                n_actions: 1,
            },
            policies: Vec::new(),
            programs: Vec::new(),
            nodes: Vec::new(),
            units: Vec::new(),
            terms: Vec::new(),
            #[cfg(csp_hard_float)]
            forms: Vec::new(),
            #[cfg(csp_hard_float)]
            dense: Vec::new(),
        }
    }

    /// The policy at position `index`.
    pub fn policy(&self, index: usize) -> Option<PolicyRef<'_, P, N>> {
        (index < self.policies.len()).then(|| self.policy_ref(index))
    }

    /// The view of policy `index < self.policies.len()`, its programs looked up once here so
    /// that `act` does not.
    fn policy_ref(&self, index: usize) -> PolicyRef<'_, P, N> {
        let first = self.policies[index].first_program as usize;
        let range = first..first + self.n_actions();
        PolicyRef {
            bank: self,
            index,
            // Validated at build and decode time: every policy's programs are in the pool.
            programs: self.programs.get(range.clone()).unwrap_or(&[]),
            #[cfg(csp_hard_float)]
            dense: self.dense_view(first),
        }
    }

    /// The first policy whose context id is `id`.
    pub fn select(&self, id: u32) -> Result<PolicyRef<'_, P, N>, EvalError> {
        self.policies
            .iter()
            .position(|p| p.context.id == id)
            .map(|index| self.policy_ref(index))
            .ok_or(EvalError::NoSuchPolicy)
    }

    /// Iterates over the policies in bank order.
    pub fn iter(&self) -> impl Iterator<Item = PolicyRef<'_, P, N>> {
        (0..self.policies.len()).map(move |index| self.policy_ref(index))
    }

    /// Removes every policy (the header stays).
    pub fn clear(&mut self) {
        self.policies.clear();
        self.programs.clear();
        self.nodes.clear();
        self.units.clear();
        self.terms.clear();
        #[cfg(csp_hard_float)]
        {
            self.forms.clear();
            self.dense.clear();
        }
    }

    /// Restores the pools to earlier lengths, undoing a partly pushed policy.
    pub(crate) fn truncate_to(&mut self, lens: (usize, usize, usize, usize, usize)) {
        self.policies.truncate(lens.0);
        self.programs.truncate(lens.1);
        self.nodes.truncate(lens.2);
        self.units.truncate(lens.3);
        self.terms.truncate(lens.4);
    }

    pub(crate) fn lens(&self) -> (usize, usize, usize, usize, usize) {
        (
            self.policies.len(),
            self.programs.len(),
            self.nodes.len(),
            self.units.len(),
            self.terms.len(),
        )
    }

    /// The dense row of the policy whose first program is `first`, if it has one action
    /// dimension and its program has a row.
    #[cfg(csp_hard_float)]
    fn dense_view(&self, first: usize) -> DenseView<'_> {
        let none = DenseView {
            coefs: &[],
            tail: &[],
            kind: MapKind::General,
            map: ActionMap::UNIT,
        };
        let (Some(f), Some(p), 1) = (
            self.forms.get(first),
            self.programs.get(first),
            self.n_actions(),
        ) else {
            return none;
        };
        let row = match self.dense.get(f.at as usize..f.end as usize) {
            Some(row) if f.at != NO_DENSE && f.n_obs as usize == self.n_obs() => row,
            _ => return none,
        };
        let (coefs, tail) = row.split_at(self.n_obs().min(row.len()));
        DenseView {
            coefs,
            tail,
            kind: f.map,
            map: p.map,
        }
    }

    /// Works out the [`Form`] of every program that has none yet (those just pushed or decoded).
    /// Never fails: a program whose dense row does not fit the pool runs the general path.
    pub(crate) fn build_forms(&mut self) {
        #[cfg(csp_hard_float)]
        while self.forms.len() < self.programs.len() {
            let p = self.programs[self.forms.len()];
            let form = self.form_of(&p);
            // Cannot fail: one form per program, and both pools hold `N`.
            let _ = self.forms.push(form);
        }
    }

    /// The form of `p`, appending its dense row to the pool when it has one.
    ///
    /// A dense row is exact. The program is affine (no nodes), its output unit starts from
    /// `+0.0` and reads the observations in increasing slot order before any folded constant
    /// (the order the compiler emits). Its sum `((0 + c_j x_j) + ...) + bias` then gets the
    /// same bits with a `0 * x` term for every observation it does not read: a sum that
    /// starts at `+0.0` never becomes `-0.0` under round-to-nearest, and adding `+-0.0` to any
    /// other value leaves it unchanged. A non-finite observation makes the dense sum non-finite
    /// (`0 * inf` is NaN), which is how `act` knows to run its observation check.
    #[cfg(csp_hard_float)]
    fn form_of(&mut self, p: &Program) -> Form {
        let mut form = Form {
            at: NO_DENSE,
            end: NO_DENSE,
            n_obs: 0,
            map: MapKind::of(&p.map),
        };
        let n = self.n_obs();
        let Some(unit) = self.units.get(p.output_unit as usize).copied() else {
            return form;
        };
        let start = unit.first_term as usize;
        let Some(terms) = self.terms.get(start..start + unit.n_terms as usize) else {
            return form;
        };
        let at = self.dense.len();
        let consts = terms.iter().filter(|t| t.src == CONST_SRC).count();
        let len = n + consts + 1;
        if p.n_nodes != 0
            || unit.init.to_bits() != 0
            || len > crate::arch::MAX_SLOTS + 1
            || n > u8::MAX as usize
            || at + len > N
            || at + len >= NO_DENSE as usize
        {
            return form;
        }
        let mut row = [0.0f32; crate::arch::MAX_SLOTS + 1];
        let mut next_obs = 0usize;
        let mut k = n;
        for t in terms {
            if t.src == CONST_SRC {
                row[k] = t.coef;
                k += 1;
            } else if k > n || (t.src as usize) < next_obs || t.src as usize >= n {
                // A constant before an observation term, or slots out of order.
                return form;
            } else {
                row[t.src as usize] = t.coef;
                next_obs = t.src as usize + 1;
            }
        }
        row[len - 1] = unit.bias;
        for &c in &row[..len] {
            // Cannot fail: the pool's room was checked above.
            let _ = self.dense.push(c);
        }
        form.at = at as u16;
        form.end = (at + len) as u16;
        form.n_obs = n as u8;
        form
    }

    /// Sums a unit; slot `s < obs.len()` reads the observation, later slots read `nodes`.
    #[inline]
    fn eval_unit(&self, unit: &Unit, obs: &[f32], nodes: &[f32]) -> f32 {
        let n = obs.len();
        let mut acc = unit.init;
        let start = unit.first_term as usize;
        let end = start + unit.n_terms as usize;
        // Validated at build and decode time: every index is in range.
        for t in self.terms.get(start..end).unwrap_or(&[]) {
            let s = t.src as usize;
            // Observation terms first: the common case, and the only one of affine policies.
            let v = match obs.get(s) {
                Some(&x) => fmul(t.coef, x),
                None if t.src == CONST_SRC => t.coef,
                None => fmul(t.coef, nodes.get(s - n).copied().unwrap_or(0.0)),
            };
            acc = fadd(acc, v);
        }
        fadd(acc, unit.bias)
    }

    /// Sums a unit of a program without nodes: every term reads the observation or is a folded
    /// constant (validated at build and decode time), in the order of [`Self::eval_unit`].
    #[inline]
    fn eval_affine(&self, unit: &Unit, obs: &[f32]) -> f32 {
        let start = unit.first_term as usize;
        let end = start + unit.n_terms as usize;
        let term = |t: &Term| match obs.get(t.src as usize) {
            Some(&x) => fmul(t.coef, x),
            None => t.coef,
        };
        let mut terms = self.terms.get(start..end).unwrap_or(&[]).iter();
        let mut acc = match terms.next() {
            // `+0.0 + v` is `v` for every `v` but `-0.0`, which becomes `+0.0`, and a NaN, which
            // stays a NaN (a finite coefficient times a checked, finite observation is never
            // one): the same bits as the addition, without it. Units sum from `+0.0` as the
            // dense network does, so this saves an addition per unit, a library call of about
            // 90 instructions on a Cortex-M0.
            Some(t) if unit.init.to_bits() == 0 => plus_zero(term(t)),
            Some(t) => fadd(unit.init, term(t)),
            None => unit.init,
        };
        for t in terms {
            acc = fadd(acc, term(t));
        }
        fadd(acc, unit.bias)
    }

    /// Evaluates program `prog` for `obs`: the pre-squash expression value.
    #[inline]
    pub(crate) fn eval_program(&self, prog: &Program, obs: &[f32]) -> f32 {
        let out = match self.units.get(prog.output_unit as usize) {
            Some(u) => u,
            None => return 0.0,
        };
        if prog.n_nodes == 0 {
            // Affine policies (CartPole's form) need no node buffer, and stay out of the node
            // evaluator's large stack frame.
            return self.eval_affine(out, obs);
        }
        self.eval_nodes(prog, out, obs)
    }

    /// Evaluates a program with operator nodes.
    #[inline(never)]
    fn eval_nodes(&self, prog: &Program, out: &Unit, obs: &[f32]) -> f32 {
        let mut vals = [0.0f32; MAX_OPS];
        let first = prog.first_node as usize;
        let nodes = self
            .nodes
            .get(first..first + prog.n_nodes as usize)
            .unwrap_or(&[]);
        for (i, node) in nodes.iter().enumerate() {
            let mut args = [0.0f32; 3];
            let fu = node.first_unit as usize;
            for (a, arg) in args.iter_mut().enumerate().take(node.op.arity()) {
                if let Some(u) = self.units.get(fu + a) {
                    *arg = self.eval_unit(u, obs, &vals[..i]);
                }
            }
            if let Some(v) = vals.get_mut(i) {
                *v = node.op.apply(&args);
            }
        }
        self.eval_unit(out, obs, &vals[..nodes.len()])
    }
}

/// A borrowed view of one policy of a bank.
#[derive(Clone, Copy, Debug)]
pub struct PolicyRef<'a, const P: usize, const N: usize> {
    pub(crate) bank: &'a PolicyBank<P, N>,
    pub(crate) index: usize,
    /// The policy's programs, one per action dimension.
    programs: &'a [Program],
    /// The dense row of a one-dimensional policy that has one, resolved when the view is made.
    #[cfg(csp_hard_float)]
    dense: DenseView<'a>,
}

/// A one-dimensional policy's dense row, split as `act` reads it: the coefficients of every
/// observation (empty when the policy has no dense row), then the trailing constants and the
/// bias; and the action map, classified.
#[cfg(csp_hard_float)]
#[derive(Clone, Copy, Debug)]
struct DenseView<'a> {
    coefs: &'a [f32],
    tail: &'a [f32],
    kind: MapKind,
    map: ActionMap,
}

impl<'a, const P: usize, const N: usize> PolicyRef<'a, P, N> {
    /// Position in the bank.
    pub fn index(&self) -> usize {
        self.index
    }

    /// The context the policy was made for.
    pub fn context(&self) -> &'a Context {
        &self.bank.policies[self.index].context
    }

    /// The bank it belongs to.
    pub fn bank(&self) -> &'a PolicyBank<P, N> {
        self.bank
    }

    /// The program of action dimension `dim`.
    pub fn program(&self, dim: usize) -> Option<&'a Program> {
        self.programs.get(dim)
    }

    /// Pre-squash expression values, one per action dimension.
    pub fn expressions(&self, obs: &[f32], out: &mut [f32]) -> Result<(), EvalError> {
        self.check(obs, out)?;
        for (o, p) in out.iter_mut().zip(self.programs()) {
            *o = self.bank.eval_program(p, obs);
        }
        Ok(())
    }

    /// The deployed action: `map(tanh(expression))` per action dimension.
    ///
    /// Every action it returns is finite and inside its box. A NaN or infinite observation is
    /// [`EvalError::NonFiniteObservation`]. A finite observation so large that the formula
    /// overflows into NaN (`inf - inf`, `sin(inf)`; only for inputs far beyond any physical
    /// range, around 1e36 and up) is [`EvalError::NonFiniteAction`]. On any error `out` is left
    /// untouched, so a caller can hold its last action.
    pub fn act(&self, obs: &[f32], out: &mut [f32]) -> Result<(), EvalError> {
        #[cfg(csp_hard_float)]
        if let [o] = &mut *out {
            // `coefs` is empty for a policy without a dense row, and a bank has at least one
            // observation, so equal lengths other than 0 mean the row is there and fits.
            if obs.len() == self.dense.coefs.len() {
                let d = &self.dense;
                // CartPole and Pendulum get a sum of their exact size, without a loop (each
                // size costs a few hundred bytes of flash; the double pendulum's 11 loop).
                match obs.len() {
                    0 => {}
                    4 => return act_dense::<4>(d, obs, o),
                    3 => return act_dense::<3>(d, obs, o),
                    _ => return act_dense_any(d, obs, o),
                }
            }
        }
        self.act_general(obs, out)
    }

    /// `act` on the sparse programs: any policy, on any target. Kept out of line so that the
    /// dense path's caller does not take on its registers and stack frame.
    #[inline(never)]
    fn act_general(&self, obs: &[f32], out: &mut [f32]) -> Result<(), EvalError> {
        self.check(obs, out)?;
        let programs = self.programs();
        // One action dimension (CartPole, Pendulum, the double pendulum): no staging buffer.
        if let ([p], [o]) = (programs, &mut *out) {
            let a = squash(p, self.bank.eval_program(p, obs));
            if is_nan_bits(a) {
                return Err(EvalError::NonFiniteAction { dim: 0 });
            }
            *o = a;
            return Ok(());
        }
        let mut actions = [0.0f32; MAX_ACTIONS];
        for (d, (a, p)) in actions.iter_mut().zip(programs).enumerate() {
            *a = squash(p, self.bank.eval_program(p, obs));
            if is_nan_bits(*a) {
                return Err(EvalError::NonFiniteAction { dim: d as u16 });
            }
        }
        for (o, a) in out.iter_mut().zip(actions) {
            *o = a;
        }
        Ok(())
    }

    /// The programs of every action dimension, in order.
    fn programs(&self) -> &'a [Program] {
        self.programs
    }

    fn check(&self, obs: &[f32], out: &[f32]) -> Result<(), EvalError> {
        if obs.len() != self.bank.n_obs() {
            return Err(EvalError::ObservationLength);
        }
        if out.len() != self.bank.n_actions() {
            return Err(EvalError::OutputLength);
        }
        if let Some(i) = obs.iter().position(|&v| is_non_finite_bits(v)) {
            return Err(EvalError::NonFiniteObservation { index: i as u16 });
        }
        Ok(())
    }
}

/// The deployed action of a program's expression: `map(tanh(expr))`. `tanhf` lies in `[-1, 1]`
/// (or is NaN), where `ActionMap::apply`'s first clip changes nothing, so only the map itself is
/// applied: the same bits, fewer instructions on the device.
///
/// The unit box, the usual map, is recognised by its bits: `a * 1.0` is `a` itself (NaN stays a
/// NaN, which `act` reports), so the multiply is left out. On a core without an FPU (Cortex-M0
/// and M3, RV32IMAC) every float compare and multiply is a library call of tens of
/// instructions, and integer compares of the bits are a few.
#[inline(always)]
fn squash(p: &Program, expr: f32) -> f32 {
    let a = tanh_call(expr);
    match MapKind::of(&p.map) {
        MapKind::Unit => a,
        MapKind::Symmetric => a * p.map.high,
        MapKind::General => p.map.apply(a),
    }
}

/// `act` of a one-dimensional policy with a dense row, for `K` observations: a loop-free sum
/// (the compiler unrolls the `K` products). The same action and the same errors as the sparse
/// path ([`Form`] says why).
#[cfg(csp_hard_float)]
#[inline(always)]
fn act_dense<const K: usize>(
    d: &DenseView<'_>,
    obs: &[f32],
    out: &mut f32,
) -> Result<(), EvalError> {
    // Both hold: `act` matched `obs.len()` to `K` and to the row's length.
    let (Ok(c), Ok(x)) = (<&[f32; K]>::try_from(d.coefs), <&[f32; K]>::try_from(obs)) else {
        return Err(EvalError::ObservationLength);
    };
    let mut acc = 0.0f32;
    for i in 0..K {
        acc += c[i] * x[i];
    }
    finish_dense(acc, d, obs, out)
}

/// [`act_dense`] for any other observation size, with a loop; out of line, as it is rarer.
#[cfg(csp_hard_float)]
#[inline(never)]
fn act_dense_any(d: &DenseView<'_>, obs: &[f32], out: &mut f32) -> Result<(), EvalError> {
    let mut acc = 0.0f32;
    for (c, x) in d.coefs.iter().zip(obs) {
        acc += c * x;
    }
    finish_dense(acc, d, obs, out)
}

/// The rest of a dense `act` after the products: the trailing constants and the bias, the
/// squash, and the checks. A finite sum gives a finite action in the box (`tanhf` of a finite
/// value lies in `[-1, 1]`), so only a non-finite sum needs them: a non-finite observation
/// left it so (every observation was multiplied in), or a finite one overflowed it.
#[cfg(csp_hard_float)]
#[inline(always)]
fn finish_dense(
    mut acc: f32,
    d: &DenseView<'_>,
    obs: &[f32],
    out: &mut f32,
) -> Result<(), EvalError> {
    // The tail is the bias alone unless constants were folded: no loop for that case.
    match d.tail {
        [bias] => acc += bias,
        tail => {
            for k in tail {
                acc += k;
            }
        }
    }
    if is_non_finite_bits(acc) {
        if let Some(i) = obs.iter().position(|&v| is_non_finite_bits(v)) {
            return Err(EvalError::NonFiniteObservation { index: i as u16 });
        }
        if is_nan_bits(acc) {
            return Err(EvalError::NonFiniteAction { dim: 0 });
        }
    }
    // Not `tanh_call`: in this small frame `tanhf` costs no saved registers, and the wrapper's
    // call would.
    let a = crate::softfloat::tanh(acc);
    *out = match d.kind {
        MapKind::Unit => a,
        MapKind::Symmetric => a * d.map.high,
        MapKind::General => d.map.apply(a),
    };
    Ok(())
}

/// `0.0 + v` for a `v` that is not NaN, without the addition: `v`, with `-0.0` made `+0.0`.
#[inline(always)]
fn plus_zero(v: f32) -> f32 {
    if v.to_bits() == 0x8000_0000 { 0.0 } else { v }
}

/// `!x.is_finite()` from the bits: an all-ones exponent, with the sign shifted out, so a shift
/// and one unsigned compare (the loop over an observation compiles tighter on a Cortex-M0 than
/// with `is_finite`'s mask).
#[inline(always)]
fn is_non_finite_bits(x: f32) -> bool {
    x.to_bits() << 1 >= 0xFF00_0000
}

/// `x.is_nan()` from the bits (exponent all ones, mantissa not zero): the same answer for every
/// `x`, with integer instructions only where floats are soft (`is_nan` is a library compare
/// there).
#[inline(always)]
fn is_nan_bits(x: f32) -> bool {
    x.to_bits() & 0x7FFF_FFFF > 0x7F80_0000
}

/// `libm::tanhf`'s bits ([`crate::softfloat::tanh`]: its integer kernel where floats are soft),
/// kept out of line: inlined, its constants and branches crowd the caller's registers (the
/// device's `act` then saves and restores seven double registers per call).
#[inline(never)]
fn tanh_call(x: f32) -> f32 {
    crate::softfloat::tanh(x)
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::{ActionMap, Context, PolicyBank};
    use heapless::Vec;

    #[test]
    fn bit_tests_and_fast_paths_agree_with_the_float_ops() {
        // `is_nan_bits` is `is_nan`, `is_non_finite_bits` is `!is_finite`, and skipping `* 1.0`
        // or `+0.0 +` keeps every non-NaN value's bits: a sweep over the whole bit range plus
        // the edges.
        let edges = [
            0x0000_0000u32,
            0x8000_0000,
            0x0000_0001,
            0x8000_0001,
            0x3F80_0000,
            0xBF80_0000,
            0x7F7F_FFFF,
            0x7F80_0000,
            0xFF80_0000,
            0x7F80_0001,
            0x7FC0_0000,
            0xFFC0_0000,
            0xFFFF_FFFF,
        ];
        for bits in (0..=u32::MAX).step_by(65_521).chain(edges) {
            let x = f32::from_bits(bits);
            assert_eq!(super::is_nan_bits(x), x.is_nan(), "{bits:#010x}");
            assert_eq!(super::is_non_finite_bits(x), !x.is_finite(), "{bits:#010x}");
            if !x.is_nan() {
                assert_eq!((x * 1.0).to_bits(), bits, "{bits:#010x}");
                // `eval_affine`'s first term: `+0.0 + x` without the addition.
                assert_eq!(
                    super::plus_zero(x).to_bits(),
                    (0.0f32 + x).to_bits(),
                    "{bits:#010x}"
                );
            }
        }
    }

    /// The dense path of `act` (floats in hardware, one action dimension, an affine program)
    /// against the sparse path it stands in for: the same bits, the same errors, on affine
    /// programs with and without folded constants, every map kind, and hostile observations.
    #[test]
    #[cfg(csp_hard_float)]
    fn dense_act_is_the_sparse_act_bit_for_bit() {
        use crate::arch::{Arch, ArchKind};
        use crate::dense::NetworkParams;
        use crate::error::EvalError;
        use alloc_free_rng::Rng;
        let maps = [
            ActionMap::UNIT,
            ActionMap {
                low: -2.5,
                high: 2.5,
            },
            ActionMap {
                low: 0.0,
                high: 3.0,
            },
        ];
        let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
        let mut dense_policies = 0;
        for n in [1usize, 2, 3, 4, 5, 8, 11, 17] {
            let arch = Arch::new(ArchKind::Arranged0, n).unwrap();
            let out_row: std::vec::Vec<usize> = arch.output_layer().weight_row(0).collect();
            for (case, map) in (0..12).zip(maps.iter().cycle()) {
                let mut bank = std::boxed::Box::new(PolicyBank::<4, 512>::new(arch, 1).unwrap());
                let w: std::vec::Vec<f32> = (0..arch.num_weights()).map(|_| rng.f32(3.0)).collect();
                let b: std::vec::Vec<f32> = (0..arch.num_biases()).map(|_| rng.f32(1.0)).collect();
                // Output weights from observations and nodes; the nodes' own inputs only in
                // some cases, so that their values fold into constants in the others.
                let mut mask = std::vec![false; arch.num_weights()];
                // The first `n` inputs of the output unit are the observations.
                for (k, &i) in out_row.iter().enumerate() {
                    mask[i] = !rng.u32().is_multiple_of(3) && (k < n || case % 3 != 0);
                }
                if case % 4 == 3 {
                    for m in mask.iter_mut() {
                        *m |= rng.u32().is_multiple_of(7);
                    }
                }
                let net = NetworkParams {
                    weights: &w,
                    mask: &mask,
                    biases: &b,
                };
                let ctx = Context {
                    id: case,
                    values: Vec::new(),
                };
                bank.push_compiled(&arch, ctx, &[net], &[*map]).unwrap();
                let policy = bank.policy(0).unwrap();
                dense_policies += usize::from(!policy.dense.coefs.is_empty());
                let specials = [
                    0.0f32,
                    -0.0,
                    1e-40,
                    -1e-40,
                    3e38,
                    -3e38,
                    f32::NAN,
                    f32::INFINITY,
                    f32::NEG_INFINITY,
                ];
                for trial in 0..400 {
                    let mut obs: std::vec::Vec<f32> = (0..n).map(|_| rng.f32(4.0)).collect();
                    if trial % 3 == 0 {
                        let j = rng.u32() as usize % n;
                        obs[j] = specials[rng.u32() as usize % specials.len()];
                    }
                    if trial % 17 == 0 {
                        obs.iter_mut().for_each(|x| *x = -0.0);
                    }
                    let (mut a, mut g) = ([7.0f32], [7.0f32]);
                    let ra = policy.act(&obs, &mut a);
                    let rg = policy.act_general(&obs, &mut g);
                    assert_eq!(ra, rg, "n {n} case {case} obs {obs:?}");
                    assert_eq!(
                        a[0].to_bits(),
                        g[0].to_bits(),
                        "n {n} case {case} obs {obs:?}"
                    );
                }
                // Length errors come first, as on the sparse path.
                let long = std::vec![0.5f32; n + 1];
                assert_eq!(
                    policy.act(&long, &mut [0.0]),
                    Err(EvalError::ObservationLength)
                );
                assert_eq!(
                    policy.act(&long[..n], &mut [0.0, 0.0]),
                    Err(EvalError::OutputLength)
                );
            }
        }
        assert!(
            dense_policies > 40,
            "only {dense_policies} policies took the dense path"
        );
    }

    /// A tiny generator for the test above (csp-core has no `rand`).
    mod alloc_free_rng {
        pub struct Rng(pub u64);
        impl Rng {
            pub fn u32(&mut self) -> u32 {
                self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
                let mut z = self.0;
                z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
                z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
                ((z ^ (z >> 31)) >> 32) as u32
            }
            pub fn f32(&mut self, scale: f32) -> f32 {
                (self.u32() as f32 / u32::MAX as f32 * 2.0 - 1.0) * scale
            }
        }
    }

    #[test]
    fn action_map() {
        for a in [-1.0f32, -0.3337, 0.0, 1e-8, 0.999] {
            assert_eq!(ActionMap::UNIT.apply(a), a, "the unit box is the identity");
            assert_eq!(
                ActionMap {
                    low: -2.0,
                    high: 2.0
                }
                .apply(a),
                2.0 * a
            );
        }
        let m = ActionMap {
            low: 0.0,
            high: 4.0,
        };
        assert_eq!(m.apply(-1.0), 0.0);
        assert_eq!(m.apply(0.0), 2.0);
        assert_eq!(m.apply(1.0), 4.0);
        assert_eq!(m.apply(3.0), 4.0, "clipped to the box");
        assert!(!m.is_unit());
        assert!(ActionMap::UNIT.is_unit());
    }
}
