//! The scalars of the fast path (`f64`, `f32`): a polynomial exp, cache lines, and the
//! kernels compiled per x86-64 level.

use super::*;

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
