//! Chi-square quantiles for consistency bounds, computed exactly (regularised incomplete
//! gamma function, inverted by bisection) rather than from a normal approximation: the
//! bounds of a single 1- or 2-dof NEES/NIS sample are far from normal.

/// The `p` quantile of the chi-square distribution with `dof` degrees of freedom
/// (`0 < p < 1`, `dof > 0`). Accurate to about 1e-12 relative.
pub fn chi2_quantile(p: f64, dof: f64) -> f64 {
    assert!(p > 0.0 && p < 1.0 && dof > 0.0, "chi2_quantile({p}, {dof})");
    let a = 0.5 * dof;
    // P(a, x/2) is increasing in x: bracket, then bisect (monotone, no convergence worries).
    let (mut lo, mut hi) = (0.0f64, dof.max(1.0));
    while regularized_gamma_p(a, 0.5 * hi) < p {
        lo = hi;
        hi *= 2.0;
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if regularized_gamma_p(a, 0.5 * mid) < p {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo <= 1e-13 * hi {
            break;
        }
    }
    0.5 * (lo + hi)
}

/// Two-sided 95 % bounds `[q(0.025), q(0.975)]` of one chi-square(`dof`) sample.
pub fn chi2_bounds_95(dof: f64) -> (f64, f64) {
    (chi2_quantile(0.025, dof), chi2_quantile(0.975, dof))
}

/// Two-sided 95 % bounds of the mean of `n` independent samples whose degrees of freedom
/// add up to `total_dof`: the sum is chi-square(`total_dof`), so the bounds are its
/// quantiles divided by `n`.
pub fn chi2_mean_bounds_95(total_dof: f64, n: usize) -> (f64, f64) {
    let (lo, hi) = chi2_bounds_95(total_dof);
    (lo / n as f64, hi / n as f64)
}

/// Regularised lower incomplete gamma P(a, x) (Numerical Recipes: series below a + 1,
/// continued fraction above).
fn regularized_gamma_p(a: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    let ln_prefix = -x + a * x.ln() - ln_gamma(a);
    if x < a + 1.0 {
        let (mut ap, mut sum, mut del) = (a, 1.0 / a, 1.0 / a);
        // Terms shrink like exp(-k^2 / 2a) near x = a: a few times sqrt(a) terms suffice.
        for _ in 0..1_000_000 {
            ap += 1.0;
            del *= x / ap;
            sum += del;
            if del.abs() < sum.abs() * 1e-16 {
                break;
            }
        }
        (sum.ln() + ln_prefix).exp().min(1.0)
    } else {
        // Modified Lentz for Q(a, x).
        let tiny = 1e-300;
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / tiny;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..1_000_000 {
            let an = -(i as f64) * (i as f64 - a);
            b += 2.0;
            d = an * d + b;
            if d.abs() < tiny {
                d = tiny;
            }
            c = b + an / c;
            if c.abs() < tiny {
                c = tiny;
            }
            d = 1.0 / d;
            let del = d * c;
            h *= del;
            if (del - 1.0).abs() < 1e-16 {
                break;
            }
        }
        (1.0 - (ln_prefix.exp() * h)).max(0.0)
    }
}

/// ln Gamma(x) for x > 0 (Lanczos, g = 7, 9 terms; about 1e-15 relative).
fn ln_gamma(x: f64) -> f64 {
    const G: f64 = 7.0;
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // Reflection keeps the series in its accurate range.
        let pi = std::f64::consts::PI;
        return (pi / (pi * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = C[0];
    let t = x + G + 0.5;
    for (i, c) in C.iter().enumerate().skip(1) {
        a += c / (x + i as f64);
    }
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn closed_forms_and_tables() {
        // dof 2 is exponential: q(p) = -2 ln(1 - p).
        for p in [0.025, 0.5, 0.975, 0.999] {
            let q = chi2_quantile(p, 2.0);
            assert!((q - (-2.0 * (1.0 - p).ln())).abs() < 1e-10, "{p}: {q}");
        }
        // dof 1: q(0.975) = 1.959964^2.
        assert!((chi2_quantile(0.975, 1.0) - 5.023_886).abs() < 1e-5);
        assert!((chi2_quantile(0.025, 1.0) - 9.820_691e-4).abs() < 1e-8);
        // Table values (dof 3 and 10; 99.9 % gates of the estimator).
        assert!((chi2_quantile(0.975, 3.0) - 9.348_404).abs() < 1e-5);
        assert!((chi2_quantile(0.025, 10.0) - 3.246_973).abs() < 1e-5);
        assert!((chi2_quantile(0.999, 3.0) - 16.266_236).abs() < 1e-5);
        assert!((chi2_quantile(0.999, 1.0) - 10.827_566).abs() < 1e-5);
    }

    #[test]
    fn large_dof_agrees_with_wilson_hilferty() {
        for dof in [200.0, 6000.0, 200_000.0] {
            for (p, z) in [(0.025, -1.959_963_985), (0.975, 1.959_963_985)] {
                let a: f64 = 2.0 / (9.0 * dof);
                let wh = dof * (1.0 - a + z * a.sqrt()).powi(3);
                let q = chi2_quantile(p, dof);
                assert!((q - wh).abs() / wh < 1e-4, "dof {dof} p {p}: {q} vs {wh}");
            }
        }
        let (lo, hi) = chi2_mean_bounds_95(2.0 * 3000.0, 3000);
        assert!(lo < 2.0 && hi > 2.0 && hi - lo < 0.3, "{lo} {hi}");
    }
}
