//! The kernels: one forward pass with the activation derivatives, and the backward
//! passes, for one input or a batch, generic over the scalar and the column block.

use super::*;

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
pub(super) fn eval_fast<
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
pub(super) fn eval_fast_batch<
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
