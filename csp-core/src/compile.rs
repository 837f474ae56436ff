//! Live-path analysis and compilation of a masked network into a compact program.
//!
//! A **selected path** (csp-reference.md 8.2) is an active weight whose source is *alive* (some
//! chain of active weights connects it to an observation) and whose target unit *reaches the
//! output* through active weights. Compilation keeps exactly those weights as terms. Everything
//! else is either dead (dropped) or constant: a node that no observation reaches has a fixed
//! value, and each active weight from it becomes a constant term `w * value`.
//!
//! The compiled program is **bit-identical** to the masked dense evaluation: every unit still sums
//! its active terms in input order starting from 0 and adds the bias last; constant terms keep
//! their place in that order, and only the constants before the first live term are folded into
//! the start value (which is exact, being the same additions in the same order).

use crate::arch::{Arch, MAX_OPS, MAX_SLOTS};
use crate::bank::{
    ActionMap, CONST_SRC, Context, Node, PolicyBank, PolicyEntry, Program, Term, Unit,
};
use crate::dense::{NetworkParams, evaluate_trace};
use crate::error::{CapacityError, EvalError};

/// Why a network could not be compiled into a bank.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum CompileError {
    /// The parameters do not fit the architecture, or the counts of networks and maps differ
    /// from the bank's action dimensions.
    Shape,
    /// The bank's architecture differs from the one given.
    ArchMismatch,
    /// A weight, bias or folded constant is NaN or infinite.
    NonFinite,
    /// A capacity of the bank is too small; the bank is unchanged.
    Capacity(CapacityError),
    /// The bank already holds a policy for this context id (ids select policies, so they must
    /// be unique).
    DuplicateContext,
}

impl From<CapacityError> for CompileError {
    fn from(e: CapacityError) -> Self {
        CompileError::Capacity(e)
    }
}

impl From<EvalError> for CompileError {
    fn from(_: EvalError) -> Self {
        CompileError::Shape
    }
}

impl core::fmt::Display for CompileError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            CompileError::Shape => write!(f, "parameters do not fit the architecture"),
            CompileError::ArchMismatch => write!(f, "architecture differs from the bank's"),
            CompileError::NonFinite => write!(f, "a coefficient is not finite"),
            CompileError::Capacity(e) => write!(f, "{e}"),
            CompileError::DuplicateContext => {
                write!(f, "the bank already has a policy for this context id")
            }
        }
    }
}

impl core::error::Error for CompileError {}

/// Which slots and nodes of one network are alive and which reach the output.
#[derive(Clone, Debug)]
pub struct Liveness {
    /// Slot reached from an observation through active weights (observations are alive).
    pub alive: [bool; MAX_SLOTS],
    /// Node (by global operator index) whose output reaches the network output.
    pub needed: [bool; MAX_OPS],
    /// Number of selected paths (valid active edges).
    pub selected_paths: usize,
}

/// Live-path analysis of one action dimension's mask.
pub fn liveness(arch: &Arch, mask: &[bool]) -> Result<Liveness, EvalError> {
    if mask.len() != arch.num_weights() {
        return Err(EvalError::ParamLength);
    }
    let n = arch.n_inputs();
    let layers = arch.num_layers();
    let mut alive = [false; MAX_SLOTS];
    alive[..n].iter_mut().for_each(|a| *a = true);
    // Forward: an operator is alive when any of its units has an active weight from an alive slot.
    for l in 0..layers {
        let d = arch.layer_input_dim(l);
        let w_off = arch.weight_offset(l);
        let mut unit = 0;
        for (i, op) in arch.layer_ops(l).iter().enumerate() {
            let mut live = false;
            for k in unit..unit + op.arity() {
                let row = w_off + k * d;
                live |= (0..d).any(|j| mask[row + j] && alive[arch.input_slot(l, j)]);
            }
            alive[n + arch.outputs_before(l) + i] = live;
            unit += op.arity();
        }
    }
    // Backward: the output unit is needed; a needed unit needs the alive nodes feeding it.
    let mut needed = [false; MAX_OPS];
    let mut paths = 0;
    let mark = |l: usize, k: usize, needed: &mut [bool; MAX_OPS], paths: &mut usize| {
        let d = arch.layer_input_dim(l);
        let row = arch.weight_offset(l) + k * d;
        for j in 0..d {
            let s = arch.input_slot(l, j);
            if mask[row + j] && alive[s] {
                *paths += 1;
                if s >= n {
                    needed[s - n] = true;
                }
            }
        }
    };
    mark(layers, 0, &mut needed, &mut paths);
    for l in (0..layers).rev() {
        let base = arch.outputs_before(l);
        let mut unit = 0;
        for (i, op) in arch.layer_ops(l).iter().enumerate() {
            if needed[base + i] {
                for k in unit..unit + op.arity() {
                    mark(l, k, &mut needed, &mut paths);
                }
            }
            unit += op.arity();
        }
    }
    Ok(Liveness {
        alive,
        needed,
        selected_paths: paths,
    })
}

