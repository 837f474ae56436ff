//! PEARL's parts: the context encoder, per-task replay buffers, the data-collection schedule and
//! the evaluation protocol (docs/design.md sections 5.1, 10 and 11).

pub mod buffer;
pub mod encoder;
pub mod protocol;
pub mod sampler;
