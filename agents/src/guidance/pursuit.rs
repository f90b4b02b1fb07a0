//! Pure pursuit on a reference path (thesis section 3.3, eqs. 52-53).
//!
//! Each step the vehicle's progress along the path is found (nearest point within a window
//! around the previous progress, so a path that passes near itself is not short-cut), the
//! look-ahead ("carrot") point is taken `lookahead_m` further along the path, and the arc
//! through the vehicle tangent to its heading and through the carrot has curvature
//! `K = 2 sin(alpha) / L` (eq. 52), with `alpha` the angle from the vehicle's heading to the
//! carrot and `L` the distance to it. The thesis steers a car-like model with
//! `delta = atan(K L)` (eq. 53); an ROV turns on the spot, so the command here is the yaw
//! rate `r = U K` that flies that arc at the forward speed `U`.
//!
//! The desired surge speed follows a speed profile computed once from the path: the nominal
//! speed, limited in turns by a lateral acceleration and a yaw rate bound, with a
//! deceleration ramp before slow sections and at the end of the path.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::path::{ReferencePath, cross_track_error_m};
use super::pid::wrap_angle_rad;

/// Settings of the pure pursuit guidance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PursuitConfig {
    /// Look-ahead distance along the path, metres (about 1.5 vehicle lengths for RexROV;
    /// the thesis' 1 m is shorter than the vehicle).
    pub lookahead_m: f64,
    /// Largest commanded yaw rate, rad/s.
    pub max_yaw_rate_radps: f64,
    /// Largest lateral acceleration `U^2 / R` planned in turns, m/s^2.
    pub max_lateral_accel_mps2: f64,
    /// Deceleration planned before slow sections, m/s^2.
    pub max_decel_mps2: f64,
    /// Speed floor of the profile (turns and the end of the path), m/s.
    pub min_speed_mps: f64,
    /// Smallest forward speed used to turn the curvature into a yaw rate, m/s (so a vehicle
    /// at rest still turns toward the path).
    pub turn_speed_floor_mps: f64,
    /// The course is finished when the progress is this close to the path's end, metres.
    pub finish_tolerance_m: f64,
    /// How far back from the previous progress the nearest-point search looks, metres.
    pub search_back_m: f64,
    /// How far ahead of the previous progress the nearest-point search looks, metres.
    pub search_ahead_m: f64,
}

impl Default for PursuitConfig {
    fn default() -> Self {
        Self {
            lookahead_m: 4.0,
            max_yaw_rate_radps: 0.3,
            max_lateral_accel_mps2: 0.1,
            max_decel_mps2: 0.05,
            min_speed_mps: 0.25,
            turn_speed_floor_mps: 0.3,
            finish_tolerance_m: 1.0,
            search_back_m: 2.0,
            search_ahead_m: 15.0,
        }
    }
}

/// Curvature of the pure-pursuit arc, 1/m (eq. 52): `2 sin(alpha) / distance`, with `alpha`
/// (radians, positive = target to starboard) the bearing of the target relative to the
/// heading and `distance_m` the distance to it. Positive curvature turns clockwise.
pub fn pure_pursuit_curvature(alpha_rad: f64, distance_m: f64) -> f64 {
    2.0 * alpha_rad.sin() / distance_m
}

/// What the guidance wants at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PursuitCommand {
    /// Bearing from the vehicle to the look-ahead point, radians from north (clockwise).
    pub heading_rad: f64,
    /// Angle from the vehicle's heading to the look-ahead point, radians in (-pi, pi].
    pub alpha_rad: f64,
    /// Pure-pursuit curvature (positive clockwise), 1/m.
    pub curvature_1pm: f64,
    /// Desired yaw rate (positive clockwise), rad/s.
    pub yaw_rate_radps: f64,
    /// Desired surge speed, m/s.
    pub surge_mps: f64,
    /// Desired depth: the path's depth at the progress point, metres.
    pub depth_m: f64,
    /// Feed-forward heave speed (positive down) to follow the path's slope at the planned
    /// speed, m/s.
    pub heave_feedforward_mps: f64,
    /// The look-ahead point in NED, metres.
    pub lookahead_ned_m: Vector3<f64>,
    /// Progress along the path (arclength of the nearest point), metres.
    pub progress_m: f64,
    /// Horizontal distance to the path near the current progress, metres.
    pub cross_track_m: f64,
}

