//! The `random` course: random body-velocity set points (u, v, w, r) that change every
//! period (1 s by default), the thesis' training and identification course.
//!
//! Each period, independently per axis, the set point either jumps to a fresh uniform draw
//! over the axis' range (probability `jump_probability`) or takes a random-walk step of at
//! most `step_fraction` of the range, so the vehicle sees both steps (large accelerations)
//! and slowly varying stretches (near-steady speeds, which identify damping).
//!
//! So that long runs stay in the start area, the set points are blended toward "go home"
//! values once the vehicle leaves a horizontal radius around the start (yaw rate steers
//! toward the start, surge forward, sway fades out) or a depth band around the start depth
//! (heave toward the start depth). The blend is continuous in the vehicle's position.

use nalgebra::Vector3;
use rand::Rng;
use serde::{Deserialize, Serialize};

use super::course::StartPose;
use super::pid::{VelocitySetpoint, wrap_angle_rad};
use crate::SimRng;

/// Settings of the `random` course. Ranges are `[min, max]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RandomCourseConfig {
    /// Time between set point changes, seconds.
    pub period_s: f64,
    /// Length of the course, seconds (`finished()` after it).
    pub duration_s: f64,
    /// Surge speed range, m/s.
    pub surge_mps: [f64; 2],
    /// Sway speed range, m/s.
    pub sway_mps: [f64; 2],
    /// Heave speed range (positive down), m/s.
    pub heave_mps: [f64; 2],
    /// Yaw rate range (positive clockwise), rad/s.
    pub yaw_rate_radps: [f64; 2],
    /// Probability per period and axis of a fresh uniform draw instead of a random-walk step.
    pub jump_probability: f64,
    /// Largest random-walk step, as a fraction of the axis range.
    pub step_fraction: f64,
    /// Horizontal distance from the start beyond which homing begins, metres.
    pub home_radius_m: f64,
    /// Distance over which homing blends in fully beyond `home_radius_m`, metres.
    pub home_blend_m: f64,
    /// Depth deviation from the start depth beyond which depth homing begins, metres.
    pub depth_band_m: f64,
    /// Depth over which depth homing blends in fully beyond `depth_band_m`, metres.
    pub depth_blend_m: f64,
}

impl Default for RandomCourseConfig {
    fn default() -> Self {
        Self {
            period_s: 1.0,
            duration_s: 300.0,
            surge_mps: [-0.3, 1.0],
            sway_mps: [-0.4, 0.4],
            heave_mps: [-0.25, 0.25],
            yaw_rate_radps: [-0.25, 0.25],
            jump_probability: 0.3,
            step_fraction: 0.25,
            home_radius_m: 30.0,
            home_blend_m: 20.0,
            depth_band_m: 3.0,
            depth_blend_m: 3.0,
        }
    }
}

impl RandomCourseConfig {
    /// Checks that ranges are ordered and finite and that the period and duration are positive.
    pub fn is_valid(&self) -> bool {
        let range_ok = |r: [f64; 2]| r[0].is_finite() && r[1].is_finite() && r[0] <= r[1];
        [
            self.surge_mps,
            self.sway_mps,
            self.heave_mps,
            self.yaw_rate_radps,
        ]
        .into_iter()
        .all(range_ok)
            && self.period_s > 0.0
            && self.duration_s > 0.0
            && (0.0..=1.0).contains(&self.jump_probability)
            && self.step_fraction >= 0.0
            && self.home_radius_m >= 0.0
            && self.home_blend_m > 0.0
            && self.depth_band_m >= 0.0
            && self.depth_blend_m > 0.0
    }
}

/// Seeded generator of the `random` course's set points.
#[derive(Debug, Clone)]
pub struct RandomSetpoints {
    config: RandomCourseConfig,
    start: StartPose,
    rng: SimRng,
    /// Index of the last period drawn.
    epoch: Option<u64>,
    raw: VelocitySetpoint,
}

impl RandomSetpoints {
    /// A generator for a vehicle starting at `start`, drawing from `rng`.
    pub fn new(config: RandomCourseConfig, start: StartPose, rng: SimRng) -> Self {
        Self {
            config,
            start,
            rng,
            epoch: None,
            raw: VelocitySetpoint::default(),
        }
    }

