//! Batch evaluation: one policy (or a whole fleet in mixed contexts) over many observations at
//! once.
//!
//! [`BatchBank::new`] decodes every compiled program of a bank once into a flat instruction list
//! ([`Instr`]). Evaluation then runs each instruction over a block of [`LANES`] robots, so the
//! compiler turns the inner loops into SIMD code. Nothing allocates: the bank's pools are
//! fixed-capacity (`I` instructions in all), and the caller provides the observation, action and
//! status slices and, for a fleet, the scratch buffer.
//!
//! Layout: struct of arrays. For `n` robots, `obs[j * n + i]` is observation `j` of robot `i` and
//! `out[d * n + i]` its action `d`.
//!
//! Two modes ([`Mode`]):
//! - **exact** computes every lane with `libm`'s functions, in the order `PolicyRef::act`
//!   computes, so each robot's action is bit-identical to `act` on its observation (`tanh`, the
//!   squash every action goes through, by [`exact_tanh`]: `libm`'s algorithm without branches,
//!   which vectorises; the other operators by `libm` per lane);
//! - **fast** computes `tanh`, `exp`, `log`, `sin` and `cos` with the vectorisable kernels of
//!   [`crate::fastmath`] (error bound there); additions, multiplications and the operators'
//!   clips are the same.
//!
//! Errors are per robot, as `act` gives them: a NaN or infinite observation is
//! `NonFiniteObservation { index }` and a formula that overflows into NaN is
//! `NonFiniteAction { dim }`. That robot's status holds the error and its actions are left as
//! they were; the other robots are unaffected.

use crate::arch::MAX_INPUTS;
use crate::bank::{ActionMap, CONST_SRC, MAX_ACTIONS, PolicyBank};
use crate::error::{CapacityError, EvalError};
use crate::fastmath;
use crate::ops::{Op, ifelse, safe_div, safe_mul};
use heapless::Vec;

/// Robots evaluated together: each instruction runs over this many lanes.
pub const LANES: usize = 64;

/// The largest number of value slots (observations plus operator outputs) of one program.
const SLOTS: usize = crate::arch::MAX_SLOTS;

/// How the transcendental operators are computed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// `libm` per lane: bit-identical to `PolicyRef::act`.
    Exact,
    /// The vectorisable kernels of [`crate::fastmath`], within their documented error.
    Fast,
}

/// One instruction of a flat program. A unit is `Init`, then its terms, then `Arg` or `Out`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Instr {
    /// Starts a unit's sum at `init`; its `terms` terms and constants follow.
    Init {
        /// The sum's start.
        init: f32,
        /// How many `Term` and `Const` instructions follow before the unit's end.
        terms: u16,
    },
    /// Adds `coef * slot[src]`.
    Term {
        /// Value slot: an observation, or an earlier node's output.
        src: u16,
        /// The weight.
        coef: f32,
    },
    /// Adds a folded constant.
    Const(f32),
    /// Ends a unit: argument `k` of the next node is the sum plus `bias`.
    Arg {
        /// Which argument.
        k: u8,
        /// The unit's bias.
        bias: f32,
    },
    /// Applies `op` to the arguments and writes slot `dst`.
    Node {
        /// The operator.
        op: Op,
        /// The value slot it writes.
        dst: u16,
    },
    /// Ends the output unit of action dimension `dim`: its expression is the sum plus `bias`.
    Out {
        /// The action dimension.
        dim: u8,
        /// The unit's bias.
        bias: f32,
    },
}

/// One policy of a [`BatchBank`]: its context id and where its instructions are.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Entry {
    id: u32,
    first: u32,
    len: u32,
    maps: [ActionMap; MAX_ACTIONS],
}

/// Every policy of a bank as flat instruction lists, for batch evaluation; up to `P` policies
/// and `I` instructions in all.
#[derive(Clone, Debug)]
pub struct BatchBank<const P: usize, const I: usize> {
    n_obs: usize,
    n_actions: usize,
    entries: Vec<Entry, P>,
    instrs: Vec<Instr, I>,
    /// Context id to policy position by table when the ids lie within 256 of each other (an
    /// exported bank numbers its tasks consecutively): `DENSE_NONE` where no policy has the id.
    dense: Option<(u32, [u8; 256])>,
    /// With `dense`: context id (less its lowest) to the policy's slot in its shape, and
    /// `DENSE_NONE` where no policy has the id, up to 256 itself: a fleet's lookup per robot
    /// with one clamp and one load.
    dense_slot: [u8; 257],
    /// Shapes: policies whose instructions are the same but for their numbers and the number of
    /// folded constants between them, with the same action maps, share one instruction list
    /// (`shape_instrs`, constants padded to the most any of them has). A fleet whose robots'
    /// policies all have one shape runs in robot order, each lane looking up its own policy's
    /// numbers in the shape's table (`shape_coefs`), with no grouping at all. The padding adds
    /// `-0.0`, which leaves every sum bit for bit as it was.
    shapes: Vec<Shape, P>,
    /// Per policy: its shape and its slot (column) in the shape's number table.
    shape_of: Vec<(u16, u32), P>,
    shape_instrs: Vec<Instr, I>,
    shape_coefs: Vec<f32, I>,
}

/// One shape of a [`BatchBank`]: its first policy, its padded instruction list and its number
/// table.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Shape {
    first_policy: u16,
    first: u32,
    len: u32,
    /// Where its table starts in `shape_coefs`: one row per instruction, `stride` numbers per
    /// row, the number of the member in slot `s` at column `s`. Rows of 8 or 16 (the members
    /// padded with zeros) are one or two vector registers, so that a lane's number is a
    /// register permute by its slot rather than a load.
    table: u32,
    stride: u32,
}

/// The row length of a shape with `members` policies: 8 or 16 where a row fits one or two AVX2
/// registers, else `members`.
fn table_stride(members: usize) -> usize {
    match members {
        0..=8 => 8,
        9..=16 => 16,
        m => m,
    }
}

/// The number an instruction carries (weight, constant or bias; 0 for a node).
fn number(ins: &Instr) -> f32 {
    match *ins {
        Instr::Init { init: v, .. } | Instr::Const(v) => v,
        Instr::Term { coef, .. } => coef,
        Instr::Arg { bias, .. } | Instr::Out { bias, .. } => bias,
        Instr::Node { .. } => 0.0,
    }
}

/// Whether two instructions are the same but for their numbers.
fn same_kind(x: &Instr, y: &Instr) -> bool {
    match (*x, *y) {
        (Instr::Init { .. }, Instr::Init { .. }) | (Instr::Const(_), Instr::Const(_)) => true,
        (Instr::Term { src: s, .. }, Instr::Term { src: t, .. }) => s == t,
        (Instr::Arg { k: i, .. }, Instr::Arg { k: j, .. }) => i == j,
        (Instr::Out { dim: i, .. }, Instr::Out { dim: j, .. }) => i == j,
        (Instr::Node { op: o, dst: d }, Instr::Node { op: p, dst: e }) => o == p && d == e,
        _ => false,
    }
}

/// The instructions other than folded constants, each with the constants that follow it.
fn skeleton(instrs: &[Instr]) -> impl Iterator<Item = (&Instr, &[Instr])> {
    let mut i = 0;
    core::iter::from_fn(move || {
        let head = instrs.get(i)?;
        let run = instrs[i + 1..]
            .iter()
            .take_while(|x| matches!(x, Instr::Const(_)))
            .count();
        let consts = &instrs[i + 1..i + 1 + run];
        i += 1 + run;
        Some((head, consts))
    })
}

/// A block of `Ok` statuses, copied whole into the status of a block without errors.
static OK_BLOCK: [Result<(), EvalError>; LANES] = [Ok(()); LANES];

/// A [`BatchBank::dense`] entry with no policy.
const DENSE_NONE: u8 = u8::MAX;