/// Pure pursuit state for one vehicle on one path.
#[derive(Debug, Clone)]
pub struct PurePursuit {
    path: ReferencePath,
    config: PursuitConfig,
    speed_profile: Vec<f64>,
    progress_m: f64,
    finished: bool,
}

impl PurePursuit {
    /// Starts at the beginning of `path`.
    pub fn new(path: ReferencePath, config: PursuitConfig) -> Self {
        let speed_profile = speed_profile(&path, &config);
        Self {
            path,
            config,
            speed_profile,
            progress_m: 0.0,
            finished: false,
        }
    }

    /// The path being followed.
    pub fn path(&self) -> &ReferencePath {
        &self.path
    }

    /// The planned speed at every path point, m/s.
    pub fn speed_profile(&self) -> &[f64] {
        &self.speed_profile
    }

    /// Planned speed at arclength `s_m`, m/s (linear between path points).
    pub fn planned_speed_at(&self, s_m: f64) -> f64 {
        let s_all = self.path.arclength_m();
        let s = s_m.clamp(0.0, self.path.length_m());
        let i = self.path.segment_index_at(s);
        let f = ((s - s_all[i]) / (s_all[i + 1] - s_all[i])).clamp(0.0, 1.0);
        self.speed_profile[i] + f * (self.speed_profile[i + 1] - self.speed_profile[i])
    }

    /// Progress along the path, metres.
    pub fn progress_m(&self) -> f64 {
        self.progress_m
    }

    /// True once the vehicle has reached the end of the path (latched).
    pub fn finished(&self) -> bool {
        self.finished
    }

    /// One guidance step for a vehicle at `position_ned_m` (metres) heading `yaw_rad` and
    /// moving forward at `forward_speed_mps`.
    pub fn update(
        &mut self,
        position_ned_m: &Vector3<f64>,
        yaw_rad: f64,
        forward_speed_mps: f64,
    ) -> PursuitCommand {
        let c = &self.config;
        let length = self.path.length_m();
        let lo = (self.progress_m - c.search_back_m).max(0.0);
        let hi = (self.progress_m + c.search_ahead_m).min(length);
        let (s_near, _) = self.path.nearest_in_window(position_ned_m, lo, hi);
        if s_near.is_finite() {
            self.progress_m = s_near;
        }
        if self.progress_m >= length - c.finish_tolerance_m {
            self.finished = true;
        }
        let (i_lo, i_hi) = (
            self.path.segment_index_at(lo),
            self.path.segment_index_at(hi),
        );
        let cross_track_m =
            cross_track_error_m(&self.path.points()[i_lo..=i_hi + 1], position_ned_m);

        let s_carrot = (self.progress_m + c.lookahead_m).min(length);
        let carrot = self.path.point_at(s_carrot);
        let to = (carrot - position_ned_m).xy();
        let distance = to.norm();
        let heading_rad = if distance > 1e-6 {
            to.y.atan2(to.x)
        } else {
            self.path.heading_at(s_carrot).unwrap_or(yaw_rad)
        };
        let alpha = wrap_angle_rad(heading_rad - yaw_rad);
        let d = distance.max(1.0);
        // Behind the vehicle, sin(alpha) shrinks again: turn at the largest curvature instead.
        let curvature = if alpha.abs() > std::f64::consts::FRAC_PI_2 {
            alpha.signum() * 2.0 / d
        } else {
            pure_pursuit_curvature(alpha, d)
        };
        let u_turn = forward_speed_mps.max(c.turn_speed_floor_mps);
        let yaw_rate = (u_turn * curvature).clamp(-c.max_yaw_rate_radps, c.max_yaw_rate_radps);
        // Speed along the (3-D) path: the slower of here and one look-ahead on, so the vehicle
        // slows before a turn begins; split into its horizontal part (surge) and vertical
        // part (heave feed-forward) by the local slope.
        let planned = if self.finished {
            0.0
        } else {
            self.planned_speed_at(self.progress_m)
                .min(self.planned_speed_at(self.progress_m + c.lookahead_m))
        };
        let i = self.path.segment_index_at(self.progress_m);
        let seg = self.path.points()[i + 1] - self.path.points()[i];
        let seg_len = seg.norm().max(f64::MIN_POSITIVE);
        let (dh_ds, dz_ds) = (seg.xy().norm() / seg_len, seg.z / seg_len);
        let surge = planned * dh_ds * alpha.cos().max(0.0);
        let heave_ff = planned * dz_ds;
        let depth_m = self.path.point_at(self.progress_m).z;
        PursuitCommand {
            heading_rad,
            alpha_rad: alpha,
            curvature_1pm: curvature,
            yaw_rate_radps: yaw_rate,
            surge_mps: surge,
            depth_m,
            heave_feedforward_mps: heave_ff,
            lookahead_ned_m: carrot,
            progress_m: self.progress_m,
            cross_track_m,
        }
    }
}

