//! Position fixes with outliers: the update weighed by the probability that the fix is one.
//!
//! Acoustic positioning produces gross outliers (multipath, a wrong reply) that carry no
//! flag. A filter whose position is well known gates them: the innovation is many sigmas
//! out. A filter that is uncertain (a kinematic filter a minute into a DVL outage has a
//! position sigma of several metres) cannot, and a 5-20 m outlier that passes the gate
//! moves its position by that much, and its velocity with it, with the covariance of a good
//! fix. The next good fixes are then gated and the filter is reset (docs/accuracy.md,
//! "Position fixes and outliers").
//!
//! With the vehicle's outlier figures (probability `p`, horizontal displacement uniform in
//! `[min, max]` m, direction uniform: the description's `sensors.acoustic`), each fix
//! is weighed by the posterior probability that it is an outlier, as a probabilistic data
//! association filter (Bar-Shalom) with one measurement does:
//!
//! ```text
//! beta = p L1 / (p L1 + (1 - p) L0)           (probability of an outlier)
//! L0   = N(nu; 0, S)                          (a good fix)
//! L1   = E_d[N(nu - d; 0, S)]                 (an outlier: displaced by d)
//! x+   = x + (1 - beta) K nu
//! P+   = beta P + (1 - beta) P_joseph + beta (1 - beta) (K nu) (K nu)^T
//! ```
//!
//! For `L1` the horizontal part of `S` is taken isotropic (`sigma^2` = the mean of its two
//! diagonal entries) and independent of the vertical: averaged over the direction,
//! `N(nu_h - d; 0, sigma^2 I)` is `exp(-(rho - r)^2 / 2 sigma^2) I0e(rho r / sigma^2) /
//! (2 pi sigma^2)` (`rho = |nu_h|`, `r = |d|`, `I0e` the scaled modified Bessel function),
//! integrated over `r` by Simpson's rule. `beta` is negligible for a fix that a confident
//! filter accepts, so that filter is unchanged in practice; the gate still applies first.

use nalgebra::{SMatrix, SVector};
use shoal_protocol::AcousticFixConfig;

use super::Innovation;

/// The outlier figures of a vehicle's position fixes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FixOutliers {
    /// Probability that a fix is an outlier, in [0, 1).
    pub probability: f64,
    /// Smallest horizontal displacement of an outlier, m.
    pub min_m: f64,
    /// Largest horizontal displacement of an outlier, m (>= `min_m`).
    pub max_m: f64,
}

impl FixOutliers {
    /// The figures of an acoustic positioning system; `None` when it is disabled or has no
    /// outliers (or figures out of range).
    pub fn from_acoustic(acoustic: &AcousticFixConfig) -> Option<Self> {
        let o = Self {
            probability: acoustic.outlier_probability,
            min_m: acoustic.outlier_min_m,
            max_m: acoustic.outlier_max_m,
        };
        (acoustic.enabled && o.is_usable()).then_some(o)
    }

    fn is_usable(&self) -> bool {
        self.probability > 0.0
            && self.probability < 1.0
            && self.min_m.is_finite()
            && self.max_m.is_finite()
            && self.min_m >= 0.0
            && self.max_m >= self.min_m
    }

    /// The probability that a fix with innovation `nu` (north, east and, for M = 3, down)
    /// and innovation covariance `s` is an outlier.
    pub fn outlier_probability<const M: usize>(
        &self,
        nu: &SVector<f64, M>,
        s: &SMatrix<f64, M, M>,
    ) -> f64 {
        let Some((log_l0, Some(log_l1))) = self.log_densities(nu, s) else {
            return 0.0;
        };
        let odds = (self.probability.ln() + log_l1) - ((1.0 - self.probability).ln() + log_l0);
        let beta = 1.0 / (1.0 + (-odds).exp());
        if beta.is_finite() { beta } else { 0.0 }
    }

