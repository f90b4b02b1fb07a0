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
/// `e^x` for `x <= 0` (and NaN, which propagates), without a libm call, so that a layer's
/// worth vectorises. Cody-Waite reduction `x = k ln 2 + r`, `|r| <= ln 2 / 2`, a degree-13
/// Taylor polynomial (truncation below 1e-17 relative) and `2^k` built in the exponent bits.
/// Within 2 ulp of `f64::exp` (test); inputs below -708 give `e^-708` (3e-308), i.e. an
/// absolute error below 1e-307 where `f64::exp` would be subnormal or zero.
#[inline(always)]
pub(crate) fn exp_nonpositive<const FMA: bool>(x: f64) -> f64 {
    // 1.5 * 2^52: adding it rounds to an integer kept in the low mantissa bits.
    const SHIFT: f64 = 6_755_399_441_055_744.0;
    const LOG2E: f64 = std::f64::consts::LOG2_E;
    // fdlibm's split of ln 2 (ln2_hi, ln2_lo): the high part has 21 trailing zero bits, so
    // k * LN2_HI is exact.
    const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
    const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);
    let x = if x < -708.0 { -708.0 } else { x };
    let t = x * LOG2E + SHIFT;
    let k = t - SHIFT;
    let r = if FMA {
        (-k).mul_add(LN2_LO, (-k).mul_add(LN2_HI, x))
    } else {
        (x - k * LN2_HI) - k * LN2_LO
    };
    const C: [f64; 14] = [
        1.0,
        1.0,
        1.0 / 2.0,
        1.0 / 6.0,
        1.0 / 24.0,
        1.0 / 120.0,
        1.0 / 720.0,
        1.0 / 5_040.0,
        1.0 / 40_320.0,
        1.0 / 362_880.0,
        1.0 / 3_628_800.0,
        1.0 / 39_916_800.0,
        1.0 / 479_001_600.0,
        1.0 / 6_227_020_800.0,
    ];
    let mut p = C[13];
    for c in C[..13].iter().rev() {
        p = if FMA { p.mul_add(r, *c) } else { p * r + c };
    }
    // 2^k: k + 1023 (1..=1023 here) into the exponent field; the low 12 bits of t's
    // representation are k's two's complement.
    let scale = f64::from_bits(t.to_bits().wrapping_add(1023) << 52);
    p * scale
}

/// [`exp_nonpositive`] in single precision: the same reduction with f32 constants (Cephes'
/// split of ln 2, whose high part has 15 trailing zero bits), a degree-7 Taylor polynomial
/// (truncation below 8e-9 relative, a tenth of an f32 ulp) and `2^k` in the 8 exponent bits.
/// Within 1 ulp of `e^x` (test: 0.81 ulp worst); inputs below -87 give `e^-87`
/// (1.6e-38, the smallest normal being 1.2e-38).
#[inline(always)]
pub(crate) fn exp_nonpositive_f32<const FMA: bool>(x: f32) -> f32 {
    // 1.5 * 2^23.
    const SHIFT: f32 = 12_582_912.0;
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let x = if x < -87.0 { -87.0 } else { x };
    let t = x * LOG2E + SHIFT;
    let k = t - SHIFT;
    let r = if FMA {
        (-k).mul_add(LN2_LO, (-k).mul_add(LN2_HI, x))
    } else {
        (x - k * LN2_HI) - k * LN2_LO
    };
    const C: [f32; 8] = [
        1.0,
        1.0,
        1.0 / 2.0,
        1.0 / 6.0,
        1.0 / 24.0,
        1.0 / 120.0,
        1.0 / 720.0,
        1.0 / 5_040.0,
    ];
    let mut p = C[7];
    for c in C[..7].iter().rev() {
        p = if FMA { p.mul_add(r, *c) } else { p * r + c };
    }
    // k + 127 (1..=127 here) into the exponent field, as above.
    let scale = f32::from_bits(t.to_bits().wrapping_add(127) << 23);
    p * scale
}

mod sealed {
    pub trait Sealed {}
    impl Sealed for f32 {}
    impl Sealed for f64 {}
}

/// The scalar of a fast layout: `f64`, or `f32` for [`Precision::F32`]. Sealed: the arena's
/// cast from cache lines to scalars relies on the two impls below.
pub(crate) trait Real:
    sealed::Sealed
    + Copy
    + Default
    + Debug
    + PartialEq
    + PartialOrd
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + MulAssign
    + Send
    + Sync
    + 'static
{
    const ZERO: Self;
    /// One 64-byte cache line of these: `repr(C, align(64))` around `[Self; PER_LINE]`.
    type Line: Copy + Debug + PartialEq + Send + Sync;
    const PER_LINE: usize;
    fn line(v: &[Self]) -> Self::Line;
    fn of(v: f64) -> Self;
    fn wide(self) -> f64;
    /// `self * a + b` in one rounding.
    fn fused(self, a: Self, b: Self) -> Self;
    fn exp_nonpositive<const FMA: bool>(self) -> Self;
    /// [`eval_fast`] at `fast`'s level.
    fn eval_at<const NETS: usize, const OUTS: usize, const WS: usize, const CAP: usize>(
        fast: &Layout<Self>,
        x: &[Self; NI],
        raw: &mut [Self; OUTPUTS],
        rows: Option<&mut [[Self; NI]; OUTPUTS]>,
    );
    /// [`eval_fast_batch`] at `fast`'s level.
    fn batch_at<
        const NETS: usize,
        const OUTS: usize,
        const WS: usize,
        const CAP: usize,
        const V: usize,
    >(
        fast: &Layout<Self>,
        x: &[[Self; NI]; V],
        raw: &mut [[Self; OUTPUTS]; V],
        rows: &mut [[[Self; NI]; OUTPUTS]; V],
    );
}

/// A cache line of `f64`.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C, align(64))]
pub(crate) struct Line64([f64; 8]);

/// A cache line of `f32`.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C, align(64))]
pub(crate) struct Line32([f32; 16]);

