//! How soon mimalloc (the binaries' global allocator) returns freed memory to the kernel,
//! shared by `opal-train`, `opal-build` and the training benchmark (`#[path]` module).

/// `mi_option_purge_delay` of mimalloc's `mi_option_e`.
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// When freed memory goes back to the kernel (mimalloc's default: after 10 ms).
#[allow(dead_code, reason = "each binary uses one")]
pub enum Purge {
    /// Never. Training allocates and frees the same large tensors every step; with glibc each
    /// went back to the kernel and every step paid for zeroing fresh pages again (a third of the
    /// small configuration's step time).
    Never,
    /// At once. A region read of a large PBF inflates and frees a block every few hundred
    /// microseconds; with the 10 ms delay tens of MiB of them were still held at times, and the
    /// peak of reading the 1000-copy file changed by as much from run to run.
    AtOnce,
}

/// Set [`Purge`] for the whole process; call it first thing in `main`.
pub fn purge(when: Purge) {
    let delay_ms = match when {
        Purge::Never => -1,
        Purge::AtOnce => 0,
    };
    // SAFETY: sets one process-wide option of the allocator; mimalloc reads options atomically.
    unsafe { libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, delay_ms) };
}
