//! Helpers shared by the csp-core integration tests; the generic ones (`SplitMix`, `Net`,
//! `random_net`) are in `csp-test-kit`.

pub mod blob_check;
