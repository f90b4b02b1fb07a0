//! The inference hot path: one evaluation of every network with its exact input Jacobian,
//! as the EKF calls it at each sub-step.
//!
//! - **No allocation, no interior mutability.** Work buffers are fixed-size arrays on the
//!   stack, sized by the padded width `CAP` (32, 64, 128 or [`MAX_WIDTH`]), so `Network`
//!   needs no `RefCell` and is `Send + Sync`.
//! - **One contiguous, padded, block-major copy of the weights** ([`Fast`], rebuilt whenever
//!   the parameters change): hidden widths padded with zero weights to `CAP`, inputs to 8,
//!   each layer stored as `[column block][k][stream][B]` so that the inner loop walks one
//!   slice with no index arithmetic and no bounds checks, and the `streams x B` accumulators
//!   of a column block stay in registers. The four per-DOF networks are fused: they run in
//!   lockstep through each layer (four independent add chains per step), and the backward
//!   pass runs one stream per output (the per-DOF networks, or the four seeds of the joint
//!   network, which then share each weight load).
//! - **Cache-line aligned weights** (an [`Arena`] of 64-byte lines, every section on a line
//!   boundary). In a `Vec<f64>` (8- or 16-byte aligned) three of four
//!   AVX-512 loads straddle two lines; aligning them made the per-DOF predict + Jacobian
//!   about 30 % faster (2.0 -> 1.4 us, fastest batches of `eval_loop`, same run). The
//!   instruction count does not change, so callgrind does not show it.
//! - **Reverse mode, one seed per output.** For a per-DOF network (one output) a single
//!   backward pass gives the whole input gradient, for about the cost of the forward pass;
//!   forward mode would propagate 8 tangents through the 32 x 32 layer (8x the work). The
//!   activation derivatives are computed with the values in the forward pass.
//! - **Bit-compatible sums.** Each output is summed in increasing input order from its bias,
//!   as in the straightforward passes ([`crate::network::Mlp::forward`], `backward`), and the
//!   padding adds exact zeros, so for the activations without `exp` the fast path equals
//!   [`eval_reference`] to the last bit (test).
//! - **Branch-free activations.** SELU and ELU evaluate [`exp_nonpositive`] (a
//!   polynomial exp, within 2 ulp of `f64::exp`, vectorisable) on `min(x, 0)` for a whole
//!   layer and select, instead of a data-dependent branch and a libm call per negative unit.
//! - **SIMD level chosen at run time** on x86-64: the same code compiled with AVX-512F
//!   (`B` = 16), AVX2 (`B` = 8) or the SSE2 baseline (`B` = 4). The AVX levels fuse the
//!   multiply-adds (and the exp polynomial's), the baseline does not, so the last bits
//!   differ between the baseline and the AVX levels (both within 1e-12 relative of the
//!   reference, test); the summation order is the same at every level.
//! - **Two precisions** ([`Precision`]): the same kernels are generic over the scalar
//!   ([`Real`]: `f64`, or `f32` with twice the lanes per register and half the weight
//!   bytes). An f32 layout rounds the f64 parameters once when it is built; inputs are
//!   rounded on the way in and the results widened on the way out, so callers see f64
//!   either way. The per-DOF default model's f32 weights (about 42 KB, both copies) nearly
//!   fit a 32 KB L1 where the f64 ones (84 KB) stream from L2: predict + Jacobian 1.47 us
//!   against 3.01 us (criterion medians, AMD EPYC, AVX2; docs/neural.md "Speed").
//! - Networks the fast path does not cover (more than [`MAX_FAST_HIDDEN`] hidden layers,
//!   more than 8 inputs, i.e. rotor-command models with more than four thrusters) take
//!   [`eval_reference`], which allocates.

mod kernels;
mod layout;
mod real;
#[cfg(test)]
mod tests;

use kernels::{eval_fast, eval_fast_batch};
pub(crate) use real::Real;

use std::fmt::Debug;
use std::ops::{Add, Mul, MulAssign, Range, Sub};

use crate::activation::{Activation, LEAKY_SLOPE, SELU_ALPHA, SELU_SCALE};
use crate::network::{Architecture, MAX_INPUTS, MAX_WIDTH, Mlp, OUTPUTS, Precision, Scratch};

/// Largest hidden-layer count of the fast path.
pub(crate) const MAX_FAST_HIDDEN: usize = 4;
/// Inputs of the fast path (padded to this).
pub(crate) const NI: usize = 8;

/// Gradient rows of the networks' outputs with respect to their (normalised) inputs.
pub(crate) type Rows = [[f64; MAX_INPUTS]; OUTPUTS];

/// Instruction-set level of the fast path and its register block.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Level {
    Sse2,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

impl Level {
    fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if !std::arch::is_x86_feature_detected!("fma") {
                return Self::Sse2;
            }
            if std::arch::is_x86_feature_detected!("avx512f") {
                return Self::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                return Self::Avx2;
            }
        }
        Self::Sse2
    }

    /// Column block of the hidden layers in `T`s: two vector registers per stream.
    fn block<T>(self) -> usize {
        let bytes = match self {
            Self::Sse2 => 32,
            #[cfg(target_arch = "x86_64")]
            Self::Avx2 => 64,
            #[cfg(target_arch = "x86_64")]
            Self::Avx512 => 128,
        };
        bytes / std::mem::size_of::<T>()
    }
}