/// Speed profile: nominal speed limited by `sqrt(a_lat / K)` and `r_max / K` where `K` is the
/// path's curvature averaged over one look-ahead distance, a floor of `min_speed_mps`, a
/// stop-approach to `min_speed_mps` at the end, and a backward pass so that no planned
/// deceleration exceeds `max_decel_mps2`.
fn speed_profile(path: &ReferencePath, c: &PursuitConfig) -> Vec<f64> {
    let s = path.arclength_m();
    let n = s.len();
    let length = path.length_m();
    let half = (c.lookahead_m / 2.0).max(1.0);
    let mut v: Vec<f64> = (0..n)
        .map(|i| {
            let nominal = path.speeds_mps()[i.min(n - 2)];
            let (a, b) = ((s[i] - half).max(0.0), (s[i] + half).min(length));
            let turn = match (path.heading_at(a), path.heading_at(b)) {
                (Some(ha), Some(hb)) if b > a => wrap_angle_rad(hb - ha).abs() / (b - a),
                _ => 0.0,
            };
            let limit = if turn > 1e-9 {
                (c.max_lateral_accel_mps2 / turn)
                    .sqrt()
                    .min(c.max_yaw_rate_radps / turn)
            } else {
                f64::INFINITY
            };
            nominal.min(limit.max(c.min_speed_mps))
        })
        .collect();
    v[n - 1] = v[n - 1].min(c.min_speed_mps);
    for i in (0..n - 1).rev() {
        let reachable = (v[i + 1].powi(2) + 2.0 * c.max_decel_mps2 * (s[i + 1] - s[i])).sqrt();
        v[i] = v[i].min(reachable);
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::guidance::course::{Course, CourseOptions, CourseSpec, StartPose};
    use std::f64::consts::PI;

    fn straight_north() -> ReferencePath {
        let pts: Vec<Vector3<f64>> = (0..=400)
            .map(|k| Vector3::new(k as f64 * 0.25, 0.0, 20.0))
            .collect();
        let n = pts.len();
        ReferencePath::new(pts, vec![0.8; n]).unwrap()
    }

    #[test]
    fn curvature_formula() {
        assert!((pure_pursuit_curvature(PI / 6.0, 4.0) - 0.25).abs() < 1e-12);
        assert!((pure_pursuit_curvature(-PI / 2.0, 2.0) + 1.0).abs() < 1e-12);
        assert_eq!(pure_pursuit_curvature(0.0, 4.0), 0.0);
    }

    #[test]
    fn on_the_line_heading_straight() {
        let mut pp = PurePursuit::new(straight_north(), PursuitConfig::default());
        let cmd = pp.update(&Vector3::new(10.0, 0.0, 20.0), 0.0, 0.8);
        assert!((cmd.progress_m - 10.0).abs() < 1e-9);
        assert!((cmd.lookahead_ned_m - Vector3::new(14.0, 0.0, 20.0)).norm() < 1e-9);
        assert_eq!(cmd.heading_rad, 0.0);
        assert_eq!(cmd.yaw_rate_radps, 0.0);
        assert!((cmd.surge_mps - 0.8).abs() < 1e-12);
        assert_eq!(cmd.depth_m, 20.0);
        assert_eq!(cmd.cross_track_m, 0.0);
        assert!(!pp.finished());
    }

    #[test]
    fn offset_to_port_turns_to_starboard_by_hand_computed_amounts() {
        let mut pp = PurePursuit::new(straight_north(), PursuitConfig::default());
        // 3 m west of the line at 10 m, heading north, at 0.5 m/s: the carrot (14, 0) is
        // at (4, 3) from us, 5 m away, bearing atan(3/4) = 36.87 deg.
        let cmd = pp.update(&Vector3::new(10.0, -3.0, 21.0), 0.0, 0.5);
        let bearing = 3f64.atan2(4.0);
        assert!((cmd.heading_rad - bearing).abs() < 1e-9);
        assert!((cmd.alpha_rad - bearing).abs() < 1e-9);
        // K = 2 sin(alpha) / L = 2 * 0.6 / 5 = 0.24 1/m; r = U K = 0.12 rad/s.
        assert!((cmd.curvature_1pm - 0.24).abs() < 1e-9);
        assert!((cmd.yaw_rate_radps - 0.12).abs() < 1e-9);
        // Surge scaled by cos(alpha) = 0.8.
        assert!((cmd.surge_mps - 0.64).abs() < 1e-9);
        assert!((cmd.cross_track_m - 3.0).abs() < 1e-9);
        // Mirror image: to starboard of the line, already heading 20 deg to port, at rest
        // (turn speed floor 0.3 m/s).
        let mut pp = PurePursuit::new(straight_north(), PursuitConfig::default());
        let cmd = pp.update(&Vector3::new(10.0, 3.0, 20.0), -20f64.to_radians(), 0.0);
        let alpha = -bearing + 20f64.to_radians();
        assert!((cmd.alpha_rad - alpha).abs() < 1e-9);
        assert!((cmd.yaw_rate_radps - 0.3 * 2.0 * alpha.sin() / 5.0).abs() < 1e-9);
    }

    #[test]
    fn facing_backwards_turns_in_place_at_full_curvature() {
        let mut pp = PurePursuit::new(straight_north(), PursuitConfig::default());
        let cmd = pp.update(&Vector3::new(10.0, 0.0, 20.0), PI, 0.0);
        assert!((cmd.alpha_rad.abs() - PI).abs() < 1e-9);
        assert_eq!(cmd.surge_mps, 0.0);
        assert!((cmd.yaw_rate_radps.abs() - 0.3 * 2.0 / 4.0).abs() < 1e-9);
        // Heading east, with the carrot 4 m north: alpha = -90 deg -> turn port hard.
        let cmd = pp.update(&Vector3::new(10.0, 0.0, 20.0), PI / 2.0, 0.2);
        assert!((cmd.alpha_rad + PI / 2.0).abs() < 1e-9);
        assert!(cmd.surge_mps.abs() < 1e-9);
        assert!((cmd.yaw_rate_radps + 0.15).abs() < 1e-9);
        // Yaw rate bound.
        let cfg = PursuitConfig {
            max_yaw_rate_radps: 0.1,
            ..Default::default()
        };
        let mut pp = PurePursuit::new(straight_north(), cfg);
        let cmd = pp.update(&Vector3::new(10.0, 0.0, 20.0), PI / 2.0, 1.0);
        assert_eq!(cmd.yaw_rate_radps, -0.1);
    }

    #[test]
    fn sloped_and_vertical_legs_split_the_speed() {
        // 40 m north descending 30 m (3-4-5: 50 m long), then straight down 10 m.
        let pts = vec![
            Vector3::new(0.0, 0.0, 20.0),
            Vector3::new(40.0, 0.0, 50.0),
            Vector3::new(40.0, 0.0, 60.0),
        ];
        let path = ReferencePath::new(pts, vec![0.5; 3]).unwrap();
        let mut pp = PurePursuit::new(path, PursuitConfig::default());
        let cmd = pp.update(&Vector3::new(8.0, 0.0, 26.0), 0.0, 0.4);
        assert!((cmd.progress_m - 10.0).abs() < 1e-9);
        assert!((cmd.depth_m - 26.0).abs() < 1e-9);
        assert!((cmd.surge_mps - 0.5 * 0.8).abs() < 1e-9);
        assert!((cmd.heave_feedforward_mps - 0.5 * 0.6).abs() < 1e-9);
        // On the vertical leg: no surge, descend at the planned speed (here already the
        // stop-approach ramp of the last metres, taken one look-ahead on).
        for z in [30.0, 40.0, 50.0] {
            pp.update(&pp.path().point_at(z), 0.0, 0.4);
        }
        let cmd = pp.update(&Vector3::new(40.0, 0.0, 55.0), 0.0, 0.0);
        assert!((cmd.progress_m - 55.0).abs() < 1e-9, "{}", cmd.progress_m);
        assert!(cmd.surge_mps.abs() < 1e-12);
        assert!((cmd.heave_feedforward_mps - pp.planned_speed_at(59.0)).abs() < 1e-9);
        assert_eq!(cmd.yaw_rate_radps, 0.0);
    }

    #[test]
    fn finishes_at_the_end_and_stops() {
        let mut pp = PurePursuit::new(straight_north(), PursuitConfig::default());
        for k in 0..=99 {
            let cmd = pp.update(&Vector3::new(k as f64, 0.0, 20.0), 0.0, 0.8);
            assert_eq!(pp.finished(), k >= 99, "at {k} m");
            if k == 97 {
                assert!((cmd.lookahead_ned_m.x - 100.0).abs() < 1e-9);
            }
        }
        let cmd = pp.update(&Vector3::new(100.5, 0.0, 20.0), 0.0, 0.8);
        assert!(pp.finished());
        assert_eq!(cmd.surge_mps, 0.0);
    }

    #[test]
    fn progress_search_is_windowed() {
        // A hairpin: north 20 m, then back south 2 m to the east. From the start, a vehicle
        // near the return leg must not jump to it.
        let mut pts = vec![];
        for k in 0..=80 {
            pts.push(Vector3::new(k as f64 * 0.25, 0.0, 20.0));
        }
        for k in 0..=80 {
            pts.push(Vector3::new(20.0 - k as f64 * 0.25, 2.0, 20.0));
        }
        let n = pts.len();
        let path = ReferencePath::new(pts, vec![0.5; n]).unwrap();
        let mut pp = PurePursuit::new(path, PursuitConfig::default());
        let cmd = pp.update(&Vector3::new(1.0, 1.8, 20.0), 0.0, 0.5);
        assert!((cmd.progress_m - 1.0).abs() < 1e-9, "{}", cmd.progress_m);
        assert!((cmd.cross_track_m - 1.8).abs() < 1e-9);
    }

    #[test]
    fn speed_profile_slows_for_the_sharp_turn_of_be1() {
        let course = Course::new(
            &CourseSpec::Be1,
            StartPose::default(),
            &CourseOptions::default(),
        )
        .unwrap();
        let path = course.reference_path().unwrap().clone();
        let pp = PurePursuit::new(path, PursuitConfig::default());
        // Sharp turn (R 4 m) starts at 80 + 23.56 + 50 = 153.56 m, lasts 9.42 m.
        let s0 = 80.0 + 15.0 * PI / 2.0 + 50.0;
        // In the turn: sqrt(a_lat R) = sqrt(0.1 * 4) = 0.632 m/s, a little less because
        // the curvature is averaged over +-2 m of a 9.4 m arc sampled in 0.25 m chords.
        let mid = pp.planned_speed_at(s0 + 4.7);
        assert!(mid < (0.1f64 * 4.0).sqrt() && mid > 0.6, "{mid}");
        // Decelerating at 0.05 m/s^2 beforehand, cruising on the straights.
        let at_entry = pp.planned_speed_at(s0);
        assert!(at_entry < 0.8 && at_entry > mid, "{at_entry}");
        assert!((pp.planned_speed_at(s0 - 3.0) - 0.8).abs() < 1e-12);
        assert!((pp.planned_speed_at(120.0) - 0.8).abs() < 1e-12);
        assert!((pp.planned_speed_at(40.0) - 0.8).abs() < 1e-12);
        // The R 15 m turn is flown at full speed (sqrt(0.1 * 15) = 1.22 > 0.8).
        assert!((pp.planned_speed_at(80.0 + 11.8) - 0.8).abs() < 1e-12);
        // Stop approach at the end.
        assert!((pp.planned_speed_at(1e9) - 0.25).abs() < 1e-12);
        let l = pp.path().length_m();
        // sqrt(0.25^2 + 2 * 0.05 * 1) = 0.403 m/s one metre before the end.
        assert!((pp.planned_speed_at(l - 1.0) - 0.403).abs() < 0.002);
    }
}
