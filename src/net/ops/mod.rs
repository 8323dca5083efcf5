//! The network's heaviest CPU operations as Burn backend operations of our own, each with its
//! own backward pass: the encoder's 3 × 3 convolution ([`conv`]), its BatchNorm + LeakyReLU
//! ([`batch_norm`]), its 2 × 2 max-pooling ([`pool`]), and the LiDAR branch's per-point linear
//! layers ([`linear`]) and max-pooling of points per voxel ([`voxel_max`]). They run on the
//! `flex` backend (with or without autodiff); on any other backend, and everywhere under
//! [`OPS_VAR`]`=generic` or [`with_generic_ops`], the wrappers fall back to Burn's own operations,
//! applied in pieces so that no reduction is longer than a GPU backend sums right ([`chunked`]).
//!
//! Burn composes these layers from generic tensor operations (padding by concatenation, patch
//! gathering, per-channel statistics by transposed copies, masks for the activation, windows
//! with indices), each a pass over a 480 x 360 activation with its own buffer; here each layer is
//! one or two passes over the data. See `scripts/bench-train`.

pub mod batch_norm;
pub mod chunked;
pub mod conv;
pub mod linear;
pub mod pool;
pub mod voxel_max;

use burn::backend::flex::FlexTensor;
use burn::backend::DispatchDevice;
use burn::prelude::*;
use std::borrow::Cow;
use std::mem::MaybeUninit;

/// The environment variable that selects the operations: `generic` makes every wrapper of this
/// module take Burn's own layers on every backend, `flex` included: the path a GPU runs,
/// tested on the CPU.
pub const OPS_VAR: &str = "OPAL_OPS";

/// What [`OPS_VAR`] asks for: true for `generic`, false for `flex` or nothing; another value is
/// an error (the binaries check it first).
pub fn ops_from_env() -> crate::error::Result<bool> {
    match std::env::var(OPS_VAR).as_deref() {
        Err(_) | Ok("" | "flex") => Ok(false),
        Ok("generic") => Ok(true),
        Ok(other) => Err(crate::error::Error::Usage(format!("{OPS_VAR}={other}: expected generic or flex"))),
    }
}

thread_local! {
    /// Set while [`with_generic_ops`] runs on this thread.
    static GENERIC_HERE: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Whether the wrappers take Burn's own layers everywhere: [`OPS_VAR`] (read once per process)
/// or, on this thread, [`with_generic_ops`].
pub fn generic_ops() -> bool {
    static GENERIC: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    GENERIC_HERE.get() || *GENERIC.get_or_init(|| ops_from_env().unwrap_or(false))
}

/// `f` with Burn's own layers in every wrapper called on this thread (the forward passes it
/// runs: a backward pass follows the operations its forward pass took), whatever the backend.
pub fn with_generic_ops<R>(f: impl FnOnce() -> R) -> R {
    struct Restore(bool);
    impl Drop for Restore {
        fn drop(&mut self) {
            GENERIC_HERE.set(self.0);
        }
    }
    let _restore = Restore(GENERIC_HERE.replace(true));
    f()
}

/// The rows of `table` for `ids` `[N, 1]`: `[N, 1, dim]` as Burn's embedding gives them on
/// `flex`, from one-hot products in pieces elsewhere ([`chunked::embedding`]).
pub fn embedding(table: &burn::nn::Embedding, ids: Tensor<2, Int>) -> Tensor<3> {
    if is_flex(&ids.device()) {
        return table.forward(ids);
    }
    let n = ids.dims()[0];
    chunked::embedding(table, ids).reshape([n, 1, table.weight.dims()[1]])
}

/// `rows` written into `dest` at the rows `idx` (distinct): Burn's `select_assign` in one call
/// on `flex`, in pieces elsewhere ([`chunked::assign_rows`]).
pub fn assign_rows(dest: Tensor<2>, idx: &[i64], rows: Tensor<2>) -> Tensor<2> {
    let limit = if is_flex(&dest.device()) { usize::MAX } else { chunked::MAX_REDUCED };
    chunked::assign_rows(dest, idx, rows, limit)
}

/// Whether `device` (or the device an autodiff device wraps) is the `flex` CPU backend and the
/// operations of this module are to run on it (not [`generic_ops`]).
fn is_flex(device: &Device) -> bool {
    !generic_ops() && matches!(device.clone().inner().as_dispatch(), DispatchDevice::Flex(_))
}

/// A float32 tensor's values in order (borrowed when it is contiguous).
fn values(t: &FlexTensor) -> Cow<'_, [f32]> {
    match t.as_slice::<f32>() {
        Some(s) => s.into(),
        None => t.to_contiguous().as_slice::<f32>().expect("a float32 tensor").to_vec().into(),
    }
}