/// Per-block working values: every slot, the running sum, a node's arguments and the
/// expressions.
struct Block {
    slots: [[f32; LANES]; SLOTS],
    acc: [f32; LANES],
    args: [[f32; LANES]; 3],
    exprs: [[f32; LANES]; MAX_ACTIONS],
    actions: [[f32; LANES]; MAX_ACTIONS],
}

impl Block {
    fn new() -> Self {
        Block {
            slots: [[0.0; LANES]; SLOTS],
            acc: [0.0; LANES],
            args: [[0.0; LANES]; 3],
            exprs: [[0.0; LANES]; MAX_ACTIONS],
            actions: [[0.0; LANES]; MAX_ACTIONS],
        }
    }
}

impl<const P: usize, const I: usize> BatchBank<P, I> {
    /// Decodes every program of `bank` into instructions (the bank was validated when it was
    /// built or decoded, so every slot index is in range). Each program is expanded on its own,
    /// so a bank whose programs share pool entries can need more than its pools hold:
    /// `CapacityError::Pool` when they do not fit in `I`, `CapacityError::Policies` past `P`.
    pub fn new<const BP: usize, const BN: usize>(
        bank: &PolicyBank<BP, BN>,
    ) -> Result<Self, CapacityError> {
        let mut b = BatchBank {
            n_obs: bank.n_obs(),
            n_actions: bank.n_actions(),
            entries: Vec::new(),
            instrs: Vec::new(),
            dense: None,
            dense_slot: [DENSE_NONE; 257],
            shapes: Vec::new(),
            shape_of: Vec::new(),
            shape_instrs: Vec::new(),
            shape_coefs: Vec::new(),
        };
        for policy in bank.iter() {
            let first = b.instrs.len();
            let mut maps = [ActionMap::UNIT; MAX_ACTIONS];
            for (d, map) in maps.iter_mut().enumerate().take(b.n_actions) {
                let prog = policy.program(d).ok_or(CapacityError::Pool)?;
                *map = prog.map;
                let node_start = prog.first_node as usize;
                let nodes = bank
                    .nodes()
                    .get(node_start..node_start + prog.n_nodes as usize)
                    .ok_or(CapacityError::Pool)?;
                for (i, node) in nodes.iter().enumerate() {
                    for k in 0..node.op.arity() {
                        let unit = bank
                            .units()
                            .get(node.first_unit as usize + k)
                            .ok_or(CapacityError::Pool)?;
                        b.push_unit(bank, unit)?;
                        let bias = unit.bias;
                        b.push(Instr::Arg { k: k as u8, bias })?;
                    }
                    let dst = (b.n_obs + i) as u16;
                    b.push(Instr::Node { op: node.op, dst })?;
                }
                let out = bank
                    .units()
                    .get(prog.output_unit as usize)
                    .ok_or(CapacityError::Pool)?;
                b.push_unit(bank, out)?;
                b.push(Instr::Out {
                    dim: d as u8,
                    bias: out.bias,
                })?;
            }
            let entry = Entry {
                id: policy.context().id,
                first: first as u32,
                len: (b.instrs.len() - first) as u32,
                maps,
            };
            b.entries.push(entry).map_err(|_| CapacityError::Policies)?;
        }
        let (lo, hi) = b
            .entries
            .iter()
            .fold((u32::MAX, 0), |(lo, hi), e| (lo.min(e.id), hi.max(e.id)));
        if !b.entries.is_empty() && hi - lo < 256 && b.entries.len() < usize::from(DENSE_NONE) {
            let mut table = [DENSE_NONE; 256];
            // Reversed, so that the first policy of a repeated id wins, as in `index_of`.
            for (k, e) in b.entries.iter().enumerate().rev() {
                table[(e.id - lo) as usize] = k as u8;
            }
            b.dense = Some((lo, table));
        }
        // Shapes are an optimisation: a bank whose shapes do not fit the pools runs without.
        if b.build_shapes().is_err() {
            b.shapes.clear();
            b.shape_of.clear();
            b.shape_instrs.clear();
            b.shape_coefs.clear();
        }
        if let Some((_, table)) = &b.dense {
            for (slot, &k) in b.dense_slot.iter_mut().zip(table) {
                if let Some(&(_, s)) = b.shape_of.get(usize::from(k)) {
                    // Below 255: a dense bank has fewer policies.
                    *slot = s as u8;
                }
            }
        }
        Ok(b)
    }

    /// Groups the policies by shape and lays out each shape's padded instructions and each
    /// policy's numbers in that layout.
    fn build_shapes(&mut self) -> Result<(), CapacityError> {
        let full = CapacityError::Pool;
        let mut shape_ids: Vec<u16, P> = Vec::new();
        for q in 0..self.entries.len() {
            let id = (0..q)
                .find(|&p| self.compatible(p, q))
                .map_or(q as u16, |p| shape_ids[p]);
            shape_ids.push(id).map_err(|_| CapacityError::Policies)?;
        }
        let (entries, instrs) = (&self.entries, &self.instrs);
        let own = |q: usize| {
            let e = entries[q];
            &instrs[e.first as usize..(e.first + e.len) as usize]
        };
        // Each shape's layout: every skeleton instruction of its first policy, then as many
        // constants as any of its policies has there.
        let mut index_of_id: Vec<(u16, u16), P> = Vec::new();
        for (q, &id) in shape_ids.iter().enumerate() {
            if id as usize != q {
                continue;
            }
            let first = self.shape_instrs.len() as u32;
            for (k, (head, _)) in skeleton(own(q)).enumerate() {
                let most = (q..entries.len())
                    .filter(|&p| shape_ids[p] == id)
                    .filter_map(|p| skeleton(own(p)).nth(k))
                    .map(|(_, c)| c.len())
                    .max()
                    .unwrap_or(0);
                self.shape_instrs.push(*head).map_err(|_| full)?;
                for _ in 0..most {
                    self.shape_instrs
                        .push(Instr::Const(-0.0))
                        .map_err(|_| full)?;
                }
            }
            let len = self.shape_instrs.len() as u32 - first;
            // Each unit's count of terms, the padding's constants included.
            let layout = &mut self.shape_instrs[first as usize..];
            for i in 0..layout.len() {
                let run = layout[i + 1..]
                    .iter()
                    .take_while(|x| matches!(x, Instr::Term { .. } | Instr::Const(_)))
                    .count();
                if let Instr::Init { terms, .. } = &mut layout[i] {
                    *terms = u16::try_from(run).map_err(|_| full)?;
                }
            }
            let index = self.shapes.len() as u16;
            let shape = Shape {
                first_policy: q as u16,
                first,
                len,
                table: 0,
                stride: 0,
            };
            self.shapes
                .push(shape)
                .map_err(|_| CapacityError::Policies)?;
            index_of_id
                .push((id, index))
                .map_err(|_| CapacityError::Policies)?;
        }
        // Each shape's table, zeros where no member writes.
        for (index, shape) in self.shapes.iter_mut().enumerate() {
            let members = index_of_id
                .iter()
                .find(|&&(_, k)| k as usize == index)
                .map_or(0, |&(id, _)| shape_ids.iter().filter(|&&s| s == id).count());
            shape.table = self.shape_coefs.len() as u32;
            shape.stride = table_stride(members) as u32;
            for _ in 0..shape.len * shape.stride {
                self.shape_coefs.push(0.0).map_err(|_| full)?;
            }
        }
        for (q, &id) in shape_ids.iter().enumerate() {
            let index = index_of_id
                .iter()
                .find(|(i, _)| *i == id)
                .map(|&(_, k)| k)
                .ok_or(full)?;
            let slot = shape_ids[..q].iter().filter(|&&s| s == id).count();
            let shape = self.shapes[index as usize];
            let layout =
                &self.shape_instrs[shape.first as usize..(shape.first + shape.len) as usize];
            // Walk the layout and the policy's own list together: its constants first, then the
            // padding's -0.0.
            let mut mine = skeleton(own(q));
            let mut pending: &[Instr] = &[];
            for (j, ins) in layout.iter().enumerate() {
                let v = match ins {
                    Instr::Const(_) => match pending.split_first() {
                        Some((c, rest)) => {
                            pending = rest;
                            number(c)
                        }
                        None => -0.0,
                    },
                    _ => {
                        let (head, consts) = mine.next().ok_or(full)?;
                        pending = consts;
                        number(head)
                    }
                };
                let at = (shape.table + j as u32 * shape.stride) as usize + slot;
                *self.shape_coefs.get_mut(at).ok_or(full)? = v;
            }
            self.shape_of
                .push((index, slot as u32))
                .map_err(|_| CapacityError::Policies)?;
        }
        Ok(())
    }