/// The networks' weights laid out for [`eval_fast`] in scalar `T`; see the module
/// documentation.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Layout<T: Real> {
    level: Level,
    arch: Architecture,
    act: Activation,
    cap: usize,
    depth: usize,
    /// Every weight block below, each section starting on a cache line.
    arena: Arena<T>,
    /// Per hidden layer: `[cb][k][net][B]` (k < 8 for layer 0, else `cap`).
    fwd: Vec<Range<usize>>,
    /// Per hidden layer: `[cb][net][B]`.
    bias: Vec<Range<usize>>,
    /// Output layer: `[k][net][outs]`, k < `cap`.
    out_w: Range<usize>,
    /// `[net][outs]`.
    out_b: Range<usize>,
    /// Backward seeds: `[q][cap]`, row `q % outs` of the output layer of network `q / outs`.
    seed: Range<usize>,
    /// Hidden layer `l` (1..depth) at index `l - 1`: `[cb][o][ws][B]`, `o < cap` its
    /// outputs, the columns its inputs; `ws` over the weight streams (4 per-DOF, 1 joint).
    bwd: Vec<Range<usize>>,
    /// Layer 0: `[o][ws][8]`.
    bwd0: Range<usize>,
}

/// Weight storage aligned to cache lines. A `Vec<T>` is only 4-, 8- or 16-byte aligned, so
/// most 64-byte AVX-512 loads of a block would straddle two lines (a split load costs
/// about twice a plain one); with every section on a line boundary none does.
#[derive(Debug, Clone, PartialEq)]
struct Arena<T: Real> {
    lines: Vec<T::Line>,
}

impl<T: Real> Default for Arena<T> {
    fn default() -> Self {
        Self { lines: Vec::new() }
    }
}

impl<T: Real> Arena<T> {
    /// Appends `v` on a fresh line (the tail padded with zeros) and returns its range.
    fn push(&mut self, v: &[T]) -> Range<usize> {
        let start = self.lines.len() * T::PER_LINE;
        self.lines.extend(v.chunks(T::PER_LINE).map(T::line));
        start..start + v.len()
    }

    fn get(&self, r: &Range<usize>) -> &[T] {
        &self.as_slice()[r.clone()]
    }

    fn as_slice(&self) -> &[T] {
        // SAFETY: `T` is `f64` or `f32` (`Real` is sealed) and `T::Line` is `Line64` or
        // `Line32`: `repr(C)` around `[T; PER_LINE]` with size 64 and alignment 64, so it
        // has no padding and `lines.len()` lines are exactly `PER_LINE * lines.len()`
        // initialised, properly aligned `T`s, borrowed for the lifetime of `&self`.
        #[allow(unsafe_code)]
        unsafe {
            std::slice::from_raw_parts(
                self.lines.as_ptr().cast::<T>(),
                self.lines.len() * T::PER_LINE,
            )
        }
    }
}

/// The fast layout of a network at its [`Precision`].
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Fast {
    F64(Layout<f64>),
    F32(Layout<f32>),
}

impl Fast {
    /// The layout of `nets` in `precision`, or `None` when the fast path does not cover
    /// them.
    pub(crate) fn build(
        nets: &[Mlp],
        arch: Architecture,
        act: Activation,
        precision: Precision,
    ) -> Option<Self> {
        let level = Level::detect();
        match precision {
            Precision::F64 => Layout::build_at(nets, arch, act, level).map(Self::F64),
            Precision::F32 => Layout::build_at(nets, arch, act, level).map(Self::F32),
        }
    }

    /// Normalised outputs into `raw` and, with `rows`, their gradients with respect to the
    /// normalised input `x` (`x.len()` the network's inputs).
    pub(crate) fn eval(&self, x: &[f64], raw: &mut [f64; OUTPUTS], rows: Option<&mut Rows>) {
        match self {
            Self::F64(l) => l.eval(x, raw, rows),
            Self::F32(l) => l.eval(x, raw, rows),
        }
    }

    /// [`Fast::eval`] with the Jacobian for several inputs at once; see
    /// [`Layout::eval_batch`].
    pub(crate) fn eval_batch(
        &self,
        x: &[[f64; NI]],
        raw: &mut [[f64; OUTPUTS]],
        rows: &mut [Rows],
    ) {
        match self {
            Self::F64(l) => l.eval_batch(x, raw, rows),
            Self::F32(l) => l.eval_batch(x, raw, rows),
        }
    }
}

/// The networks' normalised outputs (and, with `rows`, their gradients with respect to the
/// normalised input): [`Fast::eval`] when the layout exists, else [`eval_reference`].
pub(crate) fn run(
    fast: Option<&Fast>,
    nets: &[Mlp],
    act: Activation,
    outs: usize,
    x: &[f64],
    raw: &mut [f64; OUTPUTS],
    rows: Option<&mut Rows>,
) {
    match fast {
        Some(f) => f.eval(x, raw, rows),
        None => eval_reference(nets, act, outs, x, raw, rows),
    }
}

/// The straightforward implementation (the training passes: forward, then one backward pass
/// per output with `libm`'s exp), allocating its buffers per call.
pub(crate) fn eval_reference(
    nets: &[Mlp],
    act: Activation,
    outs: usize,
    x: &[f64],
    raw: &mut [f64; OUTPUTS],
    mut rows: Option<&mut Rows>,
) {
    let n_in = x.len();
    let mut s = Scratch::for_sizes(&nets[0].sizes);
    for (k, net) in nets.iter().enumerate() {
        net.forward(act, x, &mut s);
        raw[k * outs..(k + 1) * outs].copy_from_slice(net.output(&s));
        if let Some(rows) = rows.as_deref_mut() {
            for o in 0..outs {
                s.delta_a[..outs].iter_mut().for_each(|d| *d = 0.0);
                s.delta_a[o] = 1.0;
                net.backward(x, &mut s, None, Some(&mut rows[k * outs + o][..n_in]));
            }
        }
    }
}