    /// `ln L0` (a good fix) and, when the figures are usable, `ln L1` (an outlier) of a fix
    /// with innovation `nu` and innovation covariance `s`; `None` when `s` is not positive
    /// definite.
    fn log_densities<const M: usize>(
        &self,
        nu: &SVector<f64, M>,
        s: &SMatrix<f64, M, M>,
    ) -> Option<(f64, Option<f64>)> {
        let log_l0 = gaussian_log_density(nu, s)?;
        if !self.is_usable() {
            return Some((log_l0, None));
        }
        let var_h = 0.5 * (s[(0, 0)] + s[(1, 1)]);
        let rho = nu[0].hypot(nu[1]);
        let log_l1 = ring_density(rho, var_h, self.min_m, self.max_m).map(|ring| {
            let mut l = ring.ln();
            if M == 3 {
                // The vertical innovation is that of a good fix: outliers are horizontal.
                let var_z = s[(2, 2)];
                l += -0.5 * nu[2] * nu[2] / var_z - 0.5 * (LN_2PI + var_z.ln());
            }
            l
        });
        Some((log_l0, log_l1))
    }

    /// [`Self::outlier_probability`] of a position fix's innovation (2 or 3 dof; 0 for
    /// any other kind).
    pub(crate) fn outlier_probability_of(&self, innovation: &Innovation) -> f64 {
        match innovation.dim {
            2 => self.outlier_probability(&innovation.vector::<2>(), &innovation.matrix::<2>()),
            3 => self.outlier_probability(&innovation.vector::<3>(), &innovation.matrix::<3>()),
            _ => 0.0,
        }
    }

    /// The log-likelihood of a position fix's innovation under these figures: the mixture
    /// `(1 - p) L0 + p L1` of a good fix and an outlier. `None` for a kind other than a fix
    /// or an innovation covariance that is not positive definite.
    pub(crate) fn log_likelihood_of(&self, innovation: &Innovation) -> Option<f64> {
        let (log_l0, log_l1) = match innovation.dim {
            2 => self.log_densities(&innovation.vector::<2>(), &innovation.matrix::<2>()),
            3 => self.log_densities(&innovation.vector::<3>(), &innovation.matrix::<3>()),
            _ => None,
        }?;
        let good = (1.0 - self.probability).ln() + log_l0;
        Some(match log_l1 {
            Some(l1) => {
                let outlier = self.probability.ln() + l1;
                let top = good.max(outlier);
                top + ((good - top).exp() + (outlier - top).exp()).ln()
            }
            None => log_l0,
        })
    }
}

/// `ln N(nu; 0, s)`; `None` when `s` is not positive definite.
fn gaussian_log_density<const M: usize>(
    nu: &SVector<f64, M>,
    s: &SMatrix<f64, M, M>,
) -> Option<f64> {
    let chol = s.cholesky()?;
    let d2 = nu.dot(&chol.solve(nu));
    let log_det: f64 = chol.l().diagonal().iter().map(|l| 2.0 * l.ln()).sum();
    Some(-0.5 * d2 - 0.5 * (M as f64 * LN_2PI + log_det))
}

const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// The density at horizontal innovation `rho` (m from the prediction) of a fix displaced by
/// a distance uniform in `[a, b]` in a uniform direction, blurred by an isotropic Gaussian of
/// variance `var` per axis. `None` for a non-positive variance.
fn ring_density(rho: f64, var: f64, a: f64, b: f64) -> Option<f64> {
    if !(var > 0.0 && var.is_finite()) {
        return None;
    }
    let sigma = var.sqrt();
    let width = b - a;
    let at = |r: f64| {
        let z = rho * r / var;
        (-(rho - r) * (rho - r) / (2.0 * var)).exp() * bessel_i0e(z)
            / (2.0 * std::f64::consts::PI * var)
    };
    if width <= 0.0 {
        return Some(at(a));
    }
    // Simpson's rule with steps of at most sigma / 4 (even count, 16 to 1024).
    let n = ((width / (0.25 * sigma)).ceil() as usize)
        .clamp(16, 1024)
        .next_multiple_of(2);
    let h = width / n as f64;
    let mut sum = at(a) + at(b);
    for i in 1..n {
        let w = if i % 2 == 1 { 4.0 } else { 2.0 };
        sum += w * at(a + i as f64 * h);
    }
    Some(sum * h / 3.0 / width)
}

