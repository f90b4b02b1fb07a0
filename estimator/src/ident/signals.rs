//! From telemetry to regression samples: short sample buffers per stream, local linear fits
//! (value and slope at the row time), the gyro-bias estimate, and the row exclusions.

use std::collections::VecDeque;

/// Timestamped samples of one stream (time in seconds from the identifier's origin).
#[derive(Debug, Clone, Default)]
pub(crate) struct Stream<const K: usize> {
    samples: VecDeque<(f64, [f64; K])>,
}

/// The slope of a local linear fit as a weighted mean of the derivative:
/// `slope = integral(x_dot(t) K(t) dt)`, `K` constant between the fitted samples.
#[derive(Debug, Clone)]
pub(crate) struct SlopeKernel {
    /// The fitted samples' times, s.
    knots: Vec<f64>,
    /// `K` on `[knots[i], knots[i + 1]]`, 1/s.
    heights: Vec<f64>,
    /// `sum (t_i - mean t)^2` of the fitted samples, s^2: the slope's noise variance is
    /// `sigma^2 / stt`.
    pub stt: f64,
}

impl SlopeKernel {
    /// Standard deviation of the kernel as a distribution over time, s: with a signal
    /// that follows its trend over the window, the kernel mean of a quadratic function
    /// of it is the mean of the function at `value +- std * slope`.
    pub(crate) fn std_s(&self) -> f64 {
        let (mut m1, mut m2) = (0.0, 0.0);
        for (i, &h) in self.heights.iter().enumerate() {
            let (a, b) = (self.knots[i], self.knots[i + 1]);
            m1 += h * (b * b - a * a) / 2.0;
            m2 += h * (b * b * b - a * a * a) / 3.0;
        }
        (m2 - m1 * m1).max(0.0).sqrt()
    }
}

/// A local linear fit `x(t) = value + slope (t - t_c)` over a window.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Fit<const K: usize> {
    pub value: [f64; K],
    pub slope: [f64; K],
}

impl<const K: usize> Stream<K> {
    pub(crate) fn push(&mut self, t_s: f64, x: [f64; K]) {
        // Stamp order is the caller's contract; an out-of-order sample is dropped rather than
        // breaking the sorted buffer.
        if self.samples.back().is_some_and(|(t, _)| *t > t_s) {
            return;
        }
        self.samples.push_back((t_s, x));
    }

    /// Drops samples older than `t_s`.
    pub(crate) fn trim_before(&mut self, t_s: f64) {
        while self.samples.front().is_some_and(|(t, _)| *t < t_s) {
            self.samples.pop_front();
        }
    }

    /// Samples with `lo <= t <= hi`.
    fn window(&self, lo: f64, hi: f64) -> impl Iterator<Item = &(f64, [f64; K])> {
        self.samples
            .iter()
            .skip_while(move |(t, _)| *t < lo)
            .take_while(move |(t, _)| *t <= hi)
    }

    /// True when the samples in `[t_c - h, t_c + h]` cover the window with no gap longer
    /// than `max_gap_s` (edges included) and there are at least three of them.
    pub(crate) fn covers(&self, t_c: f64, h: f64, max_gap_s: f64) -> bool {
        let mut prev = t_c - h;
        let mut n = 0;
        for (t, _) in self.window(t_c - h, t_c + h) {
            if t - prev > max_gap_s {
                return false;
            }
            prev = *t;
            n += 1;
        }
        n >= 3 && (t_c + h) - prev <= max_gap_s
    }

