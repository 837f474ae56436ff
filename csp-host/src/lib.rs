//! Host side of CSP: environments, PEARL + SAC meta-training of contextual policies, export.
//!
//! The data's way reads straight through the modules: [`envs`] -> replay buffers and context
//! encoder -> policies -> training and evaluation.
// One unsafe block in the crate: the matrix-product call of the critics' kernel
// (nn/ensemble/rows.rs), whose bounds it checks first.
#![deny(unsafe_code)]

pub mod adapt;
pub mod adapter;
pub mod bank;
pub mod cli;
pub mod compare;
pub mod config;
pub mod envs;
pub mod eval;
pub mod export;
pub mod grid;
pub mod io;
pub mod lqr;
pub mod nn;
pub mod pearl;
pub mod plot;
pub mod policies;
pub mod sac;
pub mod table1;
pub mod train;