    /// Whether policies `p` and `q` have the same instructions but for their numbers and the
    /// number of constants between them, and the same action maps.
    fn compatible(&self, p: usize, q: usize) -> bool {
        let (Some(a), Some(b)) = (self.instructions(p), self.instructions(q)) else {
            return false;
        };
        self.entries[p].maps == self.entries[q].maps
            && skeleton(a).count() == skeleton(b).count()
            && skeleton(a)
                .zip(skeleton(b))
                .all(|((x, _), (y, _))| same_kind(x, y))
    }

    fn push(&mut self, i: Instr) -> Result<(), CapacityError> {
        self.instrs.push(i).map_err(|_| CapacityError::Pool)
    }

    fn push_unit<const BP: usize, const BN: usize>(
        &mut self,
        bank: &PolicyBank<BP, BN>,
        unit: &crate::bank::Unit,
    ) -> Result<(), CapacityError> {
        self.push(Instr::Init {
            init: unit.init,
            terms: unit.n_terms,
        })?;
        let s = unit.first_term as usize;
        let terms = bank
            .terms()
            .get(s..s + unit.n_terms as usize)
            .ok_or(CapacityError::Pool)?;
        for t in terms {
            self.push(if t.src == CONST_SRC {
                Instr::Const(t.coef)
            } else {
                Instr::Term {
                    src: t.src,
                    coef: t.coef,
                }
            })?;
        }
        Ok(())
    }

    /// Observation size.
    pub fn n_obs(&self) -> usize {
        self.n_obs
    }

    /// Action dimensions.
    pub fn n_actions(&self) -> usize {
        self.n_actions
    }

    /// Number of policies.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// Whether it holds no policy.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Instructions in use, over every policy.
    pub fn instructions_used(&self) -> usize {
        self.instrs.len()
    }

    /// The instructions of policy `index` (bank order).
    pub fn instructions(&self, index: usize) -> Option<&[Instr]> {
        let e = self.entries.get(index)?;
        self.instrs
            .get(e.first as usize..(e.first + e.len) as usize)
    }

    /// The first policy with the same shape as policy `index` (the same instructions but for their
    /// numbers, and the same action maps); a fleet whose policies share one shape needs no
    /// grouping.
    pub fn shape_of(&self, index: usize) -> Option<usize> {
        let (shape, _) = *self.shape_of.get(index)?;
        Some(self.shapes.get(shape as usize)?.first_policy as usize)
    }

    /// The position of the policy of context `id`, if any (the first, as `PolicyBank::select`).
    pub fn index_of(&self, id: u32) -> Option<usize> {
        match &self.dense {
            Some((lo, table)) => {
                let k = *table.get(id.wrapping_sub(*lo) as usize)?;
                (k != DENSE_NONE).then_some(k as usize)
            }
            None => self.entries.iter().position(|e| e.id == id),
        }
    }

    fn check_shapes(
        &self,
        n: usize,
        obs: &[f32],
        out: &[f32],
        status: &[Result<(), EvalError>],
    ) -> Result<(), EvalError> {
        if obs.len() != self.n_obs * n {
            return Err(EvalError::ObservationLength);
        }
        if out.len() != self.n_actions * n || status.len() != n {
            return Err(EvalError::OutputLength);
        }
        Ok(())
    }

