//! Reference paths: densely sampled polylines in NED, with arclength, nominal speed,
//! nearest-point search and the cross-track error used to score a run.

use nalgebra::{Vector2, Vector3};

/// Maximum spacing between consecutive samples of a built-in course, metres.
pub const SAMPLE_SPACING_M: f64 = 0.25;

/// A reference path: a polyline of NED points (metres; x north, y east, z down = depth)
/// with the nominal speed to fly at each point.
///
/// Arclength `s` is measured along the 3-D polyline from its first point (so a purely
/// vertical leg of a waypoint file still has length); cross-track error is horizontal.
#[derive(Debug, Clone, PartialEq)]
pub struct ReferencePath {
    points: Vec<Vector3<f64>>,
    s_m: Vec<f64>,
    speed_mps: Vec<f64>,
}

impl ReferencePath {
    /// Builds a path from NED points and the nominal speed at each point (m/s).
    ///
    /// Consecutive duplicate points (closer than 1 mm) are merged. Returns `None` when
    /// fewer than two distinct points remain, when the lengths differ, or when any value
    /// is not finite or a speed is not positive.
    pub fn new(points: Vec<Vector3<f64>>, speed_mps: Vec<f64>) -> Option<Self> {
        if points.len() != speed_mps.len() {
            return None;
        }
        let finite = points.iter().all(|p| p.iter().all(|c| c.is_finite()));
        let speeds_ok = speed_mps.iter().all(|v| v.is_finite() && *v > 0.0);
        if !finite || !speeds_ok {
            return None;
        }
        let mut kept_points: Vec<Vector3<f64>> = Vec::with_capacity(points.len());
        let mut kept_speeds = Vec::with_capacity(points.len());
        let mut s_m = Vec::with_capacity(points.len());
        for (p, v) in points.into_iter().zip(speed_mps) {
            match kept_points.last() {
                Some(last) if (p - last).norm() < 1e-3 => {}
                Some(last) => {
                    let s = s_m.last().copied().unwrap_or(0.0) + (p - last).norm();
                    kept_points.push(p);
                    kept_speeds.push(v);
                    s_m.push(s);
                }
                None => {
                    kept_points.push(p);
                    kept_speeds.push(v);
                    s_m.push(0.0);
                }
            }
        }
        if kept_points.len() < 2 {
            return None;
        }
        Some(Self {
            points: kept_points,
            s_m,
            speed_mps: kept_speeds,
        })
    }

    /// The polyline's points in NED, metres.
    pub fn points(&self) -> &[Vector3<f64>] {
        &self.points
    }

    /// Arclength of every point from the start of the path, metres (same length as `points`).
    pub fn arclength_m(&self) -> &[f64] {
        &self.s_m
    }

    /// Nominal speed at every point, m/s (same length as `points`).
    pub fn speeds_mps(&self) -> &[f64] {
        &self.speed_mps
    }

    /// Total length of the path, metres.
    pub fn length_m(&self) -> f64 {
        self.s_m.last().copied().unwrap_or(0.0)
    }

    /// First point of the path (NED, metres).
    pub fn start(&self) -> Vector3<f64> {
        self.points[0]
    }

    /// Last point of the path (NED, metres).
    pub fn end(&self) -> Vector3<f64> {
        self.points[self.points.len() - 1]
    }

    /// Time to fly the whole path at its nominal speeds, seconds.
    pub fn nominal_duration_s(&self) -> f64 {
        self.s_m
            .windows(2)
            .zip(&self.speed_mps)
            .map(|(w, v)| (w[1] - w[0]) / v)
            .sum()
    }

    /// Index `i` of the segment `points[i]..points[i + 1]` containing arclength `s_m`
    /// (clamped to the path).
    pub fn segment_index_at(&self, s_m: f64) -> usize {
        let n = self.points.len();
        // First index with s > s_m, minus one.
        let upper = self.s_m.partition_point(|&s| s <= s_m);
        upper.saturating_sub(1).min(n - 2)
    }

