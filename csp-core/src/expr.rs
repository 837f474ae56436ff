//! Readable formulas of compiled policies.
//!
//! A program prints as one formula over named inputs. Numbers are rounded for display only (four
//! significant digits); the constants of a unit (folded terms and bias) are shown as their sum.
//! The safe operators print under their own names so the formula never claims more than the
//! policy computes:
//!
//! | printed | computes |
//! |---|---|
//! | `smul(a, b)` | `clip(a, -100, 100) * clip(b, -100, 100)` |
//! | `sdiv(a, b)` | `a / b` if `b >= 0.01`, else `0` |
//! | `slog(x)` | `ln(max(x, 0.001))` |
//! | `sexp(x)` | `exp(clip(x, -10, 4))` |
//! | `sin`, `cos`, `tanh`, `relu` | themselves |
//! | `ifelse(c, a, b)` | `sigmoid(c) * a + (1 - sigmoid(c)) * b` |
//! | `id(x)` | `x` |
//!
//! The deployed action is `tanh(formula)`; when the action box is not `[-1, 1]` the printer wraps
//! it as `box[low, high](tanh(...))`, the affine map onto the box.

use crate::bank::{CONST_SRC, PolicyRef, Program, Unit};
use crate::ops::Op;
use core::fmt::{self, Write};

/// A displayable formula of one action dimension.
pub struct Expression<'a, 'n, const P: usize, const N: usize> {
    policy: PolicyRef<'a, P, N>,
    program: &'a Program,
    names: &'n [&'n str],
    squashed: bool,
    /// Print nodes as `n{i}` references (after their definitions) instead of inline.
    by_reference: bool,
}

/// Inline size (in printed terms) above which a formula prints as a list of definitions
/// `n0 = ...; n1 = ...;` followed by the output: a dense network inlined would repeat shared
/// subexpressions exponentially often.
pub const INLINE_LIMIT: u64 = 400;

impl<'a, const P: usize, const N: usize> PolicyRef<'a, P, N> {
    /// The deployed action of dimension `dim` as a formula: `tanh(...)`, with the box map when it
    /// is not `[-1, 1]`. Inputs print as `names[i]`, or `s{i}` where a name is missing.
    pub fn expression<'n>(
        &self,
        dim: usize,
        names: &'n [&'n str],
    ) -> Option<Expression<'a, 'n, P, N>> {
        Some(Expression {
            policy: *self,
            program: self.program(dim)?,
            names,
            squashed: true,
            by_reference: false,
        })
    }

    /// The deployed action of dimension `dim` as a list of definitions, every operator node
    /// once: `n0 = ...; n1 = ...; tanh(...)` over `n{i}` references. This is the form the
    /// operation counts ([`PolicyRef::cost`]) count, and the form [`PolicyRef::expression`]
    /// falls back to when the inline formula would be long; inline, a node that two units read
    /// prints twice although the policy computes it once.
    pub fn definitions<'n>(
        &self,
        dim: usize,
        names: &'n [&'n str],
    ) -> Option<Expression<'a, 'n, P, N>> {
        self.expression(dim, names).map(|e| Expression {
            by_reference: true,
            ..e
        })
    }

    /// The pre-squash formula of dimension `dim` (what the symbolic network computes).
    pub fn raw_expression<'n>(
        &self,
        dim: usize,
        names: &'n [&'n str],
    ) -> Option<Expression<'a, 'n, P, N>> {
        self.expression(dim, names).map(|e| Expression {
            squashed: false,
            ..e
        })
    }
}

/// Writes `v` with four significant digits, in scientific notation outside [1e-3, 1e4).
pub fn write_number(f: &mut impl Write, v: f32) -> fmt::Result {
    let a = libm::fabsf(v);
    if a == 0.0 {
        return f.write_str("0");
    }
    if !(1e-3..1e4).contains(&a) {
        return write!(f, "{v:.3e}");
    }
    let digits = libm::floorf(libm::log10f(a)) as i32;
    let prec = (3 - digits).clamp(0, 6) as usize;
    write!(f, "{v:.prec$}")
}

impl<const P: usize, const N: usize> Expression<'_, '_, P, N> {
    fn write_unit(&self, f: &mut fmt::Formatter<'_>, unit: &Unit) -> fmt::Result {
        let bank = self.policy.bank();
        let start = unit.first_term as usize;
        let terms = bank
            .terms
            .get(start..start + unit.n_terms as usize)
            .unwrap_or(&[]);
        let mut constant = unit.init;
        let mut first = true;
        for t in terms {
            if t.src == CONST_SRC {
                constant += t.coef;
                continue;
            }
            let c = t.coef;
            if first {
                if c < 0.0 {
                    f.write_str("-")?;
                }
            } else {
                f.write_str(if c < 0.0 { " - " } else { " + " })?;
            }
            first = false;
            write_number(f, libm::fabsf(c))?;
            f.write_str("*")?;
            self.write_slot(f, t.src as usize)?;
        }
        constant += unit.bias;
        if first {
            write_number(f, constant)
        } else if constant != 0.0 {
            f.write_str(if constant < 0.0 { " - " } else { " + " })?;
            write_number(f, libm::fabsf(constant))
        } else {
            Ok(())
        }
    }