    /// Acts with policy `index` for `status.len()` robots: `obs` holds their observations and
    /// `out` receives their actions (struct of arrays, see the module docs), `status` each
    /// robot's result. Only a wrong slice length or policy index is an error of the call.
    pub fn act(
        &self,
        index: usize,
        obs: &[f32],
        out: &mut [f32],
        status: &mut [Result<(), EvalError>],
        mode: Mode,
    ) -> Result<(), EvalError> {
        let n = status.len();
        self.check_shapes(n, obs, out, status)?;
        let entry = *self.entries.get(index).ok_or(EvalError::NoSuchPolicy)?;
        #[cfg(all(feature = "std", target_arch = "x86_64"))]
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU has AVX2 and FMA, detected just above; that is the function's only
            // requirement. Rust never fuses a multiply and an add by itself, so exact mode is
            // the same IEEE operations in the same order and stays bit-identical; only fast
            // mode's explicit `fastmath::fma` becomes one instruction.
            #[allow(unsafe_code)]
            unsafe {
                self.act_blocks_avx2(&entry, obs, out, status, mode);
            }
            return Ok(());
        }
        self.act_blocks(&entry, obs, out, status, mode);
        Ok(())
    }

    /// [`Self::act_blocks`] compiled for AVX2 and FMA (eight lanes per instruction instead of
    /// four, and fast mode's multiply-adds fused).
    #[cfg(all(feature = "std", target_arch = "x86_64"))]
    #[target_feature(enable = "avx2,fma")]
    fn act_blocks_avx2(
        &self,
        entry: &Entry,
        obs: &[f32],
        out: &mut [f32],
        status: &mut [Result<(), EvalError>],
        mode: Mode,
    ) {
        self.act_blocks(entry, obs, out, status, mode);
    }

    /// Runs every block of consecutive robots.
    #[inline(always)]
    fn act_blocks(
        &self,
        entry: &Entry,
        obs: &[f32],
        out: &mut [f32],
        status: &mut [Result<(), EvalError>],
        mode: Mode,
    ) {
        let n = status.len();
        let mut block = Block::new();
        let mut start = 0;
        while start < n {
            let m = LANES.min(n - start);
            let lanes = Lanes::Range(start, m);
            self.run_block(
                entry,
                &mut block,
                obs,
                n,
                lanes,
                Numbers::Own,
                out,
                status,
                mode,
                false,
            );
            start += m;
        }
    }

    /// Acts for a fleet whose robots sit in different contexts: robot `i` uses the policy of
    /// context `contexts[i]` (an unknown context is `NoSuchPolicy` for that robot). Robots are
    /// grouped by policy internally, through `scratch` (at least `2 * contexts.len()` entries).
    pub fn act_fleet(
        &self,
        contexts: &[u32],
        obs: &[f32],
        out: &mut [f32],
        status: &mut [Result<(), EvalError>],
        scratch: &mut [u32],
        mode: Mode,
    ) -> Result<(), EvalError> {
        let n = contexts.len();
        self.check_shapes(n, obs, out, status)?;
        let scratch = scratch.get_mut(..2 * n).ok_or(EvalError::OutputLength)?;
        #[cfg(all(feature = "std", target_arch = "x86_64"))]
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            // SAFETY: as in `act`: the CPU has AVX2 and FMA, detected just above.
            #[allow(unsafe_code)]
            unsafe {
                self.fleet_avx2(contexts, obs, out, status, scratch, mode);
            }
            return Ok(());
        }
        self.fleet(contexts, obs, out, status, scratch, mode, false);
        Ok(())
    }

    /// [`Self::fleet`] compiled for AVX2 and FMA.
    #[cfg(all(feature = "std", target_arch = "x86_64"))]
    #[target_feature(enable = "avx2,fma")]
    fn fleet_avx2(
        &self,
        contexts: &[u32],
        obs: &[f32],
        out: &mut [f32],
        status: &mut [Result<(), EvalError>],
        scratch: &mut [u32],
        mode: Mode,
    ) {
        self.fleet(contexts, obs, out, status, scratch, mode, true);
    }

    /// Runs a fleet: in robot order when every policy it uses has one shape (each lane looks up
    /// its own policy's numbers), else grouped by policy (a counting sort through `scratch`: the
    /// policy of each robot, then the robots in policy order) and each group run in blocks.
    /// `simd`: the caller runs with AVX2, so the lookups may use it.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn fleet(
        &self,
        contexts: &[u32],
        obs: &[f32],
        out: &mut [f32],
        status: &mut [Result<(), EvalError>],
        scratch: &mut [u32],
        mode: Mode,
        simd: bool,
    ) {
        // A bank of one shape needs no look at the fleet first.
        if let [_] = self.shapes.as_slice()
            && self.shape_of.len() == self.entries.len()
        {
            self.fleet_one_shape(0, contexts, obs, out, status, mode, simd);
            return;
        }
        let n = contexts.len();
        let (policy_of, order) = scratch.split_at_mut(n);
        // Per robot its policy; which policies the fleet uses.
        let mut seen = [false; P];
        for (p, &c) in policy_of.iter_mut().zip(contexts) {
            *p = match self.index_of(c) {
                Some(k) => {
                    seen[k] = true;
                    k as u32
                }
                None => u32::MAX,
            };
        }
        // Whether the policies it uses share one shape.
        let mut shapes = (0..self.entries.len())
            .filter(|&k| seen[k])
            .map(|k| self.shape_of.get(k).map(|&(s, _)| s));
        if let Some(Some(s)) = shapes.next()
            && shapes.all(|t| t == Some(s))
        {
            self.fleet_one_shape(s as usize, contexts, obs, out, status, mode, simd);
            return;
        }
        let mut counts = [0u32; P];
        for &p in policy_of.iter() {
            if let Some(c) = counts.get_mut(p as usize) {
                *c += 1;
            }
        }
        let mut next = [0u32; P];
        let mut offset = 0u32;
        for (p, c) in counts.iter().enumerate() {
            next[p] = offset;
            offset += c;
        }
        for (i, &p) in policy_of.iter().enumerate() {
            match next.get_mut(p as usize) {
                Some(at) => {
                    order[*at as usize] = i as u32;
                    *at += 1;
                }
                None => status[i] = Err(EvalError::NoSuchPolicy),
            }
        }
        let mut block = Block::new();
        let mut begin = 0usize;
        for (p, &count) in counts.iter().enumerate().take(self.entries.len()) {
            let entry = self.entries[p];
            let robots = &order[begin..begin + count as usize];
            for chunk in robots.chunks(LANES) {
                let lanes = Lanes::Index(chunk);
                self.run_block(
                    &entry,
                    &mut block,
                    obs,
                    n,
                    lanes,
                    Numbers::Own,
                    out,
                    status,
                    mode,
                    simd,
                );
            }
            begin += count as usize;
        }
    }

    /// A fleet whose robots' policies (those of known contexts) all have shape `shape`: blocks of
    /// consecutive robots, each lane looking up the numbers of its own policy by its slot in the
    /// shape (robots of unknown contexts are left out of their block and get `NoSuchPolicy`).
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn fleet_one_shape(
        &self,
        shape: usize,
        contexts: &[u32],
        obs: &[f32],
        out: &mut [f32],
        status: &mut [Result<(), EvalError>],
        mode: Mode,
        simd: bool,
    ) {
        let n = contexts.len();
        let sh = self.shapes[shape];
        // The shape's padded instructions, with the first policy's action maps (shared).
        let entry = Entry {
            first: sh.first,
            len: sh.len,
            ..self.entries[sh.first_policy as usize]
        };
        let rows = sh.table as usize..(sh.table + sh.len * sh.stride) as usize;
        let table = &self.shape_coefs[rows];
        let stride = sh.stride as usize;
        // Context to slot: the dense table's policy, then its slot (`u32::MAX`: no policy).
        let slot_of = |c: u32| match self.index_of(c) {
            Some(k) => self.shape_of.get(k).map_or(u32::MAX, |&(_, s)| s),
            None => u32::MAX,
        };
        let mut block = Block::new();
        let mut slots = [0u32; LANES];
        let mut known = [0u32; LANES];
        let mut start = 0;
        while start < n {
            let m = LANES.min(n - start);
            let mut missing = false;
            let robots = &contexts[start..start + m];
            if let Some((lo, _)) = self.dense {
                for (s, &c) in slots.iter_mut().zip(robots) {
                    let at = (c.wrapping_sub(lo) as usize).min(256);
                    let v = self.dense_slot[at];
                    let none = v == DENSE_NONE;
                    *s = if none { u32::MAX } else { u32::from(v) };
                    missing |= none;
                }
            } else {
                for (s, &c) in slots.iter_mut().zip(robots) {
                    *s = slot_of(c);
                    missing |= *s == u32::MAX;
                }
            }
            let lanes = if !missing {
                // Lanes past the robots look up slot 0 and are dropped.
                slots[m..].fill(0);
                Lanes::Range(start, m)
            } else {
                let mut k = 0;
                for i in start..start + m {
                    let s = slots[i - start];
                    if s == u32::MAX {
                        status[i] = Err(EvalError::NoSuchPolicy);
                    } else {
                        known[k] = i as u32;
                        slots[k] = s;
                        k += 1;
                    }
                }
                slots[k..].fill(0);
                Lanes::Index(&known[..k])
            };
            let numbers = Numbers::Lanes(LaneNumbers {
                table,
                stride,
                slots: &slots,
                simd,
            });
            self.run_block(
                &entry, &mut block, obs, n, lanes, numbers, out, status, mode, simd,
            );
            start += m;
        }
    }

    /// Evaluates one block: gathers the robots `lanes` (of the struct of arrays of `n` robots),
    /// runs the policy's instructions (with `bases`: a shape's instructions, each lane reading its
    /// own policy's numbers), checks and scatters the actions.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn run_block(
        &self,
        entry: &Entry,
        b: &mut Block,
        obs: &[f32],
        n: usize,
        lanes: Lanes<'_>,
        numbers: Numbers<'_>,
        out: &mut [f32],
        status: &mut [Result<(), EvalError>],
        mode: Mode,
        simd: bool,
    ) {
        let m = lanes.len();
        // A full block of consecutive robots reads the observations where they are: one
        // reference per observation, resolved here once rather than at every term.
        let mut cols: [&[f32; LANES]; MAX_INPUTS] = [&ZERO_LANES; MAX_INPUTS];
        let mut in_place = 0;
        if let Lanes::Range(start, LANES) = lanes {
            for (j, col) in cols.iter_mut().enumerate().take(self.n_obs) {
                let at = j * n + start;
                // In range: `act` checked `obs.len() == n_obs * n`, and the block is full.
                if let Some(c) = obs
                    .get(at..at + LANES)
                    .and_then(|c| <&[f32; LANES]>::try_from(c).ok())
                {
                    *col = c;
                    in_place += 1;
                }
            }
        }
        let view = ObsView {
            cols: if in_place == self.n_obs {
                &cols[..in_place]
            } else {
                &[]
            },
        };
        for j in 0..self.n_obs {
            if !view.cols.is_empty() {
                break;
            }
            let col = &obs[j * n..(j + 1) * n];
            let slot = &mut b.slots[j];
            match lanes {
                // A full block: a fixed-size copy, no call to memcpy.
                Lanes::Range(start, LANES) => {
                    if let Ok(src) = <&[f32; LANES]>::try_from(&col[start..start + LANES]) {
                        *slot = *src;
                    }
                }
                Lanes::Range(start, _) => slot[..m].copy_from_slice(&col[start..start + m]),
                Lanes::Index(idx) => gather(col, idx, slot, simd),
            }
            // Lanes past the robots compute on zeros and are dropped.
            if m < LANES {
                slot[m..].fill(0.0);
            }
        }
        let range = entry.first as usize..(entry.first + entry.len) as usize;
        match (mode, numbers) {
            (Mode::Exact, Numbers::Own) => run_instrs::<false>(&self.instrs[range], &view, b),
            (Mode::Fast, Numbers::Own) => run_instrs::<true>(&self.instrs[range], &view, b),
            (Mode::Exact, Numbers::Lanes(numbers)) => {
                run_instrs_lanes::<false>(&self.shape_instrs[range], &numbers, &view, b)
            }
            (Mode::Fast, Numbers::Lanes(numbers)) => {
                run_instrs_lanes::<true>(&self.shape_instrs[range], &numbers, &view, b)
            }
        }
        let actions = &mut b.actions;
        for ((a, e), map) in actions
            .iter_mut()
            .zip(&b.exprs)
            .zip(entry.maps)
            .take(self.n_actions)
        {
            match (mode, map == ActionMap::UNIT) {
                // tanh lies in [-1, 1] (or is NaN), where the unit map is the identity.
                (Mode::Exact, true) => squash_block::<false>(e, a),
                (Mode::Fast, true) => squash_block::<true>(e, a),
                (Mode::Exact, false) => {
                    squash_block::<false>(e, a);
                    a.iter_mut().for_each(|v| *v = map.apply(*v));
                }
                (Mode::Fast, false) => {
                    squash_block::<true>(e, a);
                    a.iter_mut().for_each(|v| *v = map.apply(*v));
                }
            }
        }
        // The checks of `act`, lane-parallel, as one sum per lane of the observations and
        // actions: a non-finite observation or a NaN action makes it non-finite. So can finite
        // values near `f32::MAX` (an overflow), so a lane whose sum is not finite is looked at
        // robot by robot below, and only a real non-finite value is an error.
        let mut probe = [0.0f32; LANES];
        for j in 0..self.n_obs {
            let slot = view.slot(&b.slots, j);
            for l in 0..LANES {
                probe[l] += slot[l];
            }
        }
        for a in &actions[..self.n_actions] {
            for l in 0..LANES {
                probe[l] += a[l];
            }
        }
        // Whether any lane is not finite, as one OR over the lanes (it vectorises; a search
        // that stops at the first ran byte by byte, a sixth of an affine policy's block). The
        // lanes past the robots hold zeros and a finite action.
        let all_good = !probe.iter().fold(false, |bad, p| bad | !p.is_finite());
        let bad = |l: usize| !probe[l].is_finite();
        if let (true, Lanes::Index(idx)) = (all_good, lanes) {
            for (d, a) in actions.iter().enumerate().take(self.n_actions) {
                let col = &mut out[d * n..(d + 1) * n];
                for (&i, &v) in idx.iter().zip(a) {
                    col[i as usize] = v;
                }
            }
            for &i in idx {
                status[i as usize] = Ok(());
            }
            return;
        }
        if let (true, Lanes::Range(start, _)) = (all_good, lanes) {
            for (d, a) in actions.iter().enumerate().take(self.n_actions) {
                let dst = &mut out[d * n + start..d * n + start + m];
                match <&mut [f32; LANES]>::try_from(&mut *dst) {
                    Ok(dst) => *dst = *a,
                    Err(_) => dst.copy_from_slice(&a[..m]),
                }
            }
            let st = &mut status[start..start + m];
            match <&mut [Result<(), EvalError>; LANES]>::try_from(&mut *st) {
                // A copy of whole statuses: `[Ok(()); LANES]` compiles to a two-byte store per
                // robot (only the tag of `Ok` is defined), this to a few vector moves.
                Ok(st) => *st = OK_BLOCK,
                Err(_) => st.fill(Ok(())),
            }
            return;
        }
        // Per robot, in `act`'s order: the first non-finite observation, else the first NaN
        // action; the actions of a robot with an error are left as they were.
        for l in 0..m {
            let i = lanes.robot(l);
            let error = if !bad(l) {
                None
            } else if let Some(j) =
                (0..self.n_obs).find(|&j| !view.slot(&b.slots, j)[l].is_finite())
            {
                Some(EvalError::NonFiniteObservation { index: j as u16 })
            } else {
                (0..self.n_actions)
                    .find(|&d| actions[d][l].is_nan())
                    .map(|d| EvalError::NonFiniteAction { dim: d as u16 })
            };
            status[i] = match error {
                None => {
                    for (d, a) in actions.iter().enumerate().take(self.n_actions) {
                        out[d * n + i] = a[l];
                    }
                    Ok(())
                }
                Some(e) => Err(e),
            };
        }
    }
}