/// Whether weight `i` of one action dimension's mask is a selected path: active, fed by an alive
/// slot, and into a unit that reaches the output. Writes one flag per weight into `out`.
pub fn valid_edges(arch: &Arch, mask: &[bool], out: &mut [bool]) -> Result<usize, EvalError> {
    let live = liveness(arch, mask)?;
    if out.len() != mask.len() {
        return Err(EvalError::ParamLength);
    }
    out.iter_mut().for_each(|o| *o = false);
    let layers = arch.num_layers();
    let mut count = 0;
    for l in 0..=layers {
        let d = arch.layer_input_dim(l);
        let off = arch.weight_offset(l);
        let mut unit = 0;
        // The output layer is one unit, always needed; an operator's units are needed with it.
        let groups: &[crate::ops::Op] = if l == layers { &[] } else { arch.layer_ops(l) };
        let mut needed_units = [false; crate::arch::MAX_LAYER_UNITS];
        if l == layers {
            needed_units[0] = true;
        } else {
            let base = arch.outputs_before(l);
            for (i, op) in groups.iter().enumerate() {
                for flag in &mut needed_units[unit..unit + op.arity()] {
                    *flag = live.needed[base + i];
                }
                unit += op.arity();
            }
        }
        for (k, needed) in needed_units.iter().enumerate().take(arch.layer_units(l)) {
            if !needed {
                continue;
            }
            for j in 0..d {
                let i = off + k * d + j;
                if mask[i] && live.alive[arch.input_slot(l, j)] {
                    out[i] = true;
                    count += 1;
                }
            }
        }
    }
    Ok(count)
}

/// Number of selected paths of one action dimension's mask (paper Table 2).
pub fn selected_paths(arch: &Arch, mask: &[bool]) -> Result<usize, EvalError> {
    liveness(arch, mask).map(|l| l.selected_paths)
}