    /// Least-squares line through the samples in `[t_c - h, t_c + h]`, evaluated at `t_c`.
    /// For a symmetric window the slope is the derivative at `t_c` up to `h^2 x''' / 6`.
    pub(crate) fn fit(&self, t_c: f64, h: f64) -> Option<Fit<K>> {
        let (mut n, mut st, mut stt) = (0.0, 0.0, 0.0);
        let mut sx = [0.0; K];
        let mut stx = [0.0; K];
        for (t, x) in self.window(t_c - h, t_c + h) {
            let dt = t - t_c;
            n += 1.0;
            st += dt;
            stt += dt * dt;
            for k in 0..K {
                sx[k] += x[k];
                stx[k] += dt * x[k];
            }
        }
        let det = n * stt - st * st;
        if n < 2.0 || det <= 1e-12 * n * n * h * h {
            return None;
        }
        let mut fit = Fit {
            value: [0.0; K],
            slope: [0.0; K],
        };
        for k in 0..K {
            fit.slope[k] = (n * stx[k] - st * sx[k]) / det;
            fit.value[k] = (sx[k] - fit.slope[k] * st) / n;
        }
        Some(fit)
    }

    /// The kernel with which the slope of [`Stream::fit`] over `[t_c - h, t_c + h]`
    /// averages the derivative of the signal, built from this stream's own sample times.
    pub(crate) fn slope_kernel(&self, t_c: f64, h: f64) -> Option<SlopeKernel> {
        let knots: Vec<f64> = self.window(t_c - h, t_c + h).map(|(t, _)| *t).collect();
        let n = knots.len();
        if n < 2 {
            return None;
        }
        let mean = knots.iter().sum::<f64>() / n as f64;
        let stt: f64 = knots.iter().map(|t| (t - mean).powi(2)).sum();
        if stt <= 1e-12 * h * h {
            return None;
        }
        // slope = sum c_i x_i with c_i = (t_i - mean) / stt and sum c_i = 0, so with
        // x_i = x_0 + integral(x_dot) it is integral(x_dot K) with K = sum_{t_j > t} c_j
        // on each sample interval: piecewise constant, non-negative, integral 1.
        let mut heights = vec![0.0; n - 1];
        let mut tail = 0.0;
        for i in (0..n - 1).rev() {
            tail += (knots[i + 1] - mean) / stt;
            heights[i] = tail;
        }
        Some(SlopeKernel {
            knots,
            heights,
            stt,
        })
    }

    /// `integral(x K)` of this stream (linear between its samples, held beyond its first
    /// and last) under `kernel`: thrust, velocity and acceleration of a row are then
    /// smoothed alike, so the linear part of the model holds for the smoothed signals up
    /// to the interpolation error (second order in the sample spacing). Taking the
    /// continuous kernel `h^2 - dt^2` instead, whose support is wider than the first to
    /// last sample that the slope actually spans (6/7 s of the 7 Hz DVL in a 1 s window),
    /// smooths the thrust more than the acceleration and biases the added masses.
    /// Also returns `sum w_i^2` of the samples' weights (they sum to 1): the mean's noise
    /// variance is `sigma^2 sum w_i^2`.
    pub(crate) fn mean_under(&self, kernel: &SlopeKernel) -> Option<([f64; K], f64)> {
        let (lo, hi) = (kernel.knots[0], *kernel.knots.last()?);
        let first = self
            .samples
            .partition_point(|(t, _)| *t <= lo)
            .saturating_sub(1);
        let end = (self.samples.partition_point(|(t, _)| *t < hi) + 1).min(self.samples.len());
        if end <= first {
            return None;
        }
        let m = end - first;
        let ts = |j: usize| self.samples[first + j].0;
        let mut w = vec![0.0; m];
        let mut j = 0;
        for (i, &height) in kernel.heights.iter().enumerate() {
            let (mut x, b) = (kernel.knots[i], kernel.knots[i + 1]);
            while x < b {
                if x < ts(0) {
                    let e = b.min(ts(0));
                    w[0] += height * (e - x);
                    x = e;
                    continue;
                }
                while j + 1 < m && ts(j + 1) <= x {
                    j += 1;
                }
                if j + 1 >= m {
                    w[m - 1] += height * (b - x);
                    break;
                }
                // ts(j) <= x < ts(j + 1): the integral of the linear interpolant over
                // [x, e], split between the two samples.
                let (s0, s1) = (ts(j), ts(j + 1));
                let e = b.min(s1);
                let d = 2.0 * (s1 - s0);
                w[j] += height * ((s1 - x).powi(2) - (s1 - e).powi(2)) / d;
                w[j + 1] += height * ((e - s0).powi(2) - (x - s0).powi(2)) / d;
                x = e;
            }
        }
        let total: f64 = w.iter().sum();
        if total <= 0.0 || !total.is_finite() {
            return None;
        }
        let mut mean = [0.0; K];
        let mut sum_w2 = 0.0;
        for (j, wj) in w.iter().enumerate() {
            let wj = wj / total;
            sum_w2 += wj * wj;
            let x = &self.samples[first + j].1;
            for k in 0..K {
                mean[k] += wj * x[k];
            }
        }
        Some((mean, sum_w2))
    }

