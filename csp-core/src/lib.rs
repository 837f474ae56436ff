//! `csp-core`: the `no_std` engine of contextual symbolic policies (CSP).
//!
//! It holds everything a microcontroller needs to run a policy the host trained, and nothing that
//! needs an allocator:
//! - [`ops`]: the regularised ("safe") operators and their penalty terms;
//! - [`arch`]: symbolic-network layouts (the authors' arch 0 and arch 1 and the ablations) and the
//!   flat weight and bias layout the parameter generator fills;
//! - [`dense`]: masked evaluation of the full network with fixed-size buffers;
//! - [`compile`]: live-path analysis and compilation into a compact program;
//! - [`bank`]: a bank of compiled policies, one per context, with context switching;
//! - [`batch`]: one policy, or a fleet in mixed contexts, over many observations at once, exact
//!   (bit-identical to `act`) or fast ([`fastmath`]'s vectorisable kernels);
//! - [`softfloat`]: `f32` arithmetic and `tanh` with the FPU's and `libm`'s bits, faster than the
//!   compiler's soft float on the Arm cores without an FPU (Cortex-M0, M3);
//! - [`expr`] and [`cost`]: readable formulas and operation counts;
//! - [`blob`]: the postcard blob format that carries a bank to the device;
//! - [`adapter`] and [`adapt`]: the adapter blob (encoder, generator, selector) and adaptation on
//!   the device, from its own transitions to its own compiled policy;
//! - `plants` (feature `plants`): plant dynamics shared by host training and the device.
//!
//! ```
//! use csp_core::arch::{Arch, ArchKind};
//! use csp_core::bank::{ActionMap, Context, PolicyBank};
//! use csp_core::dense::NetworkParams;
//!
//! // The CartPole form tanh(c1*theta + c2*theta_dot + b) inside the full arch-0 network.
//! let arch = Arch::new(ArchKind::Arranged0, 4).unwrap();
//! let (mut w, mut m, mut b) = (vec![0.0f32; 535], vec![false; 535], vec![0.0f32; 39]);
//! let out = arch.weight_offset(6);
//! (w[out + 2], m[out + 2]) = (2.5, true);
//! (w[out + 3], m[out + 3]) = (0.5, true);
//! b[38] = 0.01;
//! let mut bank = PolicyBank::<4, 64>::new(arch, 1).unwrap();
//! let ctx = Context { id: 7, values: heapless::Vec::new() };
//! let net = NetworkParams { weights: &w, mask: &m, biases: &b };
//! bank.push_compiled(&arch, ctx, &[net], &[ActionMap::UNIT]).unwrap();
//!
//! let policy = bank.select(7).unwrap();
//! let names = ["x", "x_dot", "theta", "theta_dot"];
//! let formula = format!("{}", policy.expression(0, &names).unwrap());
//! assert_eq!(formula, "tanh(2.500*theta + 0.5000*theta_dot + 0.01000)");
//! let mut action = [0.0f32];
//! policy.act(&[0.0, 0.0, 0.1, 0.2], &mut action).unwrap();
//! assert_eq!(action[0], libm::tanhf((0.0 + 2.5 * 0.1f32 + 0.5 * 0.2f32) + 0.01));
//! ```
#![cfg_attr(not(any(test, feature = "std")), no_std)]
// Unsafe only in the batch API (feature `std`, x86-64): its AVX2 entries after runtime detection,
// and the AVX2 number lookup's vector loads and stores.
#![deny(unsafe_code)]

pub mod adapt;
pub mod adapter;
pub mod arch;
pub mod bank;
pub mod batch;
pub mod blob;
pub mod codegen;
pub mod compile;
pub mod cost;
pub mod dense;
pub mod error;
pub mod expr;
pub mod fastmath;
pub mod ops;
#[cfg(feature = "plants")]
pub mod plants;
pub mod softfloat;

pub use arch::{Arch, ArchKind};
pub use bank::{ActionMap, Context, PolicyBank, PolicyRef};
pub use blob::{BlobError, ServingBank};
pub use compile::CompileError;
pub use error::{CapacityError, EvalError};