impl<const P: usize, const N: usize> PolicyBank<P, N> {
    /// Compiles one policy (one network per action dimension) for `context` and appends it.
    ///
    /// On any error the bank is left exactly as it was.
    pub fn push_compiled(
        &mut self,
        arch: &Arch,
        context: Context,
        nets: &[NetworkParams<'_>],
        maps: &[ActionMap],
    ) -> Result<usize, CompileError> {
        if *arch != self.header.arch {
            return Err(CompileError::ArchMismatch);
        }
        if nets.len() != self.n_actions() || maps.len() != self.n_actions() {
            return Err(CompileError::Shape);
        }
        if maps
            .iter()
            .any(|m| !(m.low.is_finite() && m.high.is_finite() && m.low < m.high))
        {
            return Err(CompileError::NonFinite);
        }
        if self.policies.iter().any(|p| p.context.id == context.id) {
            return Err(CompileError::DuplicateContext);
        }
        let before = self.lens();
        let result = self.push_compiled_inner(arch, context, nets, maps);
        if result.is_err() {
            self.truncate_to(before);
        }
        result
    }

    fn push_compiled_inner(
        &mut self,
        arch: &Arch,
        context: Context,
        nets: &[NetworkParams<'_>],
        maps: &[ActionMap],
    ) -> Result<usize, CompileError> {
        let index = self.policies.len();
        let first_program = self.programs.len() as u32;
        self.policies
            .push(PolicyEntry {
                context,
                first_program,
            })
            .map_err(|_| CapacityError::Policies)?;
        for (net, map) in nets.iter().zip(maps) {
            if net.weights.iter().chain(net.biases).any(|v| !v.is_finite()) {
                return Err(CompileError::NonFinite);
            }
            let program = self.compile_program(arch, net, *map)?;
            self.programs
                .push(program)
                .map_err(|_| CapacityError::Pool)?;
        }
        Ok(index)
    }

    fn compile_program(
        &mut self,
        arch: &Arch,
        net: &NetworkParams<'_>,
        map: ActionMap,
    ) -> Result<Program, CompileError> {
        let live = liveness(arch, net.mask)?;
        // Dead-to-observation nodes have a fixed value: any observation shows it.
        let zeros = [0.0f32; MAX_SLOTS];
        let consts = evaluate_trace(arch, net, &zeros[..arch.n_inputs()])?.slots;
        let n = arch.n_inputs();
        let layers = arch.num_layers();
        // Compiled slot of each global slot (observations keep theirs).
        let mut slot_map = [u16::MAX; MAX_SLOTS];
        for (s, m) in slot_map.iter_mut().enumerate().take(n) {
            *m = s as u16;
        }
        let first_node = self.nodes.len() as u32;
        let mut n_nodes = 0u16;
        for l in 0..layers {
            let base = arch.outputs_before(l);
            let mut unit = 0;
            for (i, op) in arch.layer_ops(l).iter().enumerate() {
                let g = base + i;
                if live.needed[g] {
                    let first_unit = self.units.len() as u32;
                    for k in unit..unit + op.arity() {
                        self.emit_unit(arch, net, &live, &consts, &slot_map, l, k)?;
                    }
                    self.nodes
                        .push(Node {
                            op: *op,
                            first_unit,
                        })
                        .map_err(|_| CapacityError::Pool)?;
                    slot_map[n + g] = (n + n_nodes as usize) as u16;
                    n_nodes += 1;
                }
                unit += op.arity();
            }
        }
        let output_unit = self.units.len() as u32;
        self.emit_unit(arch, net, &live, &consts, &slot_map, layers, 0)?;
        Ok(Program {
            first_node,
            n_nodes,
            output_unit,
            map,
        })
    }

    #[allow(clippy::too_many_arguments)]
    fn emit_unit(
        &mut self,
        arch: &Arch,
        net: &NetworkParams<'_>,
        live: &Liveness,
        consts: &[f32; MAX_SLOTS],
        slot_map: &[u16; MAX_SLOTS],
        l: usize,
        k: usize,
    ) -> Result<(), CompileError> {
        let d = arch.layer_input_dim(l);
        let row = arch.weight_offset(l) + k * d;
        let first_term = self.terms.len() as u32;
        let mut init = 0.0f32;
        let mut leading = true;
        for j in 0..d {
            if !net.mask[row + j] {
                continue;
            }
            let w = net.weights[row + j];
            let s = arch.input_slot(l, j);
            let term = if live.alive[s] {
                leading = false;
                Term {
                    src: slot_map[s],
                    coef: w,
                }
            } else {
                let c = w * consts[s];
                if !c.is_finite() {
                    return Err(CompileError::NonFinite);
                }
                if leading {
                    init += c;
                    continue;
                }
                Term {
                    src: CONST_SRC,
                    coef: c,
                }
            };
            self.terms.push(term).map_err(|_| CapacityError::Pool)?;
        }
        let n_terms = (self.terms.len() as u32 - first_term) as u16;
        self.units
            .push(Unit {
                init,
                first_term,
                n_terms,
                bias: net.biases[arch.bias_offset(l) + k],
            })
            .map_err(|_| CapacityError::Pool)?;
        Ok(())
    }
}
