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
                let (mut gs, mut gd) = ([[0.0; MAX_INPUTS]; OUTPUTS], [[0.0; MAX_INPUTS]; OUTPUTS]);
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
