//! Drift-free sampling schedules and truth interpolation between simulator steps.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use crate::TruthSample;

/// Sampling instants `t_k = round(k * period_ns)` for `k = 0, 1, 2, ...`, anchored at time
/// zero. Each instant is computed from `k` (never accumulated), so there is no drift: a 7 Hz
/// sensor fires exactly 7 times in every whole second, whatever the simulator step.
#[derive(Debug, Clone)]
pub(crate) struct Schedule {
    period_ns: f64,
    next_k: u64,
    started: bool,
}

impl Schedule {
    pub(crate) fn from_rate_hz(rate_hz: f64) -> Self {
        Self::from_period_ns(1.0e9 / rate_hz)
    }

    pub(crate) fn from_period_s(period_s: f64) -> Self {
        Self::from_period_ns(period_s * 1.0e9)
    }

    fn from_period_ns(period_ns: f64) -> Self {
        Self {
            period_ns,
            next_k: 0,
            started: false,
        }
    }

    /// The `k`-th instant, ns.
    pub(crate) fn time_ns(&self, k: u64) -> u64 {
        (k as f64 * self.period_ns).round() as u64
    }

    /// Positions the schedule on the first instant at or after `t0_ns` (first call only).
    pub(crate) fn start(&mut self, t0_ns: u64) {
        if self.started {
            return;
        }
        self.started = true;
        let mut k = (t0_ns as f64 / self.period_ns).floor() as u64;
        while k > 0 && self.time_ns(k - 1) >= t0_ns {
            k -= 1;
        }
        while self.time_ns(k) < t0_ns {
            k += 1;
        }
        self.next_k = k;
    }

    /// The next instant if it is at or before `now_ns` (and advances past it).
    pub(crate) fn pop_due(&mut self, now_ns: u64) -> Option<u64> {
        let t = self.time_ns(self.next_k);
        if t <= now_ns {
            self.next_k += 1;
            Some(t)
        } else {
            None
        }
    }
}

fn lerp(a: &Vector3<f64>, b: &Vector3<f64>, s: f64) -> Vector3<f64> {
    a + (b - a) * s
}

/// Truth at `t_ns`, linearly interpolated between `a` and `b` (`a.stamp_ns <= t_ns <=
/// b.stamp_ns`); attitude by normalised linear interpolation on the shorter arc, which for
/// one simulator step is indistinguishable from slerp. Outside the interval the nearer sample
/// is used. The result carries `stamp_ns = t_ns`.
pub(crate) fn interpolate(a: &TruthSample, b: &TruthSample, t_ns: u64) -> TruthSample {
    let mut out = if t_ns >= b.stamp_ns || b.stamp_ns <= a.stamp_ns {
        b.clone()
    } else if t_ns <= a.stamp_ns {
        a.clone()
    } else {
        let s = (t_ns - a.stamp_ns) as f64 / (b.stamp_ns - a.stamp_ns) as f64;
        let qa = a.ned_from_body.quaternion();
        let mut qb = *b.ned_from_body.quaternion();
        if qa.dot(&qb) < 0.0 {
            qb = -qb;
        }
        let q: Quaternion<f64> = qa * (1.0 - s) + qb * s;
        TruthSample {
            stamp_ns: t_ns,
            position_ned_m: lerp(&a.position_ned_m, &b.position_ned_m, s),
            ned_from_body: UnitQuaternion::from_quaternion(q),
            velocity_body_mps: lerp(&a.velocity_body_mps, &b.velocity_body_mps, s),
            angular_rate_body_radps: lerp(
                &a.angular_rate_body_radps,
                &b.angular_rate_body_radps,
                s,
            ),
            accel_body_mps2: lerp(&a.accel_body_mps2, &b.accel_body_mps2, s),
            current_ned_mps: lerp(&a.current_ned_mps, &b.current_ned_mps, s),
        }
    };
    out.stamp_ns = t_ns;
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seven_hertz_grid_has_no_drift() {
        let mut s = Schedule::from_rate_hz(7.0);
        s.start(0);
        let mut times = Vec::new();
        let mut now = 0;
        while now < 3_600_000_000_000 {
            while let Some(t) = s.pop_due(now) {
                times.push(t);
            }
            now += 10_000_000;
        }
        assert_eq!(times.len(), 7 * 3600);
        assert_eq!(times[7], 1_000_000_000);
        assert_eq!(times[7 * 3599], 3_599_000_000_000);
        assert_eq!(times[1], 142_857_143);
    }

    #[test]
    fn starts_on_the_first_grid_point_at_or_after_t0() {
        for (t0, expected) in [
            (0, 0),
            (1, 20_000_000),
            (20_000_000, 20_000_000),
            (20_000_001, 40_000_000),
        ] {
            let mut s = Schedule::from_rate_hz(50.0);
            s.start(t0);
            assert_eq!(s.pop_due(u64::MAX), Some(expected), "t0 = {t0}");
        }
    }

    #[test]
    fn interpolation_is_linear_and_keeps_unit_attitude() {
        let mut a = TruthSample::at_rest(Vector3::new(0.0, 0.0, 10.0), 0.0);
        let mut b = TruthSample::at_rest(Vector3::new(1.0, 2.0, 12.0), 0.2);
        a.stamp_ns = 1_000;
        b.stamp_ns = 2_000;
        b.velocity_body_mps = Vector3::new(1.0, 0.0, 0.0);
        let m = interpolate(&a, &b, 1_250);
        assert_eq!(m.stamp_ns, 1_250);
        assert!((m.position_ned_m - Vector3::new(0.25, 0.5, 10.5)).norm() < 1e-12);
        assert!((m.velocity_body_mps.x - 0.25).abs() < 1e-12);
        assert!((m.yaw_rad() - 0.05).abs() < 1e-4);
        assert_eq!(interpolate(&a, &b, 2_000).position_ned_m, b.position_ned_m);
    }
}