    /// Whether any sample in `[lo, hi]` satisfies `pred`.
    pub(crate) fn any_in(&self, lo: f64, hi: f64, pred: impl Fn(&[f64; K]) -> bool) -> bool {
        self.window(lo, hi).any(|(_, x)| pred(x))
    }
}

/// Gyro z bias from the heading: the slope of `integral(gyro_z) - unwrapped yaw` over a
/// sliding window. Small roll and pitch make `yaw_dot ~ r`; the heading noise averages out
/// over the window (0.02 rad over 120 s gives about 2e-4 rad/s).
#[derive(Debug, Clone, Default)]
pub(crate) struct GyroBias {
    /// Integral of gyro z since the first IMU sample, rad, and the last (t, gyro z).
    integral_rad: f64,
    last_imu: Option<(f64, f64)>,
    /// Unwrapped yaw and the last wrapped yaw seen.
    yaw_unwrapped: f64,
    last_yaw: Option<f64>,
    /// (t, integral - yaw) pairs.
    points: VecDeque<(f64, f64)>,
    /// Roll and pitch rate biases: the running mean of gyro x and y (the attitude stays
    /// bounded, so the true rates average to zero), and the last sample's time.
    xy_bias: [f64; 2],
    xy_weight_s: f64,
    last_xy_t: Option<f64>,
}

impl GyroBias {
    pub(crate) fn imu(&mut self, t_s: f64, gyro_z_radps: f64) {
        if let Some((t0, g0)) = self.last_imu
            && t_s > t0
        {
            self.integral_rad += 0.5 * (g0 + gyro_z_radps) * (t_s - t0);
        }
        self.last_imu = Some((t_s, gyro_z_radps));
    }

    /// Feeds gyro x and y. The mean is cumulative up to `window_s` of data, then
    /// exponential with that time constant, so that a bias that drifts is followed.
    pub(crate) fn roll_pitch(
        &mut self,
        t_s: f64,
        gyro_x_radps: f64,
        gyro_y_radps: f64,
        window_s: f64,
    ) {
        let dt = match self.last_xy_t {
            Some(t0) if t_s > t0 => (t_s - t0).min(1.0),
            Some(_) => return,
            None => 0.02,
        };
        self.last_xy_t = Some(t_s);
        self.xy_weight_s = (self.xy_weight_s + dt).min(window_s.max(dt));
        let alpha = dt / self.xy_weight_s;
        for (b, g) in self.xy_bias.iter_mut().zip([gyro_x_radps, gyro_y_radps]) {
            *b += alpha * (g - *b);
        }
    }

    /// The roll and pitch rate bias estimates, rad/s.
    pub(crate) fn roll_pitch_estimate_radps(&self) -> [f64; 2] {
        self.xy_bias
    }

    pub(crate) fn heading(&mut self, t_s: f64, yaw_rad: f64, window_s: f64) {
        let Some((t_imu, g)) = self.last_imu else {
            return;
        };
        match self.last_yaw {
            Some(prev) => {
                let d = crate::wrap_angle(yaw_rad - prev);
                self.yaw_unwrapped += d;
            }
            None => self.yaw_unwrapped = yaw_rad,
        }
        self.last_yaw = Some(yaw_rad);
        // Integral extrapolated from the last IMU sample to the heading stamp.
        let integral = self.integral_rad + g * (t_s - t_imu);
        self.points.push_back((t_s, integral - self.yaw_unwrapped));
        while self
            .points
            .front()
            .is_some_and(|(t, _)| *t < t_s - window_s)
        {
            self.points.pop_front();
        }
    }

