//! Operation counts of compiled policies (paper Table 1), with the project's convention:
//! one FLOP for each addition, multiplication and division of the formula; transcendental calls
//! (sin, cos, exp, log, tanh, and the exp inside `ifelse`'s sigmoid) are counted apart; clips and
//! comparisons are free. The output squash `tanh` and the box map are counted apart too, since
//! the paper's CSP column (4 FLOPs for `c1*theta + c2*theta_dot + b`) leaves them out.
//!
//! The counts are those of the formula as it prints (`expression`, `csp show`): a linear unit
//! `w1*x1 + ... + wk*xk + c` costs k multiplications and k additions, its constant `c` included;
//! one whose printed constant is 0 costs k - 1 additions. Constant terms (branches that depend on
//! no input) are folded into `c`, as the formula shows them, so they cost nothing of their own.

use crate::bank::{CONST_SRC, PolicyRef, Program, Unit};
use crate::ops::Op;

/// Counts of one action dimension (or, summed, of a whole policy).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Cost {
    /// Additions and subtractions.
    pub adds: u32,
    /// Multiplications.
    pub muls: u32,
    /// Divisions.
    pub divs: u32,
    /// Calls of sin, cos, exp, log and tanh inside the formula.
    pub transcendental: u32,
    /// The output squash: one tanh per action dimension.
    pub squash: u32,
}

impl Cost {
    /// Additions + multiplications + divisions.
    pub fn flops(&self) -> u32 {
        self.adds + self.muls + self.divs
    }
}

impl core::ops::Add for Cost {
    type Output = Cost;
    fn add(self, o: Cost) -> Cost {
        Cost {
            adds: self.adds + o.adds,
            muls: self.muls + o.muls,
            divs: self.divs + o.divs,
            transcendental: self.transcendental + o.transcendental,
            squash: self.squash + o.squash,
        }
    }
}

impl<const P: usize, const N: usize> PolicyRef<'_, P, N> {
    fn unit_cost(&self, unit: &Unit) -> Cost {
        let bank = self.bank();
        let start = unit.first_term as usize;
        let terms = bank
            .terms
            .get(start..start + unit.n_terms as usize)
            .unwrap_or(&[]);
        let live = terms.iter().filter(|t| t.src != CONST_SRC).count() as u32;
        // The unit's printed constant, summed in the printer's order.
        let constant = terms
            .iter()
            .filter(|t| t.src == CONST_SRC)
            .fold(unit.init, |c, t| c + t.coef)
            + unit.bias;
        let adds = if live == 0 {
            0
        } else {
            live - 1 + u32::from(constant != 0.0)
        };
        Cost {
            adds,
            muls: live,
            ..Cost::default()
        }
    }

    fn program_cost(&self, program: &Program) -> Cost {
        let bank = self.bank();
        let mut c = Cost {
            squash: 1,
            ..Cost::default()
        };
        let first = program.first_node as usize;
        for node in bank
            .nodes
            .get(first..first + program.n_nodes as usize)
            .unwrap_or(&[])
        {
            for a in 0..node.op.arity() {
                if let Some(u) = bank.units.get(node.first_unit as usize + a) {
                    c = c + self.unit_cost(u);
                }
            }
            c = c + match node.op {
                Op::Mul => Cost {
                    muls: 1,
                    ..Cost::default()
                },
                Op::Div => Cost {
                    divs: 1,
                    ..Cost::default()
                },
                Op::IfElse => Cost {
                    adds: 3,
                    muls: 2,
                    divs: 1,
                    transcendental: 1,
                    squash: 0,
                },
                op => Cost {
                    transcendental: op.transcendental_calls(),
                    ..Cost::default()
                },
            };
        }
        if let Some(u) = bank.units.get(program.output_unit as usize) {
            c = c + self.unit_cost(u);
        }
        c
    }

    /// Counts of action dimension `dim`.
    pub fn cost(&self, dim: usize) -> Option<Cost> {
        self.program(dim).map(|p| self.program_cost(p))
    }

    /// Counts of the whole policy (all action dimensions).
    pub fn total_cost(&self) -> Cost {
        (0..self.bank().n_actions())
            .filter_map(|d| self.cost(d))
            .fold(Cost::default(), |a, b| a + b)
    }

    /// Selected paths of dimension `dim`: the live (non-constant) terms of its program.
    pub fn selected_paths(&self, dim: usize) -> Option<usize> {
        let bank = self.bank();
        let p = self.program(dim)?;
        let first = p.first_node as usize;
        let mut count = 0;
        let mut add = |u: &Unit| {
            let s = u.first_term as usize;
            count += bank
                .terms
                .get(s..s + u.n_terms as usize)
                .unwrap_or(&[])
                .iter()
                .filter(|t| t.src != CONST_SRC)
                .count();
        };
        for node in bank
            .nodes
            .get(first..first + p.n_nodes as usize)
            .unwrap_or(&[])
        {
            for a in 0..node.op.arity() {
                if let Some(u) = bank.units.get(node.first_unit as usize + a) {
                    add(u);
                }
            }
        }
        if let Some(u) = bank.units.get(p.output_unit as usize) {
            add(u);
        }
        Some(count)
    }
}
