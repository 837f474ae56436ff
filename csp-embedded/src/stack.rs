//! Peak stack use by stack painting: cortex-m-rt's `paint-stack` feature fills the whole stack
//! region (`_stack_end` up to `_stack_start`) with `0xCCCC_CCCC` before `main`; the deepest word
//! no longer holding the paint marks the peak.

/// The paint value of cortex-m-rt's `paint-stack`.
pub const PAINT: u32 = 0xCCCC_CCCC;

unsafe extern "C" {
    static _stack_start: u32;
    static _stack_end: u32;
}

/// Bytes of stack used so far at most: from the top of the stack down to the deepest word that
/// lost its paint.
pub fn peak_bytes() -> usize {
    let top = &raw const _stack_start as usize;
    let mut p = &raw const _stack_end as usize;
    while p < top {
        // SAFETY: `p` is a word-aligned address inside the stack region the linker reserved.
        let v = unsafe { core::ptr::read_volatile(p as *const u32) };
        if v != PAINT {
            break;
        }
        p += 4;
    }
    top - p
}

/// Bytes of the stack region (from `_stack_end` to `_stack_start`).
pub fn region_bytes() -> usize {
    &raw const _stack_start as usize - &raw const _stack_end as usize
}