/// `(Σ f(a[i], b[i]).0, Σ f(a[i], b[i]).1)` in float64 over two slices of one length, in
/// [`LANES`] interleaved partial sums (added in a fixed order at the end): independent
/// accumulators that the compiler can vectorise, where one running sum would wait on every add.
#[inline(always)]
fn sum_pairs(a: &[f32], b: &[f32], f: impl Fn(f32, f32) -> (f64, f64)) -> (f64, f64) {
    let (mut u, mut v) = ([0f64; LANES], [0f64; LANES]);
    let (ca, cb) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (a, b) in ca.zip(cb) {
        for l in 0..LANES {
            let (x, y) = f(a[l], b[l]);
            u[l] += x;
            v[l] += y;
        }
    }
    for (l, (&a, &b)) in ra.iter().zip(rb).enumerate() {
        let (x, y) = f(a, b);
        u[l] += x;
        v[l] += y;
    }
    (u.iter().sum(), v.iter().sum())
}

/// Accumulators of [`sum_pairs`].
const LANES: usize = 8;

/// The element-wise sum of partial sums of one length, added in their order, so that the
/// rounding does not depend on how many threads computed them.
fn add_in_order<T: Copy + std::ops::AddAssign>(parts: impl IntoIterator<Item = Vec<T>>) -> Vec<T> {
    let mut parts = parts.into_iter();
    let mut total = parts.next().expect("at least one partial sum");
    for p in parts {
        total.iter_mut().zip(p).for_each(|(t, v)| *t += v);
    }
    total
}

/// A vector of `len` floats written by `fill`, with no pass that zeroes it first (at 480 x 360
/// a zeroing pass costs about as much as the layer's own arithmetic).
///
/// # Safety
/// `fill` must write every element of the buffer it is given.
unsafe fn written(len: usize, fill: impl FnOnce(&mut [MaybeUninit<f32>])) -> Vec<f32> {
    let mut v = Vec::with_capacity(len);
    fill(&mut v.spare_capacity_mut()[..len]);
    // SAFETY: the caller's `fill` initialised all `len` elements.
    unsafe { v.set_len(len) };
    v
}

/// A float32 matrix in memory: its first element and its column and row strides (in floats).
#[derive(Clone, Copy)]
struct Strided<P>(P, usize, usize);

/// `dst = a · b`, or `dst + a · b` when `accumulate`, for `dst` `m × n`, `a` `m × k`, `b`
/// `k × n`, with `gemm` (its parallelism `par`).
///
/// `gemm` computes `dst = alpha · dst + beta · a · b` when its `read_dst` (our `accumulate`) is
/// set and `dst = beta · a · b` otherwise; it never reads `dst` then, so `dst` may be
/// uninitialised memory when not accumulating (and must be initialised when accumulating). It
/// writes each element of `dst` in `(m, n)` exactly once per call and nothing outside it.
///
/// # Safety
/// Every element `(i, j) < (m, n)` of `dst`, `(i, l) < (m, k)` of `a` and `(l, j) < (k, n)` of
/// `b` reached through the strides lies in its allocation, `dst`'s elements are initialised when
/// `accumulate`, and nothing else accesses `dst`'s elements meanwhile.
unsafe fn matmul(
    dst: Strided<*mut f32>,
    accumulate: bool,
    a: Strided<*const f32>,
    b: Strided<*const f32>,
    [m, n, k]: [usize; 3],
    par: gemm::Parallelism,
) {
    let s = |v: usize| v as isize;
    // SAFETY: as the caller guarantees.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.0,
            s(dst.1),
            s(dst.2),
            accumulate,
            a.0,
            s(a.1),
            s(a.2),
            b.0,
            s(b.1),
            s(b.2),
            1.0,
            1.0,
            false,
            false,
            false,
            par,
        )
    }
}

/// A float32 tensor of `shape` from its values.
fn tensor<const D: usize>(v: Vec<f32>, shape: [usize; D]) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(v, shape))
}