/// Where a block's numbers (weights, constants, biases) come from.
#[derive(Clone, Copy)]
enum Numbers<'a> {
    /// The policy's own instructions.
    Own,
    /// A shape's instructions, each lane looking up its policy's numbers.
    Lanes(LaneNumbers<'a>),
}

/// A shape's number table and each lane's slot in it.
#[derive(Clone, Copy)]
struct LaneNumbers<'a> {
    /// One row of `stride` numbers per instruction of the shape.
    table: &'a [f32],
    stride: usize,
    /// Per lane, its policy's column (below `stride`; lanes without a robot hold 0).
    slots: &'a [u32; LANES],
    /// Whether the CPU has AVX2 (the lookups permute registers).
    #[cfg_attr(not(all(feature = "std", target_arch = "x86_64")), allow(dead_code))]
    simd: bool,
}

/// Which robots a block holds: a run of consecutive robots, or any robots by index.
#[derive(Clone, Copy)]
enum Lanes<'a> {
    /// Robots `start..start + len`.
    Range(usize, usize),
    /// These robots.
    Index(&'a [u32]),
}

impl Lanes<'_> {
    fn len(&self) -> usize {
        match self {
            Lanes::Range(_, m) => *m,
            Lanes::Index(idx) => idx.len(),
        }
    }

    fn robot(&self, lane: usize) -> usize {
        match self {
            Lanes::Range(start, _) => start + lane,
            Lanes::Index(idx) => idx[lane] as usize,
        }
    }
}

/// The output squash `tanh` over a block.
#[inline(always)]
fn squash_block<const FAST: bool>(e: &[f32; LANES], a: &mut [f32; LANES]) {
    for (a, &e) in a.iter_mut().zip(e) {
        *a = if FAST {
            fastmath::tanh(e)
        } else {
            exact_tanh(e)
        };
    }
}

/// Where a block's observations are read: straight from the caller's struct of arrays for a full
/// block of consecutive robots (no copy), from the block's slots otherwise.
#[derive(Clone, Copy)]
struct ObsView<'a> {
    /// Per observation, its lanes in the caller's slice; empty when they were copied to the
    /// slots.
    cols: &'a [&'a [f32; LANES]],
}

impl ObsView<'_> {
    /// Slot `src` of the block: observation `src` of each lane, or an earlier node's values.
    #[inline(always)]
    fn slot<'s>(&'s self, slots: &'s [[f32; LANES]; SLOTS], src: usize) -> &'s [f32; LANES] {
        match self.cols.get(src) {
            Some(col) => col,
            None => &slots[src],
        }
    }
}

/// The lanes of a [`ObsView`] column not yet pointed at an observation.
static ZERO_LANES: [f32; LANES] = [0.0; LANES];

/// Lanes of a unit's sum kept in registers at a time (four AVX2 registers).
const QUARTER: usize = 32;
const _: () = assert!(LANES.is_multiple_of(QUARTER));