    /// Point at arclength `s_m` (clamped to `[0, length]`), linearly interpolated, NED metres.
    pub fn point_at(&self, s_m: f64) -> Vector3<f64> {
        let s = s_m.clamp(0.0, self.length_m());
        let i = self.segment_index_at(s);
        let ds = self.s_m[i + 1] - self.s_m[i];
        let f = if ds > 0.0 {
            (s - self.s_m[i]) / ds
        } else {
            0.0
        };
        self.points[i] + (self.points[i + 1] - self.points[i]) * f
    }

    /// Nominal speed at arclength `s_m`, m/s (the speed of the segment containing it).
    pub fn speed_at(&self, s_m: f64) -> f64 {
        self.speed_mps[self.segment_index_at(s_m)]
    }

    /// Horizontal direction of the segment containing arclength `s_m`, radians from north
    /// (clockwise positive). `None` for a purely vertical segment.
    pub fn heading_at(&self, s_m: f64) -> Option<f64> {
        let i = self.segment_index_at(s_m);
        let d = self.points[i + 1] - self.points[i];
        (d.xy().norm() > 1e-9).then(|| d.y.atan2(d.x))
    }

    /// Point of the path nearest to `point` (3-D distance) among the segments overlapping the
    /// arclength window `[s_lo_m, s_hi_m]`; returns `(arclength, distance)` in metres.
    pub fn nearest_in_window(&self, point: &Vector3<f64>, s_lo_m: f64, s_hi_m: f64) -> (f64, f64) {
        let lo = self.segment_index_at(s_lo_m);
        let hi = self.segment_index_at(s_hi_m);
        let mut best = (self.s_m[lo], f64::INFINITY);
        for i in lo..=hi {
            let a = self.points[i];
            let b = self.points[i + 1];
            let (f, d) = project_on_segment(&a, &b, point);
            if d < best.1 {
                best = (self.s_m[i] + f * (self.s_m[i + 1] - self.s_m[i]), d);
            }
        }
        best
    }

    /// Horizontal distance from `point` to the nearest segment of the whole path, metres.
    pub fn cross_track_error_m(&self, point: &Vector3<f64>) -> f64 {
        cross_track_error_m(&self.points, point)
    }
}