    /// The bias estimate, rad/s (0 until 10 s of heading data).
    pub(crate) fn estimate_radps(&self) -> f64 {
        let (Some(first), Some(last)) = (self.points.front(), self.points.back()) else {
            return 0.0;
        };
        if last.0 - first.0 < 10.0 {
            return 0.0;
        }
        let t_ref = 0.5 * (first.0 + last.0);
        let n = self.points.len() as f64;
        let (mut st, mut stt, mut se, mut ste) = (0.0, 0.0, 0.0, 0.0);
        for (t, e) in &self.points {
            let dt = t - t_ref;
            st += dt;
            stt += dt * dt;
            se += e;
            ste += dt * e;
        }
        let det = n * stt - st * st;
        if det <= 0.0 {
            0.0
        } else {
            (n * ste - st * se) / det
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linear_fit_recovers_value_and_slope_of_a_quadratic_at_the_centre() {
        let mut s = Stream::<1>::default();
        for k in 0..100 {
            let t = k as f64 * 0.1;
            s.push(t, [1.0 + 2.0 * t + 0.5 * t * t]);
        }
        // Symmetric window: the quadratic term biases the value by 0.5 * mean(dt^2) only.
        let f = s.fit(5.0, 0.5).unwrap();
        assert!((f.slope[0] - (2.0 + 5.0)).abs() < 1e-9, "{}", f.slope[0]);
        let mean_dt2 = (0..11)
            .map(|k| ((k as f64 - 5.0) * 0.1).powi(2))
            .sum::<f64>()
            / 11.0;
        let want = 1.0 + 2.0 * 5.0 + 0.5 * 25.0 + 0.5 * mean_dt2;
        assert!((f.value[0] - want).abs() < 1e-9);
        assert!(s.covers(5.0, 0.5, 0.15));
        assert!(!s.covers(5.0, 0.5, 0.05));
        assert!(!s.covers(20.0, 0.5, 0.15));
    }

    /// The slope of the fit is the derivative averaged under its kernel, exactly, and
    /// another stream averaged under that kernel (here the derivative itself, sampled
    /// densely at other times) gives the same number up to its interpolation error.
    #[test]
    fn slope_is_the_derivative_under_the_slope_kernel() {
        let w = 3.0;
        let mut dvl = Stream::<1>::default();
        let mut dense = Stream::<2>::default();
        for k in 0..200 {
            let t = 0.013 + k as f64 / 7.0;
            dvl.push(t, [(w * t).sin()]);
        }
        for k in 0..30_000 {
            let t = k as f64 * 1e-3;
            dense.push(t, [w * (w * t).cos(), 1.0]);
        }
        for t_c in [5.0, 7.31, 12.9] {
            let fit = dvl.fit(t_c, 0.5).unwrap();
            let kernel = dvl.slope_kernel(t_c, 0.5).unwrap();
            let (mean, sum_w2) = dense.mean_under(&kernel).unwrap();
            assert!(
                (mean[1] - 1.0).abs() < 1e-12,
                "kernel integrates to {}",
                mean[1]
            );
            assert!(
                (mean[0] - fit.slope[0]).abs() < 1e-5,
                "{} {}",
                mean[0],
                fit.slope[0]
            );
            // Hundreds of dense samples share the weight.
            assert!(sum_w2 < 0.01, "{sum_w2}");
            // The support is the first to last fitted sample: 6/7 s for 7 samples.
            let span = kernel.knots.last().unwrap() - kernel.knots[0];
            assert!((span - 6.0 / 7.0).abs() < 1e-9, "{span}");
        }
    }

    /// A linear first-order plant `m x_dot + d x = u(t)`: with every signal averaged under
    /// the slope kernel of the sampled `x`, the relation holds for the smoothed signals up
    /// to the interpolation error; with the wider continuous kernel it does not.
    #[test]
    fn the_matched_kernel_keeps_a_linear_model_exact() {
        let (m, d) = (2000.0, 300.0);
        let u = |t: f64| 800.0 * (2.1 * t).sin() + 300.0 * (5.3 * t).cos();
        // x from fine Euler steps of the plant.
        let (mut x, dt) = (0.0, 1e-4);
        let mut xs = Stream::<1>::default();
        let mut us = Stream::<1>::default();
        for k in 0..200_000 {
            let t = k as f64 * dt;
            if k % 1429 == 0 {
                xs.push(t, [x]);
            }
            if k % 1000 == 0 {
                us.push(t, [u(t)]);
            }
            x += dt * (u(t) - d * x) / m;
        }
        // Interpolation error of the 10 Hz thrust: 0.1^2 max|u''| / 12 = 10 N.
        let bound = 0.01 * (2.1f64.powi(2) * 800.0 + 5.3f64.powi(2) * 300.0) / 12.0;
        let (mut sq, mut sq_wide, n) = (0.0, 0.0, 40);
        for i in 0..n {
            let t_c = 5.0 + 0.237 * f64::from(i);
            let fit = xs.fit(t_c, 0.5).unwrap();
            let kernel = xs.slope_kernel(t_c, 0.5).unwrap();
            let (x_mean, _) = xs.mean_under(&kernel).unwrap();
            let (u_mean, _) = us.mean_under(&kernel).unwrap();
            let residual = m * fit.slope[0] + d * x_mean[0] - u_mean[0];
            assert!(residual.abs() < bound, "matched: {residual} N at {t_c}");
            // Kernel h^2 - dt^2 about t_c on the samples themselves, for contrast: it is
            // centred on t_c, the slope on the mean sample time.
            let wide = |s: &Stream<1>| {
                let (mut sw, mut sx) = (0.0, 0.0);
                for (t, v) in s.window(t_c - 0.5, t_c + 0.5) {
                    let wgt = 0.25 - (t - t_c).powi(2);
                    sw += wgt;
                    sx += wgt * v[0];
                }
                sx / sw
            };
            let residual_wide = m * fit.slope[0] + d * wide(&xs) - wide(&us);
            sq += residual * residual;
            sq_wide += residual_wide * residual_wide;
        }
        let (rms, rms_wide) = ((sq / f64::from(n)).sqrt(), (sq_wide / f64::from(n)).sqrt());
        assert!(rms_wide > 3.0 * rms, "{rms_wide} vs {rms}");
    }

    #[test]
    fn gyro_bias_is_the_drift_of_the_integrated_gyro_against_the_heading() {
        let mut b = GyroBias::default();
        let (r, bias) = (0.05, 0.008);
        for k in 0..=3000 {
            let t = k as f64 * 0.02;
            b.imu(t, r + bias);
            if k % 5 == 0 {
                b.heading(t, crate::wrap_angle(r * t), 120.0);
            }
        }
        assert!(
            (b.estimate_radps() - bias).abs() < 1e-9,
            "{}",
            b.estimate_radps()
        );
    }

    #[test]
    fn roll_and_pitch_rate_biases_are_the_gyro_means() {
        // Bounded attitude: the true rates are oscillations (periods 7 s and 11 s); the
        // gyro adds constant biases. Whole periods in the window leave the biases.
        let mut b = GyroBias::default();
        let (bx, by) = (0.004, -0.007);
        for k in 0..=20_000 {
            let t = k as f64 * 0.02;
            let p = 0.03 * (std::f64::consts::TAU * t / 7.0).sin();
            let q = 0.05 * (std::f64::consts::TAU * t / 11.0).cos();
            b.roll_pitch(t, p + bx, q + by, 120.0);
        }
        let [ex, ey] = b.roll_pitch_estimate_radps();
        // The exponential mean of an oscillation of amplitude A and period T leaves about
        // A T / (2 pi tau): 3e-4 and 7e-4 rad/s here.
        assert!((ex - bx).abs() < 1e-3, "{ex}");
        assert!((ey - by).abs() < 1e-3, "{ey}");
    }
}