/// Runs a flat program over one block. `FAST` picks the transcendental kernels.
#[inline(always)]
fn run_instrs<const FAST: bool>(instrs: &[Instr], view: &ObsView<'_>, b: &mut Block) {
    let mut rest = instrs;
    while let Some((ins, tail)) = rest.split_first() {
        rest = tail;
        match *ins {
            Instr::Init { init: v, terms } => {
                // A unit's terms run in one loop per quarter of the block, the sum in a local
                // of four registers (through `b.acc` every term loaded and stored the whole
                // sum, and a whole block's sum does not fit the registers).
                let (terms, tail) = rest.split_at((terms as usize).min(rest.len()));
                rest = tail;
                // The unit's end, fused: its sum plus the bias goes straight to the argument or
                // the expression it feeds (one pass over the lanes fewer).
                let (dst, bias) = match rest.first() {
                    Some(&Instr::Arg { k, bias }) => (b.args.get_mut(k as usize), bias),
                    _ => (None, 0.0),
                };
                let fused = dst.is_some();
                let dst = match dst {
                    Some(d) => d,
                    None => &mut b.acc,
                };
                if fused {
                    rest = &rest[1..];
                }
                for (q, out) in dst.chunks_exact_mut(QUARTER).enumerate() {
                    let mut acc = [v; QUARTER];
                    for ins in terms {
                        match *ins {
                            Instr::Term { src, coef } => {
                                let x =
                                    &view.slot(&b.slots, src as usize)[q * QUARTER..][..QUARTER];
                                for (a, &x) in acc.iter_mut().zip(x) {
                                    // Unfused in fast mode too: the sums stay exact mode's,
                                    // so only the kernels differ (a fused sum moves an
                                    // argument of a division or an `ifelse` across its edge).
                                    *a += coef * x;
                                }
                            }
                            Instr::Const(v) => {
                                for a in acc.iter_mut() {
                                    *a += v;
                                }
                            }
                            _ => {}
                        }
                    }
                    if fused {
                        for (o, &a) in out.iter_mut().zip(&acc) {
                            *o = a + bias;
                        }
                    } else {
                        out.copy_from_slice(&acc);
                    }
                }
            }
            Instr::Term { src, coef } => {
                let x = view.slot(&b.slots, src as usize);
                for (a, &x) in b.acc.iter_mut().zip(x) {
                    *a += coef * x;
                }
            }
            Instr::Const(v) => {
                for a in b.acc.iter_mut() {
                    *a += v;
                }
            }
            Instr::Arg { k, bias } => {
                let arg = &mut b.args[k as usize];
                for (y, &a) in arg.iter_mut().zip(&b.acc) {
                    *y = a + bias;
                }
            }
            Instr::Out { dim, bias } => {
                let e = &mut b.exprs[dim as usize];
                for (y, &a) in e.iter_mut().zip(&b.acc) {
                    *y = a + bias;
                }
            }
            Instr::Node { op, dst } => {
                let [a0, a1, a2] = &b.args;
                let y = &mut b.slots[dst as usize];
                apply_block::<FAST>(op, a0, a1, a2, y);
            }
        }
    }
}

/// [`run_instrs`] over a shape's instructions, each lane with its own policy's numbers.
#[inline(always)]
fn run_instrs_lanes<const FAST: bool>(
    instrs: &[Instr],
    numbers: &LaneNumbers<'_>,
    view: &ObsView<'_>,
    b: &mut Block,
) {
    #[cfg(all(feature = "std", target_arch = "x86_64"))]
    if numbers.simd && matches!(numbers.stride, 8 | 16) {
        run_lanes::<FAST, true>(instrs, numbers, view, b);
        return;
    }
    run_lanes::<FAST, false>(instrs, numbers, view, b);
}

/// The numbers of row `j` for the lanes of quarter `q`: lane `l` gets `row[slots[l]]`.
/// `SIMD`: by register permutes (the caller checked AVX2 and a stride of 8 or 16).
#[inline(always)]
fn lookup<const SIMD: bool>(numbers: &LaneNumbers<'_>, j: usize, q: usize) -> [f32; QUARTER] {
    let stride = numbers.stride;
    let row = &numbers.table[j * stride..(j + 1) * stride];
    let slots: &[u32; QUARTER] = numbers.slots[q * QUARTER..][..QUARTER]
        .try_into()
        .unwrap_or(&[0; QUARTER]);
    #[cfg(all(feature = "std", target_arch = "x86_64"))]
    if SIMD {
        // SAFETY: `SIMD` is set only on the AVX2 path, after runtime detection.
        #[allow(unsafe_code)]
        return unsafe { simd::lookup(row, slots) };
    }
    let last = stride - 1;
    let mut c = [0.0; QUARTER];
    for (c, &s) in c.iter_mut().zip(slots) {
        *c = row[(s as usize).min(last)];
    }
    c
}

/// [`run_instrs_lanes`] with the lookup picked: a unit's sum in registers a quarter of the block
/// at a time, as in [`run_instrs`], every number looked up per lane.
#[inline(always)]
fn run_lanes<const FAST: bool, const SIMD: bool>(
    instrs: &[Instr],
    numbers: &LaneNumbers<'_>,
    view: &ObsView<'_>,
    b: &mut Block,
) {
    let mut j = 0;
    while let Some(ins) = instrs.get(j) {
        match *ins {
            Instr::Init { terms, .. } => {
                let end = (j + 1 + terms as usize).min(instrs.len());
                // The unit's end: the argument or the expression its sum plus bias feeds.
                let dst = match instrs.get(end) {
                    Some(&Instr::Arg { k, .. }) => b.args.get_mut(k as usize),
                    Some(&Instr::Out { dim, .. }) => b.exprs.get_mut(dim as usize),
                    _ => None,
                };
                let Some(dst) = dst else {
                    // Not a layout `new` makes; nothing to write the sum to.
                    j = end;
                    continue;
                };
                for (q, out) in dst.chunks_exact_mut(QUARTER).enumerate() {
                    let mut acc = lookup::<SIMD>(numbers, j, q);
                    for (t, ins) in instrs[j + 1..end].iter().enumerate() {
                        let c = lookup::<SIMD>(numbers, j + 1 + t, q);
                        match *ins {
                            Instr::Term { src, .. } => {
                                let x =
                                    &view.slot(&b.slots, src as usize)[q * QUARTER..][..QUARTER];
                                for ((a, &x), &c) in acc.iter_mut().zip(x).zip(&c) {
                                    *a += c * x;
                                }
                            }
                            _ => {
                                for (a, &c) in acc.iter_mut().zip(&c) {
                                    *a += c;
                                }
                            }
                        }
                    }
                    let bias = lookup::<SIMD>(numbers, end, q);
                    for ((o, &a), &c) in out.iter_mut().zip(&acc).zip(&bias) {
                        *o = a + c;
                    }
                }
                j = end + 1;
            }
            Instr::Node { op, dst } => {
                let [a0, a1, a2] = &b.args;
                let y = &mut b.slots[dst as usize];
                apply_block::<FAST>(op, a0, a1, a2, y);
                j += 1;
            }
            // Every term, constant and unit end follows its unit's `Init`.
            _ => j += 1,
        }
    }
}

/// `slot[l] = col[idx[l]]` for the block's lanes (by AVX2 gathers where `simd`: the CPU has it).
#[inline(always)]
fn gather(col: &[f32], idx: &[u32], slot: &mut [f32; LANES], simd: bool) {
    #[cfg(all(feature = "std", target_arch = "x86_64"))]
    if simd {
        // SAFETY: `simd` is set only on the AVX2 path, after runtime detection.
        #[allow(unsafe_code)]
        unsafe {
            simd::gather(col, idx, slot)
        };
        return;
    }
    #[cfg(not(all(feature = "std", target_arch = "x86_64")))]
    let _ = simd;
    for (v, &i) in slot.iter_mut().zip(idx) {
        *v = col[i as usize];
    }
}