    fn write_slot(&self, f: &mut fmt::Formatter<'_>, slot: usize) -> fmt::Result {
        let bank = self.policy.bank();
        let n = bank.n_obs();
        if slot < n {
            return match self.names.get(slot) {
                Some(name) => f.write_str(name),
                None => write!(f, "s{slot}"),
            };
        }
        if self.by_reference {
            return write!(f, "n{}", slot - n);
        }
        self.write_node(f, slot)
    }

    /// Writes node `slot` as `op(unit, ...)`, its units inline.
    fn write_node(&self, f: &mut fmt::Formatter<'_>, slot: usize) -> fmt::Result {
        let bank = self.policy.bank();
        let n = bank.n_obs();
        let node = match bank.nodes.get(self.program.first_node as usize + slot - n) {
            Some(node) => node,
            None => return f.write_str("?"),
        };
        let name = match node.op {
            Op::Mul => "smul",
            Op::Div => "sdiv",
            Op::Log => "slog",
            Op::Exp => "sexp",
            op => op.name(),
        };
        f.write_str(name)?;
        f.write_str("(")?;
        for a in 0..node.op.arity() {
            if a > 0 {
                f.write_str(", ")?;
            }
            match bank.units.get(node.first_unit as usize + a) {
                Some(u) => self.write_unit(f, u)?,
                None => f.write_str("?")?,
            }
        }
        f.write_str(")")
    }
}

impl<const P: usize, const N: usize> Expression<'_, '_, P, N> {
    /// Printed terms of the formula with every node inlined (saturating).
    fn inline_size(&self) -> u64 {
        let bank = self.policy.bank();
        let n = bank.n_obs();
        let mut sizes = [0u64; crate::arch::MAX_OPS];
        let unit_size = |u: &crate::bank::Unit, sizes: &[u64]| -> u64 {
            let s = u.first_term as usize;
            let terms = bank.terms.get(s..s + u.n_terms as usize).unwrap_or(&[]);
            terms.iter().fold(1u64, |acc, t| {
                let k = t.src as usize;
                let add = if t.src == CONST_SRC || k < n {
                    1
                } else {
                    sizes.get(k - n).copied().unwrap_or(1)
                };
                acc.saturating_add(add)
            })
        };
        let first = self.program.first_node as usize;
        let nodes = bank
            .nodes
            .get(first..first + self.program.n_nodes as usize)
            .unwrap_or(&[]);
        for (i, node) in nodes.iter().enumerate() {
            let mut total = 1u64;
            for a in 0..node.op.arity() {
                if let Some(u) = bank.units.get(node.first_unit as usize + a) {
                    total = total.saturating_add(unit_size(u, &sizes[..i]));
                }
            }
            if let Some(s) = sizes.get_mut(i) {
                *s = total;
            }
        }
        match bank.units.get(self.program.output_unit as usize) {
            Some(u) => unit_size(u, &sizes[..nodes.len()]),
            None => 1,
        }
    }
}

impl<const P: usize, const N: usize> fmt::Display for Expression<'_, '_, P, N> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.by_reference || self.inline_size() > INLINE_LIMIT {
            let by_ref = Expression {
                policy: self.policy,
                program: self.program,
                names: self.names,
                squashed: self.squashed,
                by_reference: true,
            };
            let n = self.policy.bank().n_obs();
            for i in 0..self.program.n_nodes as usize {
                write!(f, "n{i} = ")?;
                by_ref.write_node(f, n + i)?;
                f.write_str("; ")?;
            }
            return by_ref.write_output(f);
        }
        self.write_output(f)
    }
}

impl<const P: usize, const N: usize> Expression<'_, '_, P, N> {
    /// Writes the output unit, squashed and boxed as the policy acts.
    fn write_output(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let out = match self
            .policy
            .bank()
            .units
            .get(self.program.output_unit as usize)
        {
            Some(u) => u,
            None => return f.write_str("?"),
        };
        if !self.squashed {
            return self.write_unit(f, out);
        }
        let map = self.program.map;
        if !map.is_unit() {
            f.write_str("box[")?;
            write_number(f, map.low)?;
            f.write_str(", ")?;
            write_number(f, map.high)?;
            f.write_str("](")?;
        }
        f.write_str("tanh(")?;
        self.write_unit(f, out)?;
        f.write_str(")")?;
        if !map.is_unit() {
            f.write_str(")")?;
        }
        Ok(())
    }
}
