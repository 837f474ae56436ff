//! Live-path analysis and compilation of a masked network into a compact program.
//!
//! A **selected path** (docs/design.md section 13) is an active weight whose source is *alive* (some
//! chain of active weights connects it to an observation) and whose target unit *reaches the
//! output* through active weights. Compilation keeps exactly those weights as terms. Everything
//! else is either dead (dropped) or constant: a node that no observation reaches has a fixed
//! value, and each active weight from it becomes a constant term `w * value`.
//!
//! The compiled program is **bit-identical** to the masked dense evaluation: every unit still sums
//! its active terms in input order starting from 0 and adds the bias last; constant terms keep
//! their place in that order, and only the constants before the first live term are folded into
//! the start value (which is exact, being the same additions in the same order).

use crate::arch::{Arch, Layer, MAX_OPS, MAX_SLOTS};
use crate::bank::{
    self, ActionMap, CONST_SRC, Context, PolicyBank, PolicyEntry, Program, Term, Unit,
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

/// The active weights of unit `k` of `layer` whose source slot is alive: `(weight index, slot)`
/// in input order. The one definition of an edge that liveness, `valid_edges` and path counts
/// share.
fn live_inputs<'a>(
    layer: &Layer,
    k: usize,
    mask: &'a [bool],
    alive: &'a [bool; MAX_SLOTS],
) -> impl Iterator<Item = (usize, usize)> + 'a {
    layer
        .weight_row(k)
        .zip(layer.input_slots())
        .filter(|&(i, s)| mask.get(i) == Some(&true) && alive.get(s) == Some(&true))
}

/// Live-path analysis of one action dimension's mask.
pub fn liveness(arch: &Arch, mask: &[bool]) -> Result<Liveness, EvalError> {
    if mask.len() != arch.num_weights() {
        return Err(EvalError::ParamLength);
    }
    let n = arch.n_inputs();
    let mut alive = [false; MAX_SLOTS];
    alive[..n].iter_mut().for_each(|a| *a = true);
    // Forward: an operator is alive when any of its units has an active weight from an alive slot.
    for layer in arch.layers() {
        for node in layer.nodes() {
            let live = node
                .units()
                .any(|k| live_inputs(&layer, k, mask, &alive).next().is_some());
            alive[node.output_slot] = live;
        }
    }
    // Backward: the output unit is needed; a needed unit needs the alive nodes feeding it.
    let mut needed = [false; MAX_OPS];
    let mut paths = 0;
    let mark = |layer: &Layer, k: usize, needed: &mut [bool; MAX_OPS], paths: &mut usize| {
        for (_, s) in live_inputs(layer, k, mask, &alive) {
            *paths += 1;
            if s >= n {
                needed[s - n] = true;
            }
        }
    };
    mark(&arch.output_layer(), 0, &mut needed, &mut paths);
    for layer in arch.layers().rev() {
        for node in layer.nodes() {
            // Every later layer is marked already, and only later layers read this one.
            if needed[node.index] {
                for k in node.units() {
                    mark(&layer, k, &mut needed, &mut paths);
                }
            }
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
    let mut count = 0;
    let mut mark = |layer: &Layer, k: usize| {
        for (i, _) in live_inputs(layer, k, mask, &live.alive) {
            out[i] = true;
            count += 1;
        }
    };
    // The output unit is always needed; an operator's units are needed with it.
    for layer in arch.layers() {
        for node in layer.nodes().filter(|node| live.needed[node.index]) {
            node.units().for_each(|k| mark(&layer, k));
        }
    }
    mark(&arch.output_layer(), 0);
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
        self.build_forms();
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
        // Compiled slot of each global slot (observations keep theirs).
        let mut slot_map = [u16::MAX; MAX_SLOTS];
        for (s, m) in slot_map.iter_mut().enumerate().take(n) {
            *m = s as u16;
        }
        let first_node = self.nodes.len() as u32;
        let mut n_nodes = 0u16;
        for layer in arch.layers() {
            for node in layer.nodes().filter(|node| live.needed[node.index]) {
                let first_unit = self.units.len() as u32;
                for k in node.units() {
                    self.emit_unit(net, &live, &consts, &slot_map, &layer, k)?;
                }
                self.nodes
                    .push(bank::Node {
                        op: node.op,
                        first_unit,
                    })
                    .map_err(|_| CapacityError::Pool)?;
                slot_map[node.output_slot] = (n + n_nodes as usize) as u16;
                n_nodes += 1;
            }
        }
        let output_unit = self.units.len() as u32;
        self.emit_unit(net, &live, &consts, &slot_map, &arch.output_layer(), 0)?;
        Ok(Program {
            first_node,
            n_nodes,
            output_unit,
            map,
        })
    }

    fn emit_unit(
        &mut self,
        net: &NetworkParams<'_>,
        live: &Liveness,
        consts: &[f32; MAX_SLOTS],
        slot_map: &[u16; MAX_SLOTS],
        layer: &Layer,
        k: usize,
    ) -> Result<(), CompileError> {
        let first_term = self.terms.len() as u32;
        let mut init = 0.0f32;
        let mut leading = true;
        for (i, s) in layer.weight_row(k).zip(layer.input_slots()) {
            if !net.mask[i] {
                continue;
            }
            let w = net.weights[i];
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
                bias: net.biases[layer.bias_index(k)],
            })
            .map_err(|_| CapacityError::Pool)?;
        Ok(())
    }
}
