//! Helpers shared by the csp-core integration tests; the generic ones (`SplitMix`, `Net`,
//! `random_net`) are in `csp-test-kit`.

// Each test binary uses some of these helpers, not all.
#[allow(dead_code)]
pub mod adapter_check;
#[allow(dead_code)]
pub mod blob_check;
