//! The trainer's allocator tuning, shared by `opal-train` and its benchmark (`#[path]` module).

/// `mi_option_purge_delay` of mimalloc's `mi_option_e`.
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// Tell mimalloc (the global allocator) never to return freed memory to the kernel. Training
/// allocates and frees the same large tensors every step; with glibc each went back to the kernel
/// and every step paid for zeroing fresh pages again (a third of the small configuration's step
/// time). Call it first thing in `main`.
pub fn keep_freed_memory() {
    // SAFETY: sets one process-wide option of the allocator; mimalloc reads options atomically.
    unsafe { libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1) };
}
