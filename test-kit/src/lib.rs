//! Test scaffolding of the CSP workspace, kept out of the product crates: every crate uses it as
//! a dev-dependency only, except `csp-tools`, whose `make-firmware-bank` writes the fixtures.
//!
//! - [`SplitMix`]: the one deterministic generator of the tests' pseudo-random numbers;
//! - [`Net`], [`random_net`] and [`random_bank`]: masked networks in csp-core's flat layout and
//!   random ones, and banks of random policies;
//! - [`snapshot`]: every file of a folder with its bytes, to prove a command changed nothing;
//! - `firmware` (feature `firmware`): the firmware's CartPole banks and golden vectors, and the
//!   closed-loop episodes they record.
//!
//! The capacity of any bank the host exports is csp-core's [`csp_core::bank::HostBank`].
#![forbid(unsafe_code)]

mod files;
#[cfg(feature = "firmware")]
pub mod firmware;
mod net;
mod rng;

pub use files::snapshot;
pub use net::{Net, random_bank, random_net};
pub use rng::SplitMix;
