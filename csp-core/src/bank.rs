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
}

/// The capacity of every bank the host builds, exports and reads: up to 128 policies sharing 8192
/// entries per pool (about 430 KB, always boxed; a Walker-sized policy uses about 500 pool
/// entries). It is declared here, beside the bank, so that whatever decodes an exported bank with
/// csp-core alone (the firmware's build script, the test kit) uses the very capacity csp-host
/// exports with.
pub type HostBank = PolicyBank<128, 8192>;

impl<const P: usize, const N: usize> PolicyBank<P, N> {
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
            policies: Vec::new(),
            programs: Vec::new(),
            nodes: Vec::new(),
            units: Vec::new(),
            terms: Vec::new(),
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
        }
    }

    /// The policy at position `index`.
    pub fn policy(&self, index: usize) -> Option<PolicyRef<'_, P, N>> {
        (index < self.policies.len()).then_some(PolicyRef { bank: self, index })
    }

    /// The first policy whose context id is `id`.
    pub fn select(&self, id: u32) -> Result<PolicyRef<'_, P, N>, EvalError> {
        self.policies
            .iter()
            .position(|p| p.context.id == id)
            .map(|index| PolicyRef { bank: self, index })
            .ok_or(EvalError::NoSuchPolicy)
    }

    /// Iterates over the policies in bank order.
    pub fn iter(&self) -> impl Iterator<Item = PolicyRef<'_, P, N>> {
        (0..self.policies.len()).map(move |index| PolicyRef { bank: self, index })
    }

    /// Removes every policy (the header stays).
    pub fn clear(&mut self) {
        self.policies.clear();
        self.programs.clear();
        self.nodes.clear();
        self.units.clear();
        self.terms.clear();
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
        if dim >= self.bank.n_actions() {
            return None;
        }
        let first = self.bank.policies[self.index].first_program as usize;
        self.bank.programs.get(first + dim)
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
        let first = self.bank.policies[self.index].first_program as usize;
        self.bank
            .programs
            .get(first..first + self.bank.n_actions())
            .unwrap_or(&[])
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
    let m = p.map;
    if m.high.to_bits() == 1.0f32.to_bits() && m.low.to_bits() == (-1.0f32).to_bits() {
        a
    } else if m.low == -m.high {
        a * m.high
    } else {
        m.apply(a)
    }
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
    use super::ActionMap;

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