/// Projection of `p` onto segment `a..b` in 3-D: `(fraction along the segment in [0, 1], distance)`.
fn project_on_segment(a: &Vector3<f64>, b: &Vector3<f64>, p: &Vector3<f64>) -> (f64, f64) {
    let ab = b - a;
    let len2 = ab.norm_squared();
    let f = if len2 > 0.0 {
        ((p - a).dot(&ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (f, (a + ab * f - p).norm())
}

/// Horizontal distance from `point` to a 2-D segment `a..b`, metres.
fn horizontal_distance_to_segment(a: Vector2<f64>, b: Vector2<f64>, p: Vector2<f64>) -> f64 {
    let ab = b - a;
    let len2 = ab.norm_squared();
    let f = if len2 > 0.0 {
        ((p - a).dot(&ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (a + ab * f - p).norm()
}

/// Cross-track error: horizontal distance (metres, north/east only) from `point` to the
/// nearest segment of the polyline `path` (NED points, metres).
///
/// A one-point path gives the horizontal distance to that point; an empty path gives
/// `f64::INFINITY`.
pub fn cross_track_error_m(path: &[Vector3<f64>], point: &Vector3<f64>) -> f64 {
    let p = point.xy();
    match path {
        [] => f64::INFINITY,
        [only] => (only.xy() - p).norm(),
        _ => path
            .windows(2)
            .map(|w| horizontal_distance_to_segment(w[0].xy(), w[1].xy(), p))
            .fold(f64::INFINITY, f64::min),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn v(x: f64, y: f64, z: f64) -> Vector3<f64> {
        Vector3::new(x, y, z)
    }

    #[test]
    fn cross_track_error_matches_hand_computed_values() {
        // An L: north 10 m, then east 10 m, at 20 m depth.
        let path = [v(0.0, 0.0, 20.0), v(10.0, 0.0, 20.0), v(10.0, 10.0, 20.0)];
        // Beside the first leg, 3 m to the west: 3 m (depth ignored).
        assert!((cross_track_error_m(&path, &v(5.0, -3.0, 25.0)) - 3.0).abs() < 1e-12);
        // Inside the corner at (7, 4): 3 m from the second leg, 4 m from the first -> 3 m.
        assert!((cross_track_error_m(&path, &v(7.0, 4.0, 20.0)) - 3.0).abs() < 1e-12);
        // Outside the corner at (13, -4): nearest is the vertex, 5 m away (3-4-5).
        assert!((cross_track_error_m(&path, &v(13.0, -4.0, 20.0)) - 5.0).abs() < 1e-12);
        // Before the start at (-6, 8): 10 m to the first point.
        assert!((cross_track_error_m(&path, &v(-6.0, 8.0, 20.0)) - 10.0).abs() < 1e-12);
        // On the path: zero.
        assert!(cross_track_error_m(&path, &v(10.0, 2.5, 0.0)).abs() < 1e-12);
        // A diagonal segment: distance from (0, 2) to the line y = x is sqrt(2).
        let diag = [v(0.0, 0.0, 0.0), v(10.0, 10.0, 0.0)];
        let e = cross_track_error_m(&diag, &v(0.0, 2.0, 0.0));
        assert!((e - 2f64.sqrt()).abs() < 1e-12);
        // Degenerate paths.
        assert_eq!(cross_track_error_m(&[], &v(0.0, 0.0, 0.0)), f64::INFINITY);
        let one = [v(1.0, 1.0, 5.0)];
        assert!((cross_track_error_m(&one, &v(4.0, 5.0, 0.0)) - 5.0).abs() < 1e-12);
    }

    #[test]
    fn reference_path_arclength_interpolation_and_nearest() {
        let path = ReferencePath::new(
            vec![
                v(0.0, 0.0, 20.0),
                v(0.0, 0.0, 20.0), // duplicate, merged
                v(10.0, 0.0, 20.0),
                v(10.0, 10.0, 24.0),
            ],
            vec![0.5, 0.5, 0.5, 1.0],
        )
        .unwrap();
        assert_eq!(path.points().len(), 3);
        let l2 = (100.0f64 + 16.0).sqrt();
        assert!((path.length_m() - (10.0 + l2)).abs() < 1e-12);
        assert!((path.nominal_duration_s() - (10.0 / 0.5 + l2 / 0.5)).abs() < 1e-9);
        let p = path.point_at(5.0);
        assert!((p - v(5.0, 0.0, 20.0)).norm() < 1e-12);
        let p = path.point_at(10.0 + l2 / 2.0);
        assert!((p - v(10.0, 5.0, 22.0)).norm() < 1e-12);
        assert_eq!(path.point_at(1e6), path.end());
        assert_eq!(path.point_at(-3.0), path.start());
        assert!((path.heading_at(2.0).unwrap() - 0.0).abs() < 1e-12);
        assert!((path.heading_at(12.0).unwrap() - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        let (s, d) = path.nearest_in_window(&v(4.0, 1.0, 20.0), 0.0, 5.0);
        assert!((s - 4.0).abs() < 1e-12 && (d - 1.0).abs() < 1e-12);
        // Window restricts the search: only the first 3 m are candidates.
        let (s, _) = path.nearest_in_window(&v(10.0, 9.0, 24.0), 0.0, 3.0);
        assert!(s <= 10.0 + 1e-12);
        assert!(ReferencePath::new(vec![v(0.0, 0.0, 0.0)], vec![1.0]).is_none());
        assert!(
            ReferencePath::new(vec![v(0.0, 0.0, 0.0), v(1.0, 0.0, 0.0)], vec![1.0, 0.0]).is_none()
        );
        assert!(
            ReferencePath::new(
                vec![v(0.0, 0.0, 0.0), v(f64::NAN, 0.0, 0.0)],
                vec![1.0, 1.0]
            )
            .is_none()
        );
    }
}