/// [`Real`] for one scalar: its line, exp, and the kernels compiled per x86-64 level with
/// the column block of that level (two vector registers per stream: 16, 32 or 64 bytes).
macro_rules! real {
    ($t:ty, $line:ident, $exp:ident, $sse2:literal,
     $avx2:ident, $avx2_batch:ident, $avx2_block:literal,
     $avx512:ident, $avx512_batch:ident, $avx512_block:literal) => {
        batch_level!($avx2_batch, "avx2,fma", $t, $avx2_block);
        batch_level!($avx512_batch, "avx512f,fma", $t, $avx512_block);
        level!($avx2, "avx2,fma", $t, $avx2_block);
        level!($avx512, "avx512f,fma", $t, $avx512_block);

        impl Real for $t {
            const ZERO: Self = 0.0;
            type Line = $line;
            const PER_LINE: usize = 64 / std::mem::size_of::<$t>();
            fn line(v: &[Self]) -> $line {
                let mut line = [0.0; 64 / std::mem::size_of::<$t>()];
                line[..v.len()].copy_from_slice(v);
                $line(line)
            }
            #[inline(always)]
            fn of(v: f64) -> Self {
                v as $t
            }
            #[inline(always)]
            fn wide(self) -> f64 {
                self.into()
            }
            #[inline(always)]
            fn fused(self, a: Self, b: Self) -> Self {
                self.mul_add(a, b)
            }
            #[inline(always)]
            fn exp_nonpositive<const FMA: bool>(self) -> Self {
                $exp::<FMA>(self)
            }
            fn eval_at<const NETS: usize, const OUTS: usize, const WS: usize, const CAP: usize>(
                fast: &Layout<Self>,
                x: &[Self; NI],
                raw: &mut [Self; OUTPUTS],
                rows: Option<&mut [[Self; NI]; OUTPUTS]>,
            ) {
                match fast.level {
                    Level::Sse2 => {
                        eval_fast::<$t, NETS, OUTS, WS, CAP, $sse2, false>(fast, x, raw, rows)
                    }
                    #[cfg(target_arch = "x86_64")]
                    // SAFETY: `Level::Avx2` is only ever set by `Level::detect` after
                    // `is_x86_feature_detected!` found AVX2 and FMA, the sole requirement
                    // of calling this `#[target_feature]` function, which is safe code.
                    #[allow(unsafe_code)]
                    Level::Avx2 => unsafe { $avx2::<NETS, OUTS, WS, CAP>(fast, x, raw, rows) },
                    #[cfg(target_arch = "x86_64")]
                    // SAFETY: as above, `Level::Avx512` only after detecting AVX-512F and FMA.
                    #[allow(unsafe_code)]
                    Level::Avx512 => unsafe { $avx512::<NETS, OUTS, WS, CAP>(fast, x, raw, rows) },
                }
            }
            fn batch_at<
                const NETS: usize,
                const OUTS: usize,
                const WS: usize,
                const CAP: usize,
                const V: usize,
            >(
                fast: &Layout<Self>,
                x: &[[Self; NI]; V],
                raw: &mut [[Self; OUTPUTS]; V],
                rows: &mut [[[Self; NI]; OUTPUTS]; V],
            ) {
                match fast.level {
                    Level::Sse2 => eval_fast_batch::<$t, NETS, OUTS, WS, CAP, $sse2, false, V>(
                        fast, x, raw, rows,
                    ),
                    #[cfg(target_arch = "x86_64")]
                    // SAFETY: as in `eval_at`.
                    #[allow(unsafe_code)]
                    Level::Avx2 => unsafe {
                        $avx2_batch::<NETS, OUTS, WS, CAP, V>(fast, x, raw, rows)
                    },
                    #[cfg(target_arch = "x86_64")]
                    // SAFETY: as in `eval_at`.
                    #[allow(unsafe_code)]
                    Level::Avx512 => unsafe {
                        $avx512_batch::<NETS, OUTS, WS, CAP, V>(fast, x, raw, rows)
                    },
                }
            }
        }
    };
}

/// [`eval_fast_batch`] compiled for one x86-64 level and scalar, with its column block.
macro_rules! batch_level {
    ($name:ident, $feature:literal, $t:ty, $block:literal) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $feature)]
        fn $name<
            const NETS: usize,
            const OUTS: usize,
            const WS: usize,
            const CAP: usize,
            const V: usize,
        >(
            fast: &Layout<$t>,
            x: &[[$t; NI]; V],
            raw: &mut [[$t; OUTPUTS]; V],
            rows: &mut [[[$t; NI]; OUTPUTS]; V],
        ) {
            eval_fast_batch::<$t, NETS, OUTS, WS, CAP, $block, true, V>(fast, x, raw, rows);
        }
    };
}

/// [`eval_fast`] compiled for one x86-64 level and scalar, with its column block.
macro_rules! level {
    ($name:ident, $feature:literal, $t:ty, $block:literal) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $feature)]
        fn $name<const NETS: usize, const OUTS: usize, const WS: usize, const CAP: usize>(
            fast: &Layout<$t>,
            x: &[$t; NI],
            raw: &mut [$t; OUTPUTS],
            rows: Option<&mut [[$t; NI]; OUTPUTS]>,
        ) {
            eval_fast::<$t, NETS, OUTS, WS, CAP, $block, true>(fast, x, raw, rows);
        }
    };
}

real!(
    f64,
    Line64,
    exp_nonpositive,
    4,
    eval_avx2,
    batch_avx2,
    8,
    eval_avx512,
    batch_avx512,
    16
);
real!(
    f32,
    Line32,
    exp_nonpositive_f32,
    8,
    eval_avx2_f32,
    batch_avx2_f32,
    16,
    eval_avx512_f32,
    batch_avx512_f32,
    32
);

