//! Developer tools of the CSP workspace, outside the product crates and the test crate:
//! [`make_firmware_bank`] writes the firmware's committed banks and golden vectors, and the
//! golden vectors of any exported CartPole bank (`scripts/bank-to-device.sh` runs it);
//! [`make_adapter_golden`] the host's side of the firmware's adaptation test.
//!
//! The tools are library functions so that the end-to-end tests can build them as their own
//! binaries (cargo gives a test the paths of its own package's binaries only).
#![forbid(unsafe_code)]

pub mod make_adapter_golden;
pub mod make_firmware_bank;