    /// The set point drawn for the current period, before homing.
    pub fn raw(&self) -> &VelocitySetpoint {
        &self.raw
    }

    fn draw_axis(rng: &mut SimRng, prev: f64, range: [f64; 2], p_jump: f64, step: f64) -> f64 {
        // Always two draws per axis, so the stream stays aligned whatever the branch.
        let jump: f64 = rng.random();
        let x: f64 = rng.random();
        let [lo, hi] = range;
        let v = if jump < p_jump {
            lo + x * (hi - lo)
        } else {
            prev + (2.0 * x - 1.0) * step * (hi - lo)
        };
        v.clamp(lo, hi)
    }

    fn draw(&mut self) {
        let c = &self.config;
        let (p, f) = (c.jump_probability, c.step_fraction);
        let r = &mut self.rng;
        let prev = self.raw;
        self.raw = VelocitySetpoint {
            surge_mps: Self::draw_axis(r, prev.surge_mps, c.surge_mps, p, f),
            sway_mps: Self::draw_axis(r, prev.sway_mps, c.sway_mps, p, f),
            heave_mps: Self::draw_axis(r, prev.heave_mps, c.heave_mps, p, f),
            yaw_rate_radps: Self::draw_axis(r, prev.yaw_rate_radps, c.yaw_rate_radps, p, f),
        };
    }

    /// Set point at simulated time `time_s` (seconds since the start) for a vehicle at
    /// `position_ned_m` (metres) heading `yaw_rad`: draws a new raw set point whenever a
    /// new period has begun, then applies homing.
    pub fn update(
        &mut self,
        time_s: f64,
        position_ned_m: &Vector3<f64>,
        yaw_rad: f64,
    ) -> VelocitySetpoint {
        if time_s.is_finite() && time_s >= 0.0 {
            let k = (time_s / self.config.period_s).floor() as u64;
            while self.epoch.is_none_or(|e| e < k) {
                self.draw();
                self.epoch = Some(self.epoch.map_or(0, |e| e + 1));
            }
        }
        self.homed(position_ned_m, yaw_rad)
    }