/// `y <- sigma(y)`, `d <- sigma'(y)` for one layer; the same values as
/// [`Activation::eval`] (SELU and ELU through [`Real::exp_nonpositive`], the rest exactly,
/// in f64).
#[inline(always)]
fn activate<T: Real, const FMA: bool>(act: Activation, y: &mut [T], d: &mut [T]) {
    let (one, zero) = (T::of(1.0), T::ZERO);
    match act {
        Activation::Selu => {
            let sa = T::of(SELU_SCALE * SELU_ALPHA);
            let scale = T::of(SELU_SCALE);
            for (v, dv) in y.iter_mut().zip(d.iter_mut()) {
                let x = *v;
                let pos = x > zero;
                let e = sa * (if pos { zero } else { x }).exp_nonpositive::<FMA>();
                *v = if pos { scale * x } else { e - sa };
                *dv = if pos { scale } else { e };
            }
        }
        Activation::Elu => {
            for (v, dv) in y.iter_mut().zip(d.iter_mut()) {
                let x = *v;
                let pos = x > zero;
                let e = (if pos { zero } else { x }).exp_nonpositive::<FMA>();
                *v = if pos { x } else { e - one };
                *dv = if pos { one } else { e };
            }
        }
        Activation::Relu => {
            for (v, dv) in y.iter_mut().zip(d.iter_mut()) {
                let pos = *v > zero;
                *v = if pos { *v } else { zero };
                *dv = if pos { one } else { zero };
            }
        }
        Activation::LeakyRelu => {
            let slope = T::of(LEAKY_SLOPE);
            for (v, dv) in y.iter_mut().zip(d.iter_mut()) {
                let pos = *v > zero;
                *v = if pos { *v } else { slope * *v };
                *dv = if pos { one } else { slope };
            }
        }
        Activation::Sigmoid | Activation::Tanh | Activation::Swish => {
            for (v, dv) in y.iter_mut().zip(d.iter_mut()) {
                let (a, da) = act.eval(v.wide());
                (*v, *dv) = (T::of(a), T::of(da));
            }
        }
    }
}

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

impl<T: Real> Layout<T> {
    fn build_at(nets: &[Mlp], arch: Architecture, act: Activation, level: Level) -> Option<Self> {
        let (count, outs) = arch.layout();
        let sizes = &nets[0].sizes;
        let n_in = sizes[0];
        let depth = sizes.len() - 2;
        let widest = sizes[1..=depth].iter().copied().max()?;
        if nets.len() != count || depth > MAX_FAST_HIDDEN || n_in > NI || widest > MAX_WIDTH {
            return None;
        }
        let cap = [32, 64, 128, MAX_WIDTH]
            .into_iter()
            .find(|&c| widest <= c)?;
        let b = level.block::<T>();
        let ws = if count == 1 { 1 } else { OUTPUTS };
        // W of layer l of network s at (out o, in i), zero outside the real sizes.
        let w = |s: usize, l: usize, o: usize, i: usize| {
            let (i_n, o_n) = (sizes[l], sizes[l + 1]);
            if o < o_n && i < i_n {
                T::of(nets[s].params[nets[s].offsets[l].0 + o * i_n + i])
            } else {
                T::ZERO
            }
        };
        let bias_of = |s: usize, l: usize, o: usize| {
            if o < sizes[l + 1] {
                T::of(nets[s].params[nets[s].offsets[l].1 + o])
            } else {
                T::ZERO
            }
        };
        let mut arena = Arena::default();
        let mut fwd = Vec::new();
        let mut bias = Vec::new();
        for l in 0..depth {
            let k_n = if l == 0 { NI } else { cap };
            let mut v = Vec::with_capacity(cap * k_n * count);
            let mut bv = Vec::with_capacity(cap * count);
            for cb in 0..cap / b {
                for k in 0..k_n {
                    for s in 0..count {
                        v.extend((0..b).map(|j| w(s, l, cb * b + j, k)));
                    }
                }
                for s in 0..count {
                    bv.extend((0..b).map(|j| bias_of(s, l, cb * b + j)));
                }
            }
            fwd.push(arena.push(&v));
            bias.push(arena.push(&bv));
        }
        let mut out_w = Vec::with_capacity(cap * count * outs);
        for k in 0..cap {
            for s in 0..count {
                out_w.extend((0..outs).map(|o| w(s, depth, o, k)));
            }
        }
        let out_w = arena.push(&out_w);
        let out_b: Vec<T> = (0..count)
            .flat_map(|s| (0..outs).map(move |o| (s, o)))
            .map(|(s, o)| bias_of(s, depth, o))
            .collect();
        let out_b = arena.push(&out_b);
        let seed: Vec<T> = (0..OUTPUTS)
            .flat_map(|q| (0..cap).map(move |i| (q, i)))
            .map(|(q, i)| w(q / outs, depth, q % outs, i))
            .collect();
        let seed = arena.push(&seed);
        let mut bwd = Vec::new();
        for l in 1..depth {
            let mut v = Vec::with_capacity(cap * cap * ws);
            for cb in 0..cap / b {
                for o in 0..cap {
                    for q in 0..ws {
                        v.extend((0..b).map(|j| w(q / outs, l, o, cb * b + j)));
                    }
                }
            }
            bwd.push(arena.push(&v));
        }
        let mut bwd0 = Vec::with_capacity(cap * ws * NI);
        for o in 0..cap {
            for q in 0..ws {
                bwd0.extend((0..NI).map(|i| w(q / outs, 0, o, i)));
            }
        }
        let bwd0 = arena.push(&bwd0);
        Some(Self {
            level,
            arch,
            act,
            cap,
            depth,
            arena,
            fwd,
            bias,
            out_w,
            out_b,
            seed,
            bwd,
            bwd0,
        })
    }

    /// Normalised outputs into `raw` and, with `rows`, their gradients with respect to the
    /// normalised input `x` (`x.len()` the network's inputs), computed in `T`.
    fn eval(&self, x: &[f64], raw: &mut [f64; OUTPUTS], rows: Option<&mut Rows>) {
        let mut xin = [T::ZERO; NI];
        for (t, v) in xin.iter_mut().zip(x) {
            *t = T::of(*v);
        }
        let mut y = [T::ZERO; OUTPUTS];
        let mut g = rows.as_ref().map(|_| [[T::ZERO; NI]; OUTPUTS]);
        match (self.arch, self.cap) {
            (Architecture::PerDof, 32) => T::eval_at::<4, 1, 4, 32>(self, &xin, &mut y, g.as_mut()),
            (Architecture::PerDof, 64) => T::eval_at::<4, 1, 4, 64>(self, &xin, &mut y, g.as_mut()),
            (Architecture::PerDof, 128) => {
                T::eval_at::<4, 1, 4, 128>(self, &xin, &mut y, g.as_mut());
            }
            (Architecture::PerDof, _) => {
                T::eval_at::<4, 1, 4, MAX_WIDTH>(self, &xin, &mut y, g.as_mut());
            }
            (Architecture::Joint, 32) => T::eval_at::<1, 4, 1, 32>(self, &xin, &mut y, g.as_mut()),
            (Architecture::Joint, 64) => T::eval_at::<1, 4, 1, 64>(self, &xin, &mut y, g.as_mut()),
            (Architecture::Joint, 128) => {
                T::eval_at::<1, 4, 1, 128>(self, &xin, &mut y, g.as_mut());
            }
            (Architecture::Joint, _) => {
                T::eval_at::<1, 4, 1, MAX_WIDTH>(self, &xin, &mut y, g.as_mut());
            }
        }
        widen(&y, raw);
        if let (Some(rows), Some(g)) = (rows, g) {
            for (r, g) in rows.iter_mut().zip(&g) {
                widen(g, &mut r[..NI]);
            }
        }
    }
}