/// The AVX2 lookup: a row of 8 or 16 numbers in one or two registers, permuted by the slots.
#[cfg(all(feature = "std", target_arch = "x86_64"))]
mod simd {
    use super::LANES;
    use super::QUARTER;
    use core::arch::x86_64::{
        __m256, _mm256_blendv_ps, _mm256_castsi256_ps, _mm256_i32gather_ps, _mm256_loadu_ps,
        _mm256_loadu_si256, _mm256_permutevar8x32_ps, _mm256_slli_epi32, _mm256_storeu_ps,
    };

    /// `slot[l] = col[idx[l]]`, eight lanes per gather instruction (a scalar load per lane was
    /// a third of a grouped fleet's time).
    #[target_feature(enable = "avx2")]
    #[inline]
    #[allow(unsafe_code)]
    pub(super) fn gather(col: &[f32], idx: &[u32], slot: &mut [f32; LANES]) {
        // The gathers read `col` at the indices: every one is checked against its length here
        // (one vectorised max), so they stay inside it.
        let top = idx.iter().fold(0u32, |m, &i| m.max(i)) as usize;
        if top >= col.len() || col.len() > i32::MAX as usize {
            for (v, &i) in slot.iter_mut().zip(idx) {
                *v = col[i as usize];
            }
            return;
        }
        for (v, i) in slot.chunks_exact_mut(8).zip(idx.chunks(8)) {
            match <&[u32; 8]>::try_from(i) {
                Ok(i) => {
                    // SAFETY: `i` holds 8 u32; each is below `col.len()` (checked above), so
                    // every gathered element lies in `col`; `v` holds 8 floats.
                    unsafe {
                        let at = _mm256_loadu_si256(i.as_ptr().cast());
                        let g = _mm256_i32gather_ps::<4>(col.as_ptr(), at);
                        _mm256_storeu_ps(v.as_mut_ptr(), g);
                    }
                }
                Err(_) => {
                    for (v, &i) in v.iter_mut().zip(i) {
                        *v = col[i as usize];
                    }
                }
            }
        }
    }

    /// `row[slots[l]]` for each lane; `row` has 8 or 16 numbers and every slot is below that.
    #[target_feature(enable = "avx2")]
    #[inline]
    // Loads and stores through pointers into slices of the right length: the only unsafe of the
    // lookup. A portable lookup is a scalar load per lane, slower than the arithmetic it feeds.
    #[allow(unsafe_code)]
    pub(super) fn lookup(row: &[f32], slots: &[u32; QUARTER]) -> [f32; QUARTER] {
        let mut c = [0.0f32; QUARTER];
        let lo: &[f32; 8] = row[..8].try_into().unwrap_or(&[0.0; 8]);
        // SAFETY: `lo` holds 8 floats.
        let lo: __m256 = unsafe { _mm256_loadu_ps(lo.as_ptr()) };
        let hi: Option<__m256> = row.get(8..16).map(|h| {
            // SAFETY: `h` holds 8 floats.
            unsafe { _mm256_loadu_ps(h.as_ptr()) }
        });
        for (c, s) in c.chunks_exact_mut(8).zip(slots.chunks_exact(8)) {
            // SAFETY: `s` holds 8 u32 (32 bytes); the load is unaligned.
            let idx = unsafe { _mm256_loadu_si256(s.as_ptr().cast()) };
            // Lanes take the slot's low three bits; slot bit 3 picks the second register.
            let mut v = _mm256_permutevar8x32_ps(lo, idx);
            if let Some(hi) = hi {
                let upper = _mm256_permutevar8x32_ps(hi, idx);
                let pick = _mm256_castsi256_ps(_mm256_slli_epi32::<28>(idx));
                v = _mm256_blendv_ps(v, upper, pick);
            }
            // SAFETY: `c` holds 8 floats.
            unsafe { _mm256_storeu_ps(c.as_mut_ptr(), v) };
        }
        c
    }
}

/// One operator over a block of lanes.
#[inline(always)]
fn apply_block<const FAST: bool>(
    op: Op,
    a0: &[f32; LANES],
    a1: &[f32; LANES],
    a2: &[f32; LANES],
    y: &mut [f32; LANES],
) {
    macro_rules! lanes {
        (|$a:ident| $e:expr) => {
            for (y, &$a) in y.iter_mut().zip(a0) {
                *y = $e;
            }
        };
    }
    match op {
        Op::Mul => {
            for l in 0..LANES {
                y[l] = safe_mul(a0[l], a1[l]);
            }
        }
        Op::Div => {
            for l in 0..LANES {
                y[l] = safe_div(a0[l], a1[l]);
            }
        }
        Op::Identity => lanes!(|a| a),
        Op::Relu => lanes!(|a| if a > 0.0 { a } else { 0.0 }),
        Op::IfElse if FAST => {
            for l in 0..LANES {
                let s = 1.0 / (1.0 + fastmath::exp(-a0[l]));
                y[l] = s * a1[l] + (1.0 - s) * a2[l];
            }
        }
        Op::IfElse => {
            for l in 0..LANES {
                y[l] = ifelse(a0[l], a1[l], a2[l]);
            }
        }
        Op::Log if FAST => lanes!(|a| fastmath::safe_log(a)),
        Op::Exp if FAST => lanes!(|a| fastmath::safe_exp(a)),
        Op::Tanh if FAST => lanes!(|a| fastmath::tanh(a)),
        Op::Tanh => lanes!(|a| exact_tanh(a)),
        Op::Sin if FAST => fastmath::sin_block(a0, y),
        Op::Cos if FAST => fastmath::cos_block(a0, y),
        op => lanes!(|a| op.apply(&[a])),
    }
}

/// `libm::tanhf` bit for bit, as straight-line code with selects instead of branches, so that a
/// loop over a block of lanes vectorises. It follows libm's `tanhf` and, for the arguments
/// `tanhf` passes it (`2|x|` up to 20 and `-2|x|` down to -0.511), its `expm1f`, operation for
/// operation; a branch not taken is computed and discarded. Checked against `libm::tanhf` on
/// every `f32` (`exact_tanh_is_libm_bit_for_bit`).
#[inline(always)]
pub fn exact_tanh(x: f32) -> f32 {
    // libm's constants, by their bits.
    const LN2_HI: f32 = f32::from_bits(0x3f31_7180);
    const LN2_LO: f32 = f32::from_bits(0x3717_f7d1);
    const INV_LN2: f32 = f32::from_bits(0x3fb8_aa3b);
    const Q1: f32 = -3.333_321_2e-2;
    const Q2: f32 = 1.580_717e-3;
    let bits = x.to_bits();
    let negative = bits >> 31 != 0;
    let w = bits & 0x7fff_ffff;
    let ax = f32::from_bits(w);
    // tanhf: expm1f(2|x|) above log(5/3)/2, expm1f(-2|x|) below.
    let upper = w > 0x3e82_c578;
    let u = if upper { 2.0 * ax } else { -2.0 * ax };

    // expm1f(u) for those arguments.
    let hu = u.to_bits() & 0x7fff_ffff;
    let usign = u < 0.0;
    let reduce = hu > 0x3eb1_7218;
    let near = hu < 0x3F85_1592;
    let kf = (INV_LN2 * u + if usign { -0.5 } else { 0.5 }) as i32;
    let t = kf as f32;
    let (hi, lo, k) = if near {
        if usign {
            (u + LN2_HI, -LN2_LO, -1)
        } else {
            (u - LN2_HI, LN2_LO, 1)
        }
    } else {
        (u - t * LN2_HI, t * LN2_LO, kf)
    };
    let xr_reduced = hi - lo;
    let c_reduced = (hi - xr_reduced) - lo;
    let (xr, c, k) = if reduce {
        (xr_reduced, c_reduced, k)
    } else {
        (u, 0.0, 0)
    };
    let hfx = 0.5 * xr;
    let hxs = xr * hfx;
    let r1 = 1.0 + hxs * (Q1 + hxs * Q2);
    let tt = 3.0 - r1 * hfx;
    let e0 = hxs * ((r1 - tt) / (6.0 - xr * tt));
    let k0 = xr - (xr * e0 - hxs);
    let e = xr * (e0 - c) - c;
    let e = e - hxs;
    let km1 = 0.5 * (xr - e) - 0.5;
    let k1 = if xr < -0.25 {
        -2.0 * (e - (xr + 0.5))
    } else {
        1.0 + 2.0 * (xr - e)
    };
    let twopk = f32::from_bits((0x7f_i32.wrapping_add(k) as u32).wrapping_shl(23));
    let uf = f32::from_bits((0x7f_i32.wrapping_sub(k) as u32).wrapping_shl(23));
    let kbig = if k < 23 {
        (xr - e + (1.0 - uf)) * twopk
    } else {
        (xr - (e + uf) + 1.0) * twopk
    };
    let em1 = match k {
        0 => k0,
        -1 => km1,
        1 => k1,
        _ => kbig,
    };
    // expm1f returns its argument below 2^-25.
    let em1 = if !reduce && hu < 0x3300_0000 { u } else { em1 };

    let y = if w > 0x3f0c_9f54 {
        if w > 0x4120_0000 {
            1.0 + 0.0 / ax
        } else {
            1.0 - 2.0 / (em1 + 2.0)
        }
    } else if upper {
        em1 / (em1 + 2.0)
    } else if w >= 0x0080_0000 {
        -em1 / (em1 + 2.0)
    } else {
        ax
    };
    if negative { -y } else { y }
}