    fn homed(&self, p: &Vector3<f64>, yaw_rad: f64) -> VelocitySetpoint {
        let c = &self.config;
        let raw = self.raw;
        let d = p.xy() - self.start.position_ned_m.xy();
        let s = ((d.norm() - c.home_radius_m) / c.home_blend_m).clamp(0.0, 1.0);
        let bearing_home = (-d.y).atan2(-d.x);
        let e = wrap_angle_rad(bearing_home - yaw_rad);
        let r_home = (0.5 * e).clamp(c.yaw_rate_radps[0], c.yaw_rate_radps[1]);
        let u_home =
            (0.6 * c.surge_mps[1] * e.cos().max(0.0)).clamp(c.surge_mps[0], c.surge_mps[1]);
        let dz = p.z - self.start.position_ned_m.z;
        let sz = ((dz.abs() - c.depth_band_m) / c.depth_blend_m).clamp(0.0, 1.0);
        let w_home = if dz > 0.0 {
            0.8 * c.heave_mps[0]
        } else {
            0.8 * c.heave_mps[1]
        };
        let mix = |a: f64, b: f64, t: f64| a + (b - a) * t;
        VelocitySetpoint {
            surge_mps: mix(raw.surge_mps, u_home, s),
            sway_mps: mix(raw.sway_mps, 0.0, s),
            heave_mps: mix(raw.heave_mps, w_home, sz),
            yaw_rate_radps: mix(raw.yaw_rate_radps, r_home, s),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stream_rng;
    use std::f64::consts::PI;

    fn run(seed: u64, n: usize) -> Vec<VelocitySetpoint> {
        let start = StartPose::default();
        let mut g = RandomSetpoints::new(
            RandomCourseConfig::default(),
            start,
            stream_rng(seed, 0, "random-course"),
        );
        (0..n)
            .map(|k| g.update(k as f64 * 0.5, &start.position_ned_m, 0.0))
            .collect()
    }

    #[test]
    fn same_seed_same_setpoints_and_changes_once_per_period() {
        let a = run(42, 600);
        let b = run(42, 600);
        let c = run(43, 600);
        assert_eq!(a, b);
        assert_ne!(a, c);
        // Samples every 0.5 s: pairs within one period are equal, consecutive periods differ.
        for k in 0..299 {
            assert_eq!(a[2 * k], a[2 * k + 1]);
            assert_ne!(a[2 * k + 1], a[2 * k + 2]);
        }
        // Skipping ahead draws the missed periods: same value at t = 10.2 s either way.
        let start = StartPose::default();
        let mut g = RandomSetpoints::new(
            RandomCourseConfig::default(),
            start,
            stream_rng(42, 0, "random-course"),
        );
        assert_eq!(g.update(10.2, &start.position_ned_m, 0.0), a[20]);
    }

    #[test]
    fn setpoints_stay_in_bounds_and_excite_every_axis() {
        let cfg = RandomCourseConfig::default();
        let a = run(7, 1200); // 600 periods
        type Axis = (fn(&VelocitySetpoint) -> f64, [f64; 2]);
        let axes: [Axis; 4] = [
            (|s| s.surge_mps, cfg.surge_mps),
            (|s| s.sway_mps, cfg.sway_mps),
            (|s| s.heave_mps, cfg.heave_mps),
            (|s| s.yaw_rate_radps, cfg.yaw_rate_radps),
        ];
        for (get, [lo, hi]) in axes {
            let v: Vec<f64> = a.iter().map(get).collect();
            assert!(v.iter().all(|x| (lo..=hi).contains(x)));
            let min = v.iter().copied().fold(f64::INFINITY, f64::min);
            let max = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            assert!(min < lo + 0.1 * (hi - lo) && max > hi - 0.1 * (hi - lo));
            let mean = v.iter().sum::<f64>() / v.len() as f64;
            let sd = (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / v.len() as f64).sqrt();
            // A uniform distribution has sd = range / sqrt(12) = 0.29 range.
            assert!(sd > 0.2 * (hi - lo), "sd {sd} for range [{lo}, {hi}]");
            // Both slow stretches (small changes) and jumps (large ones) occur.
            let steps: Vec<f64> = v
                .windows(4)
                .step_by(2)
                .map(|w| (w[2] - w[0]).abs())
                .collect();
            let small = steps.iter().filter(|d| **d < 0.1 * (hi - lo)).count();
            let large = steps.iter().filter(|d| **d > 0.4 * (hi - lo)).count();
            assert!(small > 60 && large > 30, "small {small} large {large}");
        }
        // Surge covers slow, cruise and fast speeds.
        let fast = a.iter().filter(|s| s.surge_mps > 0.7).count();
        let slow = a.iter().filter(|s| s.surge_mps.abs() < 0.2).count();
        assert!(fast > 100 && slow > 100, "fast {fast} slow {slow}");
    }

    #[test]
    fn far_from_home_the_setpoints_steer_back() {
        let start = StartPose::default();
        let cfg = RandomCourseConfig::default();
        let mut g = RandomSetpoints::new(cfg.clone(), start, stream_rng(1, 0, "random-course"));
        // 60 m north of the start (full homing beyond 50 m), 10 m too deep, heading east:
        // home is to the south, i.e. 90 deg clockwise.
        let far = Vector3::new(60.0, 0.0, 30.0);
        let sp = g.update(0.0, &far, PI / 2.0);
        assert!((sp.yaw_rate_radps - cfg.yaw_rate_radps[1]).abs() < 1e-12);
        assert!(sp.surge_mps.abs() < 1e-12);
        assert_eq!(sp.sway_mps, 0.0);
        assert!((sp.heave_mps - 0.8 * cfg.heave_mps[0]).abs() < 1e-12);
        // Facing home: full surge toward it and no turn.
        let sp = g.update(0.5, &far, PI);
        assert!((sp.surge_mps - 0.6).abs() < 1e-12 && sp.yaw_rate_radps.abs() < 1e-12);
        // Halfway into the blend (40 m out), half of each.
        let mid = Vector3::new(40.0, 0.0, 20.0);
        let sp = g.update(0.7, &mid, PI);
        let raw = *g.raw();
        assert!((sp.surge_mps - 0.5 * (raw.surge_mps + 0.6)).abs() < 1e-12);
        assert_eq!(sp.heave_mps, raw.heave_mps);
        // Near the start: the raw draw unchanged.
        assert_eq!(g.update(0.8, &start.position_ned_m, 0.3), raw);
        assert!(cfg.is_valid());
    }
}