/// `I0(x) exp(-|x|)`, the exponentially scaled modified Bessel function of the first kind,
/// order zero: Abramowitz and Stegun 9.8.1 and 9.8.2 (relative error below 2e-7). Written
/// out: no maintained crate of ours has it, and two polynomials do.
fn bessel_i0e(x: f64) -> f64 {
    let ax = x.abs();
    if ax <= 3.75 {
        let t = (ax / 3.75).powi(2);
        let i0 = 1.0
            + t * (3.515_622_9
                + t * (3.089_942_4
                    + t * (1.206_749_2 + t * (0.265_973_2 + t * (0.036_076_8 + t * 0.004_581_3)))));
        i0 * (-ax).exp()
    } else {
        let t = 3.75 / ax;
        let p = 0.398_942_28
            + t * (0.013_285_92
                + t * (0.002_253_19
                    + t * (-0.001_575_65
                        + t * (0.009_162_81
                            + t * (-0.020_577_06
                                + t * (0.026_355_37 + t * (-0.016_476_33 + t * 0.003_923_77)))))));
        p / ax.sqrt()
    }
}

/// The weighed update: the state moved by `(1 - beta)` of the full step `dx = x_full - x`,
/// and the covariance of the two-hypothesis mixture.
pub(crate) fn blend<const N: usize>(
    x: &SVector<f64, N>,
    p: &SMatrix<f64, N, N>,
    x_full: &SVector<f64, N>,
    p_full: &SMatrix<f64, N, N>,
    beta: f64,
) -> (SVector<f64, N>, SMatrix<f64, N, N>) {
    let dx = x_full - x;
    let x_new = x + dx * (1.0 - beta);
    let p_new = p * beta + p_full * (1.0 - beta) + dx * dx.transpose() * (beta * (1.0 - beta));
    (x_new, (p_new + p_new.transpose()) * 0.5)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};

    const FIGURES: FixOutliers = FixOutliers {
        probability: 0.02,
        min_m: 5.0,
        max_m: 20.0,
    };

    #[test]
    fn bessel_i0e_matches_reference_values() {
        // I0(x) e^-x from the series sum_k (x/2)^(2k) / (k!)^2.
        for x in [0.0, 0.1, 1.0, 3.0, 3.75, 4.0, 10.0, 50.0, 300.0] {
            let mut term = 1.0;
            let mut sum = 1.0;
            for k in 1..2000 {
                term *= (x / 2.0) * (x / 2.0) / (k as f64 * k as f64);
                sum += term;
                if term < sum * 1e-17 {
                    break;
                }
            }
            let reference = if x < 200.0 {
                sum * (-x).exp()
            } else {
                // Asymptotic: 1/sqrt(2 pi x) (1 + 1/(8x) + 9/(128 x^2)).
                (1.0 + 1.0 / (8.0 * x) + 9.0 / (128.0 * x * x))
                    / (2.0 * std::f64::consts::PI * x).sqrt()
            };
            let got = bessel_i0e(x);
            assert!(
                ((got - reference) / reference).abs() < 3e-7,
                "x = {x}: {got} vs {reference}"
            );
        }
    }

    #[test]
    fn ring_density_integrates_to_one_over_the_plane() {
        // Polar quadrature of the density over a disk well beyond the ring.
        for var in [0.25, 4.0, 25.0] {
            let (n, r_max) = (4000, 20.0 + 8.0 * f64::sqrt(var));
            let h = r_max / n as f64;
            let total: f64 = (0..n)
                .map(|i| {
                    let rho = (i as f64 + 0.5) * h;
                    2.0 * std::f64::consts::PI
                        * rho
                        * ring_density(rho, var, 5.0, 20.0).unwrap()
                        * h
                })
                .sum();
            assert!((total - 1.0).abs() < 2e-3, "var {var}: {total}");
        }
    }

    #[test]
    fn a_confident_filter_keeps_its_fixes_and_an_uncertain_one_doubts_a_far_fix() {
        // Sigma 0.7 m: a 1 m innovation is a good fix; a 12 m one would be gated anyway.
        let tight = Matrix2::identity() * 0.5;
        assert!(FIGURES.outlier_probability(&Vector2::new(1.0, 0.0), &tight) < 1e-9);
        // Sigma 5 m (a minute into a DVL outage without a dynamic model): a 1 m innovation
        // is still a good fix; at 15 m (3 sigma) about one chance in seven of an outlier,
        // at 20 m more likely an outlier than not.
        let broad = Matrix2::identity() * 25.0;
        assert!(FIGURES.outlier_probability(&Vector2::new(0.0, 1.0), &broad) < 0.01);
        let far = FIGURES.outlier_probability(&Vector2::new(12.0, 9.0), &broad);
        assert!(far > 0.1 && far < 0.2, "{far}");
        let farther = FIGURES.outlier_probability(&Vector2::new(16.0, 12.0), &broad);
        assert!(farther > 0.5 && farther < 1.0, "{farther}");
        // Against a brute-force 2-D quadrature of the outlier likelihood, anisotropic S
        // included (the Bessel form takes it isotropic): within a few percent of beta.
        let s = Matrix2::new(30.0, 4.0, 4.0, 20.0);
        for nu in [
            Vector2::new(12.0, 9.0),
            Vector2::new(-3.0, 8.0),
            Vector2::new(18.0, -2.0),
        ] {
            let chol = s.cholesky().unwrap();
            let gauss = |v: Vector2<f64>| {
                (-0.5 * v.dot(&chol.solve(&v))).exp()
                    / (2.0 * std::f64::consts::PI * s.determinant().sqrt())
            };
            let (nr, nphi) = (600, 720);
            let mut l1 = 0.0;
            for i in 0..nr {
                let r = 5.0 + 15.0 * (i as f64 + 0.5) / nr as f64;
                for k in 0..nphi {
                    let phi = std::f64::consts::TAU * k as f64 / nphi as f64;
                    l1 += gauss(nu - Vector2::new(r * phi.cos(), r * phi.sin()));
                }
            }
            l1 /= (nr * nphi) as f64;
            let p = FIGURES.probability;
            let reference = p * l1 / (p * l1 + (1.0 - p) * gauss(nu));
            let got = FIGURES.outlier_probability(&nu, &s);
            assert!(
                (got - reference).abs() < 0.05 * reference.max(0.01),
                "nu {nu:?}: {got} vs {reference}"
            );
        }
        // In 3-D the vertical innovation counts for both hypotheses alike.
        let s3 = Matrix3::from_diagonal(&Vector3::new(25.0, 25.0, 0.3));
        let far3 = FIGURES.outlier_probability(&Vector3::new(12.0, 9.0, 0.2), &s3);
        assert!((far3 - far).abs() < 1e-9, "{far3} vs {far}");
        // No outliers: no weighing.
        let none = FixOutliers {
            probability: 0.0,
            ..FIGURES
        };
        assert_eq!(
            none.outlier_probability(&Vector2::new(12.0, 9.0), &broad),
            0.0
        );
    }

    #[test]
    fn blend_is_the_full_update_at_zero_and_no_update_at_one() {
        let x = SVector::<f64, 3>::new(1.0, 2.0, 3.0);
        let p = SMatrix::<f64, 3, 3>::identity() * 4.0;
        let x_full = SVector::<f64, 3>::new(2.0, 2.5, 3.0);
        let p_full = SMatrix::<f64, 3, 3>::identity();
        assert_eq!(blend(&x, &p, &x_full, &p_full, 0.0), (x_full, p_full));
        assert_eq!(blend(&x, &p, &x_full, &p_full, 1.0), (x, p));
        let (xm, pm) = blend(&x, &p, &x_full, &p_full, 0.5);
        assert_eq!(xm, SVector::<f64, 3>::new(1.5, 2.25, 3.0));
        // Mixture covariance: the mean of the two plus the spread of their means.
        let dx = x_full - x;
        let expected = (p + p_full) * 0.5 + dx * dx.transpose() * 0.25;
        assert!((pm - expected).abs().max() < 1e-15);
    }
}
