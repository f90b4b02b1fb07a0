//! From telemetry to regression samples: short sample buffers per stream, local linear fits
//! (value and slope at the row time), the gyro-bias estimate, and the row exclusions.

use std::collections::VecDeque;

/// Timestamped samples of one stream (time in seconds from the identifier's origin).
#[derive(Debug, Clone, Default)]
pub(crate) struct Stream<const K: usize> {
    samples: VecDeque<(f64, [f64; K])>,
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

    /// Mean over `[t_c - h, t_c + h]` weighted by `h^2 - (t - t_c)^2`: the kernel with which
    /// the slope of [`Stream::fit`] averages the derivative, so that thrust, velocity and
    /// acceleration of a row are smoothed alike (the linear part of the model then holds
    /// exactly for the smoothed signals). Also returns `sum (t - mean t)^2` of the window,
    /// which gives the slope's noise variance `sigma^2 / sum`, and `sum w^2 / (sum w)^2`,
    /// which gives the mean's, `sigma^2 sum w^2 / (sum w)^2`.
    pub(crate) fn kernel_mean(&self, t_c: f64, h: f64) -> Option<([f64; K], f64, f64)> {
        let (mut sw, mut sww, mut n, mut st, mut stt) = (0.0, 0.0, 0.0_f64, 0.0, 0.0);
        let mut sx = [0.0; K];
        for (t, x) in self.window(t_c - h, t_c + h) {
            let dt = t - t_c;
            let w = (h * h - dt * dt).max(0.0);
            sw += w;
            sww += w * w;
            n += 1.0;
            st += dt;
            stt += dt * dt;
            for k in 0..K {
                sx[k] += w * x[k];
            }
        }
        if sw <= 0.0 {
            return None;
        }
        Some((
            sx.map(|v| v / sw),
            stt - st * st / n.max(1.0),
            sww / (sw * sw),
        ))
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