/// `to <- from`, widened to f64.
#[inline(always)]
fn widen<T: Real>(from: &[T], to: &mut [f64]) {
    for (t, f) in to.iter_mut().zip(from) {
        *t = f.wide();
    }
}

impl<T: Real> Layout<T> {
    /// [`Layout::eval`] with the Jacobian for several inputs at once (vehicles sharing the
    /// network): the same values, bit for bit, as one `eval` per input. Inputs go four at a
    /// time (then two, then one) through [`eval_fast_batch`], which loads each weight block
    /// once for all of them instead of once per input. Widths above 64 go one at a time
    /// (the batch's stack buffers grow with the width).
    pub(crate) fn eval_batch(
        &self,
        x: &[[f64; NI]],
        raw: &mut [[f64; OUTPUTS]],
        rows: &mut [Rows],
    ) {
        assert!(
            x.len() == raw.len() && x.len() == rows.len(),
            "one output per input"
        );
        let mut at = 0;
        while at < x.len() {
            let left = x.len() - at;
            let v = if self.cap > 64 || left == 1 {
                1
            } else if left >= 4 {
                4
            } else {
                2
            };
            let span = at..at + v;
            match v {
                4 => self.batch_arch::<4>(
                    x[span.clone()].try_into().expect("4 inputs"),
                    (&mut raw[span.clone()]).try_into().expect("4 outputs"),
                    (&mut rows[span]).try_into().expect("4 gradients"),
                ),
                2 => self.batch_arch::<2>(
                    x[span.clone()].try_into().expect("2 inputs"),
                    (&mut raw[span.clone()]).try_into().expect("2 outputs"),
                    (&mut rows[span]).try_into().expect("2 gradients"),
                ),
                _ => self.eval(&x[at], &mut raw[at], Some(&mut rows[at])),
            }
            at += v;
        }
    }

