//! Building the padded, block-major copy of the weights ([`Layout`]) and evaluating it
//! at the level it was built for.

use super::*;

impl<T: Real> Layout<T> {
    pub(super) fn build_at(
        nets: &[Mlp],
        arch: Architecture,
        act: Activation,
        level: Level,
    ) -> Option<Self> {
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
    pub(super) fn eval(&self, x: &[f64], raw: &mut [f64; OUTPUTS], rows: Option<&mut Rows>) {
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

    pub(super) fn batch_arch<const V: usize>(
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