#[cfg(test)]
mod tests {
    use super::{BatchBank, Mode, exact_tanh};
    use crate::EvalError;
    use crate::arch::{Arch, ArchKind};
    use crate::bank::{ActionMap, Context, PolicyBank};
    use crate::dense::NetworkParams;

    /// A bank of `count` CartPole-form policies `tanh(c1*theta + c2*theta_dot + b)` with ids
    /// `first + k * spacing`: the same mask, so one shape.
    fn affine_bank(count: u32, first: u32, spacing: u32) -> PolicyBank<32, 512> {
        let arch = Arch::new(ArchKind::Arranged0, 4).unwrap();
        let (nw, nb) = (arch.num_weights(), arch.num_biases());
        let out = arch.weight_offset(6);
        let mut bank = PolicyBank::new(arch, 1).unwrap();
        for k in 0..count {
            let (mut w, mut m, mut b) = (vec![0.0f32; nw], vec![false; nw], vec![0.0f32; nb]);
            (w[out + 2], m[out + 2]) = (1.0 + 0.37 * k as f32, true);
            (w[out + 3], m[out + 3]) = (0.5 - 0.11 * k as f32, true);
            b[nb - 1] = 0.01 * k as f32;
            let net = NetworkParams {
                weights: &w,
                mask: &m,
                biases: &b,
            };
            let ctx = Context {
                id: first + k * spacing,
                values: heapless::Vec::new(),
            };
            bank.push_compiled(&arch, ctx, &[net], &[ActionMap::UNIT])
                .unwrap();
        }
        bank
    }

    #[test]
    fn huge_finite_observations_are_not_errors() {
        // Observations near f32::MAX whose sum overflows: the lane-parallel check sees a
        // non-finite sum, and the robot-by-robot look finds nothing non-finite, as `act` does.
        let bank = affine_bank(3, 40, 1);
        let batch = BatchBank::<32, 4096>::new(&bank).unwrap();
        let robots = super::LANES + 5;
        let mut obs = vec![0.1f32; 4 * robots];
        for i in (0..robots).step_by(3) {
            (obs[i], obs[robots + i]) = (3e38, 3e38);
        }
        obs[2 * robots + 7] = f32::INFINITY;
        for mode in [Mode::Exact, Mode::Fast] {
            let mut out = vec![7.0f32; robots];
            let mut status = vec![Ok(()); robots];
            batch.act(1, &obs, &mut out, &mut status, mode).unwrap();
            let policy = bank.policy(1).unwrap();
            for i in 0..robots {
                let row: Vec<f32> = (0..4).map(|j| obs[j * robots + i]).collect();
                let mut a = [7.0f32];
                let r = policy.act(&row, &mut a);
                assert_eq!(status[i], r, "robot {i} {mode:?}");
                if i % 3 == 0 && i != 7 {
                    assert_eq!(
                        r,
                        Ok(()),
                        "robot {i}: a huge finite observation is no error"
                    );
                }
                if mode == Mode::Exact {
                    assert_eq!(out[i].to_bits(), a[0].to_bits(), "robot {i}");
                }
            }
        }
    }

    #[test]
    fn both_lookups_of_a_one_shape_fleet_are_act_bit_for_bit() {
        // 6, 12 and 20 members: rows of 8 and 16 (the AVX2 permutes) and of 20 (the portable
        // lookup only); dense ids and ids too far apart for the dense table; an unknown
        // context every 29th robot.
        for (count, spacing) in [(6, 1), (12, 1), (20, 1), (12, 1000)] {
            let bank = affine_bank(count, 40, spacing);
            let batch = BatchBank::<32, 4096>::new(&bank).unwrap();
            assert!((0..count as usize).all(|p| batch.shape_of(p) == Some(0)));
            let robots = 3 * super::LANES + 11;
            let obs: Vec<f32> = (0..4 * robots)
                .map(|i| ((i * 7919) % 1000) as f32 / 250.0 - 2.0)
                .collect();
            let contexts: Vec<u32> = (0..robots as u32)
                .map(|i| {
                    if i % 29 == 3 {
                        7
                    } else {
                        40 + (i % count) * spacing
                    }
                })
                .collect();
            for simd in [false, true] {
                #[cfg(all(feature = "std", target_arch = "x86_64"))]
                if simd && !std::is_x86_feature_detected!("avx2") {
                    continue;
                }
                #[cfg(not(all(feature = "std", target_arch = "x86_64")))]
                if simd {
                    continue;
                }
                let mut out = vec![7.0f32; robots];
                let mut status = vec![Ok(()); robots];
                let mut scratch = vec![0u32; 2 * robots];
                batch.fleet(
                    &contexts,
                    &obs,
                    &mut out,
                    &mut status,
                    &mut scratch,
                    Mode::Exact,
                    simd,
                );
                for (i, &c) in contexts.iter().enumerate() {
                    let row: Vec<f32> = (0..4).map(|j| obs[j * robots + i]).collect();
                    let mut a = [7.0f32];
                    let r = bank.select(c).and_then(|p| p.act(&row, &mut a));
                    assert_eq!(status[i], r, "robot {i}, {count} policies, simd {simd}");
                    assert_eq!(out[i].to_bits(), a[0].to_bits(), "robot {i}, simd {simd}");
                    if c == 7 {
                        assert_eq!(status[i], Err(EvalError::NoSuchPolicy));
                    }
                }
            }
        }
    }

    fn same(a: f32, b: f32) -> bool {
        a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
    }

    #[test]
    fn exact_tanh_is_libm_bit_for_bit() {
        let mut bits = 0u64;
        while bits <= u64::from(u32::MAX) {
            let x = f32::from_bits(bits as u32);
            assert!(
                same(exact_tanh(x), libm::tanhf(x)),
                "x = {x:e} ({bits:#x}): {} vs {}",
                exact_tanh(x),
                libm::tanhf(x)
            );
            bits += 61;
        }
        for i in -100_000..=100_000 {
            let x = i as f32 * 1e-4;
            assert!(same(exact_tanh(x), libm::tanhf(x)), "x = {x:e}");
        }
    }

    #[test]
    #[ignore = "all 2^32 inputs: about a minute in release"]
    fn exact_tanh_is_libm_bit_for_bit_everywhere() {
        for bits in 0..=u32::MAX {
            let x = f32::from_bits(bits);
            assert!(same(exact_tanh(x), libm::tanhf(x)), "x = {x:e} ({bits:#x})");
        }
    }
}