    fn batch_arch<const V: usize>(
        &self,
        x: &[[f64; NI]; V],
        raw: &mut [[f64; OUTPUTS]; V],
        rows: &mut [Rows; V],
    ) {
        let xin: [[T; NI]; V] = std::array::from_fn(|v| x[v].map(T::of));
        let mut y = [[T::ZERO; OUTPUTS]; V];
        let mut g = [[[T::ZERO; NI]; OUTPUTS]; V];
        match (self.arch, self.cap) {
            (Architecture::PerDof, 32) => T::batch_at::<4, 1, 4, 32, V>(self, &xin, &mut y, &mut g),
            (Architecture::PerDof, _) => T::batch_at::<4, 1, 4, 64, V>(self, &xin, &mut y, &mut g),
            (Architecture::Joint, 32) => T::batch_at::<1, 4, 1, 32, V>(self, &xin, &mut y, &mut g),
            (Architecture::Joint, _) => T::batch_at::<1, 4, 1, 64, V>(self, &xin, &mut y, &mut g),
        }
        for v in 0..V {
            widen(&y[v], &mut raw[v]);
            for (r, g) in rows[v].iter_mut().zip(&g[v]) {
                widen(g, &mut r[..NI]);
            }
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

/// `v` as `[..][S][B]`.
#[inline(always)]
fn blocks<T, const S: usize, const B: usize>(v: &[T]) -> &[[[T; B]; S]] {
    let (rows, rest) = v.as_chunks::<B>();
    debug_assert!(rest.is_empty());
    let (groups, rest) = rows.as_chunks::<S>();
    debug_assert!(rest.is_empty());
    groups
}

/// One column block of a layer: `acc[s] += sum_k x[s or 0][k] w[k][s or 0]`, k in order.
/// `X` is 1 when every stream reads the same input, `W` is 1 when they share the weights.
#[inline(always)]
fn gemv_block<
    T: Real,
    const N: usize,
    const X: usize,
    const W: usize,
    const K: usize,
    const B: usize,
    const FMA: bool,
>(
    w: &[[[T; B]; W]],
    x: &[[T; K]; X],
    acc: &mut [[T; B]; N],
) {
    for (wk, k) in w.iter().zip(0..K) {
        for (s, a) in acc.iter_mut().enumerate() {
            let xk = x[if X == 1 { 0 } else { s }][k];
            axpy::<T, B, FMA>(a, xk, &wk[if W == 1 { 0 } else { s }]);
        }
    }
}

/// `a += x w`, fused where `FMA`: the inner step of every layer product.
#[inline(always)]
fn axpy<T: Real, const B: usize, const FMA: bool>(a: &mut [T; B], x: T, w: &[T; B]) {
    for (a, &wv) in a.iter_mut().zip(w) {
        *a = if FMA { x.fused(wv, *a) } else { *a + x * wv };
    }
}

/// Forward pass of every network on the (padded, normalised) input `x`, outputs into `raw`;
/// with `rows`, the gradient of each output with respect to `x`. `NETS` networks of `OUTS`
/// outputs each, `WS` backward weight streams, padded width `CAP`, column block `B`.
#[inline(always)]
fn eval_fast<
    T: Real,
    const NETS: usize,
    const OUTS: usize,
    const WS: usize,
    const CAP: usize,
    const B: usize,
    const FMA: bool,
>(
    fast: &Layout<T>,
    x: &[T; NI],
    raw: &mut [T; OUTPUTS],
    rows: Option<&mut [[T; NI]; OUTPUTS]>,
) {
    let depth = fast.depth;
    // d[l][s]: activation derivative of hidden layer l of network s. `cur`, `nxt`: per
    // stream, a hidden layer's output in the forward pass, then the back-propagated
    // gradient (one stream per output) in the backward pass.
    let mut d = [[[T::ZERO; CAP]; NETS]; MAX_FAST_HIDDEN];
    let mut cur = [[T::ZERO; CAP]; OUTPUTS];
    let mut nxt = [[T::ZERO; CAP]; OUTPUTS];
    let store = |acc: &[[T; B]; NETS], cb: usize, to: &mut [[T; CAP]; OUTPUTS]| {
        for (t, a) in to.iter_mut().zip(acc) {
            t[cb * B..cb * B + B].copy_from_slice(a);
        }
    };
    for (l, dl) in d.iter_mut().enumerate().take(depth) {
        let k_n = if l == 0 { NI } else { CAP };
        let w = blocks::<_, NETS, B>(fast.arena.get(&fast.fwd[l]));
        let bias = blocks::<_, NETS, B>(fast.arena.get(&fast.bias[l]));
        for (cb, (wb, b)) in w.chunks_exact(k_n).zip(bias).enumerate() {
            let mut acc = *b;
            if l == 0 {
                gemv_block::<T, NETS, 1, NETS, NI, B, FMA>(wb, &[*x], &mut acc);
            } else {
                let input: &[[T; CAP]; NETS] = cur[..NETS].try_into().expect("NETS <= 4");
                gemv_block::<T, NETS, NETS, NETS, CAP, B, FMA>(wb, input, &mut acc);
            }
            store(&acc, cb, &mut nxt);
        }
        for (y, dv) in nxt.iter_mut().zip(dl) {
            activate::<T, FMA>(fast.act, y, dv);
        }
        std::mem::swap(&mut cur, &mut nxt);
    }
    let mut y: [[T; OUTS]; NETS] = *blocks::<_, NETS, OUTS>(fast.arena.get(&fast.out_b))
        .first()
        .expect("output bias");
    let input: &[[T; CAP]; NETS] = cur[..NETS].try_into().expect("NETS <= 4");
    gemv_block::<T, NETS, NETS, NETS, CAP, OUTS, FMA>(
        blocks::<_, NETS, OUTS>(fast.arena.get(&fast.out_w)),
        input,
        &mut y,
    );
    for (r, y) in raw.iter_mut().zip(y.as_flattened()) {
        *r = *y;
    }
    let Some(rows) = rows else {
        return;
    };
    // Backward: stream q is output q (network q / OUTS, seed q % OUTS).
    let seeds = fast.arena.get(&fast.seed).as_chunks::<CAP>().0;
    for (q, (c, seed)) in cur.iter_mut().zip(seeds).enumerate() {
        for ((c, &w), &dv) in c.iter_mut().zip(seed).zip(&d[depth - 1][q / OUTS]) {
            *c = w * dv;
        }
    }
    for l in (1..depth).rev() {
        let w = blocks::<_, WS, B>(fast.arena.get(&fast.bwd[l - 1]));
        for (cb, wb) in w.chunks_exact(CAP).enumerate() {
            let mut acc = [[T::ZERO; B]; OUTPUTS];
            gemv_block::<T, OUTPUTS, OUTPUTS, WS, CAP, B, FMA>(wb, &cur, &mut acc);
            for (t, a) in nxt.iter_mut().zip(&acc) {
                t[cb * B..cb * B + B].copy_from_slice(a);
            }
        }
        for (q, g) in nxt.iter_mut().enumerate() {
            for (n, &dv) in g.iter_mut().zip(&d[l - 1][q / OUTS]) {
                *n *= dv;
            }
        }
        std::mem::swap(&mut cur, &mut nxt);
    }
    let mut acc = [[T::ZERO; NI]; OUTPUTS];
    gemv_block::<T, OUTPUTS, OUTPUTS, WS, CAP, NI, FMA>(
        blocks::<_, WS, NI>(fast.arena.get(&fast.bwd0)),
        &cur,
        &mut acc,
    );
    for (r, a) in rows.iter_mut().zip(&acc) {
        r[..NI].copy_from_slice(a);
    }
}

/// One column block of one weight stream `s` for `V` inputs that share it:
/// `acc[v] += sum_k x[v][k] w[k][s]`, k in order (the order of [`gemv_block`], so each
/// sum has the same bits). The weight row is loaded once for all `V` inputs.
#[inline(always)]
fn gemv_shared<
    T: Real,
    const V: usize,
    const K: usize,
    const S: usize,
    const B: usize,
    const FMA: bool,
>(
    w: &[[[T; B]; S]],
    s: usize,
    x: [&[T; K]; V],
    acc: &mut [[T; B]; V],
) {
    for (wk, k) in w.iter().zip(0..K) {
        for (a, xv) in acc.iter_mut().zip(&x) {
            axpy::<T, B, FMA>(a, xv[k], &wk[s]);
        }
    }
}

/// [`eval_fast`] with the Jacobian for `V` inputs through the same networks. The loops run
/// weight stream by weight stream, each weight block feeding all `V` inputs (`V x B`
/// accumulators), where `eval_fast` runs the streams of one input in lockstep. Every output
/// and gradient entry is the same sum in the same order as there, so the results are
/// identical (test `batch_equals_one_at_a_time`).
#[inline(always)]
fn eval_fast_batch<
    T: Real,
    const NETS: usize,
    const OUTS: usize,
    const WS: usize,
    const CAP: usize,
    const B: usize,
    const FMA: bool,
    const V: usize,
>(
    fast: &Layout<T>,
    x: &[[T; NI]; V],
    raw: &mut [[T; OUTPUTS]; V],
    rows: &mut [[[T; NI]; OUTPUTS]; V],
) {
    let depth = fast.depth;
    // As in `eval_fast`, with the input first: d[l][v][s], cur[v][q], nxt[v][q].
    let mut d = [[[[T::ZERO; CAP]; NETS]; V]; MAX_FAST_HIDDEN];
    let mut cur = [[[T::ZERO; CAP]; OUTPUTS]; V];
    let mut nxt = [[[T::ZERO; CAP]; OUTPUTS]; V];
    for (l, dl) in d.iter_mut().enumerate().take(depth) {
        let k_n = if l == 0 { NI } else { CAP };
        let w = blocks::<_, NETS, B>(fast.arena.get(&fast.fwd[l]));
        let bias = blocks::<_, NETS, B>(fast.arena.get(&fast.bias[l]));
        for s in 0..NETS {
            for (cb, (wb, b)) in w.chunks_exact(k_n).zip(bias).enumerate() {
                let mut acc = [b[s]; V];
                if l == 0 {
                    gemv_shared::<T, V, NI, NETS, B, FMA>(
                        wb,
                        s,
                        std::array::from_fn(|v| &x[v]),
                        &mut acc,
                    );
                } else {
                    gemv_shared::<T, V, CAP, NETS, B, FMA>(
                        wb,
                        s,
                        std::array::from_fn(|v| &cur[v][s]),
                        &mut acc,
                    );
                }
                for (n, a) in nxt.iter_mut().zip(&acc) {
                    n[s][cb * B..cb * B + B].copy_from_slice(a);
                }
            }
        }
        for (nv, dv) in nxt.iter_mut().zip(dl) {
            for (y, ds) in nv.iter_mut().zip(dv) {
                activate::<T, FMA>(fast.act, y, ds);
            }
        }
        std::mem::swap(&mut cur, &mut nxt);
    }
    let out_b = *blocks::<_, NETS, OUTS>(fast.arena.get(&fast.out_b))
        .first()
        .expect("output bias");
    let out_w = blocks::<_, NETS, OUTS>(fast.arena.get(&fast.out_w));
    for (c, r) in cur.iter().zip(raw.iter_mut()) {
        let mut y: [[T; OUTS]; NETS] = out_b;
        let input: &[[T; CAP]; NETS] = c[..NETS].try_into().expect("NETS <= 4");
        gemv_block::<T, NETS, NETS, NETS, CAP, OUTS, FMA>(out_w, input, &mut y);
        for (r, y) in r.iter_mut().zip(y.as_flattened()) {
            *r = *y;
        }
    }
    // Backward: stream q is output q (network q / OUTS, seed q % OUTS).
    let seeds = fast.arena.get(&fast.seed).as_chunks::<CAP>().0;
    for (cv, dv) in cur.iter_mut().zip(&d[depth - 1]) {
        for (q, (c, seed)) in cv.iter_mut().zip(seeds).enumerate() {
            for ((c, &w), &dd) in c.iter_mut().zip(seed).zip(&dv[q / OUTS]) {
                *c = w * dd;
            }
        }
    }
    for l in (1..depth).rev() {
        let w = blocks::<_, WS, B>(fast.arena.get(&fast.bwd[l - 1]));
        for q in 0..OUTPUTS {
            let ws = if WS == 1 { 0 } else { q };
            for (cb, wb) in w.chunks_exact(CAP).enumerate() {
                let mut acc = [[T::ZERO; B]; V];
                gemv_shared::<T, V, CAP, WS, B, FMA>(
                    wb,
                    ws,
                    std::array::from_fn(|v| &cur[v][q]),
                    &mut acc,
                );
                for (n, a) in nxt.iter_mut().zip(&acc) {
                    n[q][cb * B..cb * B + B].copy_from_slice(a);
                }
            }
        }
        for (nv, dv) in nxt.iter_mut().zip(&d[l - 1]) {
            for (q, g) in nv.iter_mut().enumerate() {
                for (n, &dd) in g.iter_mut().zip(&dv[q / OUTS]) {
                    *n *= dd;
                }
            }
        }
        std::mem::swap(&mut cur, &mut nxt);
    }
    let w0 = blocks::<_, WS, NI>(fast.arena.get(&fast.bwd0));
    for q in 0..OUTPUTS {
        let ws = if WS == 1 { 0 } else { q };
        let mut acc = [[T::ZERO; NI]; V];
        gemv_shared::<T, V, CAP, WS, NI, FMA>(
            w0,
            ws,
            std::array::from_fn(|v| &cur[v][q]),
            &mut acc,
        );
        for (r, a) in rows.iter_mut().zip(&acc) {
            r[q][..NI].copy_from_slice(a);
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::network::{Architecture, Network, NetworkSpec, Normalisation};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The worst error in ulp (of `T`) of [`Real::exp_nonpositive`], with and without FMA,
    /// against f64's `exp` on random probes in `[lowest, 0]` and `[-2, 0]` and at the edges;
    /// also checks `e^0 = 1`, NaN propagation, and inputs below `lowest` giving a value in
    /// `[0, tiny)`.
    fn exp_worst_ulp<T: Real>(lowest: f64, epsilon: f64, tiny: f64) -> f64 {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let probes = (0..200_000)
            .map(|i| T::of(if i % 2 == 0 { lowest } else { -2.0 } * rng.random::<f64>()))
            .chain(
                [
                    0.0,
                    -0.0,
                    -1e-30,
                    -1e-8,
                    -0.5 * std::f64::consts::LN_2,
                    lowest,
                ]
                .map(T::of),
            );
        let mut worst: f64 = 0.0;
        for x in probes {
            let exact = x.wide().exp();
            for fast in [x.exp_nonpositive::<false>(), x.exp_nonpositive::<true>()] {
                worst = worst.max((fast.wide() - exact).abs() / (exact * epsilon));
            }
        }
        for fma in [false, true] {
            let e = |x: f64| {
                let x = T::of(x);
                if fma {
                    x.exp_nonpositive::<true>()
                } else {
                    x.exp_nonpositive::<false>()
                }
                .wide()
            };
            assert_eq!(e(0.0), 1.0);
            assert!(e(f64::NAN).is_nan());
            for x in [lowest - 0.5, 1.05 * lowest, -1e6, f64::NEG_INFINITY] {
                let v = e(x);
                assert!((0.0..tiny).contains(&v), "{x}: {v}");
            }
        }
        worst
    }

    #[test]
    fn fast_exp_is_within_two_ulp_of_libm() {
        let worst = exp_worst_ulp::<f64>(-708.0, f64::EPSILON, 1e-307);
        assert!(worst <= 2.0, "worst error {worst} ulp");
    }

    #[test]
    fn fast_exp_f32_is_within_one_ulp() {
        // f64's exp is far more accurate than an f32 ulp.
        let worst = exp_worst_ulp::<f32>(-87.0, f64::from(f32::EPSILON), 2e-38);
        assert!(worst <= 1.0, "worst error {worst} ulp");
    }

    fn random_network(rng: &mut ChaCha8Rng, arch: Architecture, act: Activation) -> Network {
        let depth = rng.random_range(1..=MAX_FAST_HIDDEN + 1);
        let hidden = (0..depth).map(|_| rng.random_range(1..=70)).collect();
        let spec = NetworkSpec {
            architecture: arch,
            activation: act,
            hidden,
            ..NetworkSpec::default()
        };
        let mut norm = Normalisation::identity(8);
        for i in 0..8 {
            norm.input_mean[i] = rng.random::<f64>() - 0.5;
            norm.input_std[i] = 0.5 + rng.random::<f64>() * if i < 4 { 1.0 } else { 500.0 };
        }
        Network::new(spec, norm, rng.random()).unwrap()
    }

    /// The fast path against the straightforward one: values and Jacobians to 1e-12
    /// relative (of the largest entry of the row), on random networks of every activation,
    /// architecture, depth (including the fallback beyond `MAX_FAST_HIDDEN`) and width tier.
    #[test]
    fn fast_path_equals_reference() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut worst: f64 = 0.0;
        for case in 0..140 {
            let arch = Architecture::ALL[case % 2];
            let act = Activation::ALL[case / 2 % 7];
            let net = random_network(&mut rng, arch, act);
            let (_, outs) = arch.layout();
            for _ in 0..10 {
                let x: Vec<f64> = (0..8).map(|_| 3.0 * (rng.random::<f64>() - 0.5)).collect();
                let (mut fast, mut slow) = ([0.0; OUTPUTS], [0.0; OUTPUTS]);
                let (mut jf, mut js) = ([[0.0; MAX_INPUTS]; OUTPUTS], [[0.0; MAX_INPUTS]; OUTPUTS]);
                run(
                    net.fast.as_ref(),
                    &net.nets,
                    act,
                    outs,
                    &x,
                    &mut fast,
                    Some(&mut jf),
                );
                eval_reference(&net.nets, act, outs, &x, &mut slow, Some(&mut js));
                let mut plain = [0.0; OUTPUTS];
                run(
                    net.fast.as_ref(),
                    &net.nets,
                    act,
                    outs,
                    &x,
                    &mut plain,
                    None,
                );
                assert_eq!(plain, fast, "outputs without the Jacobian");
                for k in 0..OUTPUTS {
                    let e = (fast[k] - slow[k]).abs() / slow[k].abs().max(1e-300);
                    let scale = js[k].iter().fold(0.0_f64, |m, v| m.max(v.abs()));
                    let ej = (0..8)
                        .map(|i| (jf[k][i] - js[k][i]).abs() / scale.max(1e-300))
                        .fold(0.0, f64::max);
                    worst = worst.max(e).max(ej);
                    assert!(e < 1e-12 && ej < 1e-12, "{arch} {act} output {k}: {e} {ej}");
                }
                // The baseline level (no FMA) sums exactly as the reference: without exp,
                // the same bits.
                let Some(sse2) = Layout::<f64>::build_at(&net.nets, arch, act, Level::Sse2) else {
                    continue;
                };
                let (mut base, mut jb) = ([0.0; OUTPUTS], [[0.0; MAX_INPUTS]; OUTPUTS]);
                sse2.eval(&x, &mut base, Some(&mut jb));
                if !matches!(act, Activation::Selu | Activation::Elu) {
                    assert_eq!((base, jb), (slow, js), "{arch} {act}: exact without exp");
                }
            }
        }
        assert!(worst < 1e-12, "{worst}");
    }

    /// The levels this CPU runs.
    fn levels() -> Vec<Level> {
        let best = Level::detect();
        let mut all = vec![Level::Sse2];
        #[cfg(target_arch = "x86_64")]
        {
            if best != Level::Sse2 && std::arch::is_x86_feature_detected!("avx2") {
                all.push(Level::Avx2);
            }
            if best == Level::Avx512 {
                all.push(Level::Avx512);
            }
        }
        all
    }

    /// A batch gives exactly the one-at-a-time values and gradients, at every level this
    /// CPU has and in both precisions, for every batch size 1-11 (groups of 4, 2 and 1),
    /// both architectures, every activation, and widths on both sides of the batched
    /// kernel's limit (64).
    #[test]
    fn batch_equals_one_at_a_time() {
        let mut rng = ChaCha8Rng::seed_from_u64(17);
        let mut batched_networks = 0;
        for case in 0..56 {
            let arch = Architecture::ALL[case % 2];
            let act = Activation::ALL[case / 2 % 7];
            let net = random_network(&mut rng, arch, act);
            for level in levels() {
                batched_networks += check_batch::<f64>(&net, level, &mut rng);
                batched_networks += check_batch::<f32>(&net, level, &mut rng);
            }
        }
        assert!(batched_networks > 40, "{batched_networks}");
    }

    /// [`batch_equals_one_at_a_time`] for one network, level and scalar; 1 when the network
    /// went through the batched kernel.
    fn check_batch<T: Real>(net: &Network, level: Level, rng: &mut ChaCha8Rng) -> usize {
        let (arch, act) = (net.spec.architecture, net.spec.activation);
        let Some(fast) = Layout::<T>::build_at(&net.nets, arch, act, level) else {
            return 0;
        };
        for n in 1..=11 {
            let xs: Vec<[f64; NI]> = (0..n)
                .map(|_| std::array::from_fn(|_| 3.0 * (rng.random::<f64>() - 0.5)))
                .collect();
            let mut raw = vec![[f64::NAN; OUTPUTS]; n];
            let mut rows = vec![[[f64::NAN; MAX_INPUTS]; OUTPUTS]; n];
            fast.eval_batch(&xs, &mut raw, &mut rows);
            for i in 0..n {
                let (mut r1, mut g1) = ([0.0; OUTPUTS], [[0.0; MAX_INPUTS]; OUTPUTS]);
                fast.eval(&xs[i], &mut r1, Some(&mut g1));
                let name = std::any::type_name::<T>();
                assert_eq!(
                    raw[i], r1,
                    "{arch} {act} {level:?} {name} batch {n} input {i}"
                );
                for k in 0..OUTPUTS {
                    assert_eq!(
                        rows[i][k][..NI],
                        g1[k][..NI],
                        "{arch} {act} {level:?} {name}"
                    );
                }
            }
        }
        usize::from(fast.cap <= 64)
    }

    /// Single precision against double: the default size and random shapes, every
    /// activation, both architectures, every level. The outputs and gradients (in
    /// normalised units, where a trained network's outputs are of order 1) agree to a few
    /// f32 roundings per layer.
    #[test]
    fn single_precision_is_close_to_double() {
        let mut rng = ChaCha8Rng::seed_from_u64(29);
        let mut worst: f64 = 0.0;
        for case in 0..56 {
            let arch = Architecture::ALL[case % 2];
            let act = Activation::ALL[case / 2 % 7];
            let net = if case < 14 {
                let spec = NetworkSpec {
                    architecture: arch,
                    activation: act,
                    ..NetworkSpec::default()
                };
                Network::new(spec, Normalisation::identity(8), case as u64).unwrap()
            } else {
                random_network(&mut rng, arch, act)
            };
            for level in levels() {
                let (Some(single), Some(double)) = (
                    Layout::<f32>::build_at(&net.nets, arch, act, level),
                    Layout::<f64>::build_at(&net.nets, arch, act, level),
                ) else {
                    continue;
                };
                for _ in 0..10 {
                    let x: Vec<f64> = (0..8).map(|_| 3.0 * (rng.random::<f64>() - 0.5)).collect();
                    let (mut ys, mut yd) = ([0.0; OUTPUTS], [0.0; OUTPUTS]);
                    let (mut gs, mut gd) =
                        ([[0.0; MAX_INPUTS]; OUTPUTS], [[0.0; MAX_INPUTS]; OUTPUTS]);
                    single.eval(&x, &mut ys, Some(&mut gs));
                    double.eval(&x, &mut yd, Some(&mut gd));
                    for k in 0..OUTPUTS {
                        let e = (ys[k] - yd[k]).abs() / (1.0 + yd[k].abs());
                        let scale = gd[k].iter().fold(0.0_f64, |m, v| m.max(v.abs()));
                        let eg = (0..8)
                            .map(|i| (gs[k][i] - gd[k][i]).abs() / (1.0 + scale))
                            .fold(0.0, f64::max);
                        worst = worst.max(e).max(eg);
                        assert!(
                            e < 2e-6 && eg < 2e-6,
                            "{arch} {act} {level:?} {k}: {e} {eg}"
                        );
                    }
                }
            }
        }
        // Not exact either: the f32 path really runs in single precision.
        assert!(worst > 1e-9, "{worst}");
        eprintln!("worst single/double difference {worst:e}");
    }

    /// The network-level batch (normalisation, raw-unit Jacobian, the fallback for shapes
    /// without a fast layout) against `predict_with_jacobian`, bit for bit.
    #[test]
    fn network_batch_equals_predict_with_jacobian() {
        let mut rng = ChaCha8Rng::seed_from_u64(23);
        let mut fallback = 0;
        for case in 0..28 {
            let arch = Architecture::ALL[case % 2];
            let act = Activation::ALL[case / 2 % 7];
            let net = random_network(&mut rng, arch, act);
            fallback += usize::from(net.fast.is_none());
            let inputs: Vec<[f64; 8]> = (0..19)
                .map(|_| {
                    std::array::from_fn(|i| {
                        (rng.random::<f64>() - 0.5) * if i < 4 { 2.0 } else { 800.0 }
                    })
                })
                .collect();
            let mut out = vec![[0.0; OUTPUTS]; inputs.len()];
            let mut jac = vec![[0.0; OUTPUTS * 8]; inputs.len()];
            net.predict_with_jacobian_batch(&inputs, &mut out, &mut jac);
            for (i, x) in inputs.iter().enumerate() {
                let mut j1 = [0.0; OUTPUTS * 8];
                assert_eq!(
                    out[i],
                    net.predict_with_jacobian(x, &mut j1),
                    "{arch} {act}"
                );
                assert_eq!(jac[i], j1, "{arch} {act}");
            }
        }
        assert!(fallback > 0, "the fallback path was exercised");
    }

    /// Every weight section starts on a cache line, also in a clone (the split loads the
    /// arena exists to avoid), and reads back exactly what was pushed.
    #[test]
    fn arena_sections_are_cache_line_aligned() {
        arena_sections_aligned::<f64>();
        arena_sections_aligned::<f32>();
    }

    fn arena_sections_aligned<T: Real>() {
        let mut arena = Arena::<T>::default();
        let data: Vec<Vec<T>> = (1..40)
            .map(|n| (0..n).map(|i| T::of(i as f64 * 0.5)).collect())
            .collect();
        let ranges: Vec<_> = data.iter().map(|v| arena.push(v)).collect();
        let copy = arena.clone();
        for a in [&arena, &copy] {
            for (r, v) in ranges.iter().zip(&data) {
                let s = a.get(r);
                assert_eq!(s, v.as_slice());
                assert_eq!(s.as_ptr().align_offset(64), 0, "section {r:?}");
            }
        }
    }

    /// The public Jacobian (raw units) against central differences of `predict`.
    #[test]
    fn jacobian_matches_central_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for case in 0..28 {
            let arch = Architecture::ALL[case % 2];
            let act = Activation::ALL[case / 2 % 7];
            let net = random_network(&mut rng, arch, act);
            let x: Vec<f64> = (0..8)
                .map(|i| (rng.random::<f64>() - 0.5) * if i < 4 { 2.0 } else { 800.0 })
                .collect();
            let mut jac = [0.0; OUTPUTS * 8];
            let y = net.predict_with_jacobian(&x, &mut jac);
            assert_eq!(y, net.predict(&x));
            for i in 0..8 {
                let h = 1e-6 * net.norm.input_std[i];
                let (mut xp, mut xm) = (x.clone(), x.clone());
                xp[i] += h;
                xm[i] -= h;
                let (yp, ym) = (net.predict(&xp), net.predict(&xm));
                for k in 0..OUTPUTS {
                    let fd = (yp[k] - ym[k]) / (2.0 * h);
                    let tol = 1e-5 * (1.0 + fd.abs()) / net.norm.input_std[i].min(1.0);
                    assert!(
                        (fd - jac[k * 8 + i]).abs() < tol,
                        "{arch} {act} d{k}/d{i}: {} vs {fd}",
                        jac[k * 8 + i]
                    );
                }
            }
        }
    }
}
