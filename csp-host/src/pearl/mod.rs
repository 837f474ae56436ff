//! PEARL's parts: the context encoder, per-task replay buffers, the data-collection schedule and
//! the evaluation protocol (csp-reference.md sections 5 and 7).

pub mod buffer;
pub mod encoder;
pub mod protocol;
pub mod sampler;
