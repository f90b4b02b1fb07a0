//! Test courses: the thesis' behaviour evaluations BE1-BE3 with concrete geometry, the
//! `random` identification course and user waypoint files.
//!
//! Built-in path courses are defined in a local frame attached to the start pose
//! (forward along the start heading, starboard to its right), made of straight lines and
//! constant-radius arcs, and sampled every [`SAMPLE_SPACING_M`] into a [`ReferencePath`] in
//! NED at the start depth. The geometry (sized for the 2.6 m RexROV at 0.5-1.0 m/s; about
//! 300 s at the default 0.8 m/s) is:
//!
//! | course | segments (R = radius, + = clockwise / starboard turn) | length | at 0.8 m/s |
//! |---|---|---|---|
//! | BE1 | line 80 m, arc R 15 m +90 deg, line 50 m, arc R 4 m +135 deg (sharp), line 80 m | 243.0 m | 303.7 s |
//! | BE2 | line 10 m, arc R 10 m +60 deg, 10 arcs R 10 m of 120 deg alternating -/+, arc -60 deg, line 10 m | 250.4 m | 313.0 s |
//! | BE3 | line 20, arc R 8 +90, line 60, arc R 8 -90, line 30, arc R 8 -90, line 60, arc R 8 +90, line 20 | 240.3 m | 300.3 s |
//!
//! (Flown durations are 4-6 % longer: start from rest, slowing for the sharp turn, stopping.)
//!
//! BE2 is a sinusoid of 10 m peak-to-peak amplitude and 34.6 m wavelength. BE3 is a U
//! (arms 60 m, bottom 30 m) entered and left along rails parallel to its bottom, so it has
//! two clockwise and two counter-clockwise curves of equal radius and straightaways along
//! both horizontal axes.

use std::f64::consts::PI;
use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};

use super::path::{ReferencePath, SAMPLE_SPACING_M};
use super::random::RandomCourseConfig;
use super::waypoints::{Waypoint, WaypointError, load_waypoints};

/// Default cruising speed of the built-in path courses, m/s.
pub const DEFAULT_COURSE_SPEED_MPS: f64 = 0.8;
/// Default start depth, metres.
pub const DEFAULT_START_DEPTH_M: f64 = 20.0;
/// Highest accepted course or waypoint speed, m/s (RexROV tops out near 1.5 m/s).
pub const MAX_COURSE_SPEED_MPS: f64 = 2.0;

/// Where and how a vehicle starts a course: the course is laid out relative to this pose.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StartPose {
    /// Start position in NED (north, east, depth), metres.
    pub position_ned_m: Vector3<f64>,
    /// Start heading from north, clockwise positive, radians.
    pub yaw_rad: f64,
}

impl Default for StartPose {
    /// At the NED origin, 20 m deep, heading north.
    fn default() -> Self {
        Self {
            position_ned_m: Vector3::new(0.0, 0.0, DEFAULT_START_DEPTH_M),
            yaw_rad: 0.0,
        }
    }
}

impl StartPose {
    /// A start pose at `north_m`, `east_m`, `depth_m` (metres) heading `yaw_rad` (radians).
    pub fn new(north_m: f64, east_m: f64, depth_m: f64, yaw_rad: f64) -> Self {
        Self {
            position_ned_m: Vector3::new(north_m, east_m, depth_m),
            yaw_rad,
        }
    }

    /// Maps a local course point (forward, starboard) in metres to NED at the start depth.
    pub fn local_to_ned(&self, local_m: Vector2<f64>) -> Vector3<f64> {
        let (s, c) = self.yaw_rad.sin_cos();
        Vector3::new(
            self.position_ned_m.x + c * local_m.x - s * local_m.y,
            self.position_ned_m.y + s * local_m.x + c * local_m.y,
            self.position_ned_m.z,
        )
    }
}

/// One piece of a built-in course, in the course's local frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Segment {
    /// Straight line of `length_m` metres.
    Line {
        /// Length, metres.
        length_m: f64,
    },
    /// Constant-radius arc.
    Arc {
        /// Radius, metres (positive).
        radius_m: f64,
        /// Heading change, radians: positive turns clockwise seen from above (to starboard),
        /// negative counter-clockwise (to port).
        turn_rad: f64,
    },
}

impl Segment {
    /// Length along the segment, metres.
    pub fn length_m(&self) -> f64 {
        match *self {
            Segment::Line { length_m } => length_m,
            Segment::Arc { radius_m, turn_rad } => radius_m * turn_rad.abs(),
        }
    }

    /// Signed curvature, 1/m (positive = clockwise turn, 0 for a line).
    pub fn curvature_1pm(&self) -> f64 {
        match *self {
            Segment::Line { .. } => 0.0,
            Segment::Arc { radius_m, turn_rad } => turn_rad.signum() / radius_m,
        }
    }
}

/// Samples `segments` in the local frame (forward, starboard) starting at the origin with
/// heading 0, at most `spacing_m` apart. Returns the points including the first.
pub fn sample_segments(segments: &[Segment], spacing_m: f64) -> Vec<Vector2<f64>> {
    let mut p = Vector2::zeros();
    let mut heading: f64 = 0.0;
    let mut out = vec![p];
    for seg in segments {
        let n = (seg.length_m() / spacing_m).ceil().max(1.0) as usize;
        match *seg {
            Segment::Line { length_m } => {
                let dir = Vector2::new(heading.cos(), heading.sin());
                for k in 1..=n {
                    out.push(p + dir * (length_m * k as f64 / n as f64));
                }
                p += dir * length_m;
            }
            Segment::Arc { radius_m, turn_rad } => {
                let sign = turn_rad.signum();
                // Starboard normal of the current heading; the centre lies on the turn side.
                let normal = |h: f64| Vector2::new(-h.sin(), h.cos());
                let centre = p + normal(heading) * (sign * radius_m);
                for k in 1..=n {
                    let h = heading + turn_rad * k as f64 / n as f64;
                    out.push(centre - normal(h) * (sign * radius_m));
                }
                heading += turn_rad;
                p = centre - normal(heading) * (sign * radius_m);
            }
        }
    }
    out
}

/// Segments of BE1: straight, fixed-radius turn, straight, sharp turn, straight.
pub fn be1_segments() -> Vec<Segment> {
    vec![
        Segment::Line { length_m: 80.0 },
        Segment::Arc {
            radius_m: 15.0,
            turn_rad: PI / 2.0,
        },
        Segment::Line { length_m: 50.0 },
        Segment::Arc {
            radius_m: 4.0,
            turn_rad: 0.75 * PI,
        },
        Segment::Line { length_m: 80.0 },
    ]
}

/// Segments of BE2: a sinusoid of 10 m-radius arcs alternating clockwise and
/// counter-clockwise, with 10 m lead-in and lead-out lines.
pub fn be2_segments() -> Vec<Segment> {
    let radius_m = 10.0;
    let half = PI / 3.0; // 60 deg: the heading swings between +60 and -60 deg
    let mut segs = vec![
        Segment::Line { length_m: 10.0 },
        Segment::Arc {
            radius_m,
            turn_rad: half,
        },
    ];
    let mut sign = -1.0;
    for _ in 0..10 {
        segs.push(Segment::Arc {
            radius_m,
            turn_rad: sign * 2.0 * half,
        });
        sign = -sign;
    }
    segs.push(Segment::Arc {
        radius_m,
        turn_rad: sign * half,
    });
    segs.push(Segment::Line { length_m: 10.0 });
    segs
}

/// Segments of BE3: a U with 60 m arms and a 30 m bottom, entered and left along 20 m
/// rails, joined by 8 m-radius quarter turns (two clockwise, two counter-clockwise).
pub fn be3_segments() -> Vec<Segment> {
    let q = |sign: f64| Segment::Arc {
        radius_m: 8.0,
        turn_rad: sign * PI / 2.0,
    };
    vec![
        Segment::Line { length_m: 20.0 },
        q(1.0),
        Segment::Line { length_m: 60.0 },
        q(-1.0),
        Segment::Line { length_m: 30.0 },
        q(-1.0),
        Segment::Line { length_m: 60.0 },
        q(1.0),
        Segment::Line { length_m: 20.0 },
    ]
}

/// Which course to fly, as named on the command line or in a configuration file.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum CourseSpec {
    /// Behaviour evaluation 1 (`be1`).
    Be1,
    /// Behaviour evaluation 2 (`be2`).
    Be2,
    /// Behaviour evaluation 3 (`be3`).
    Be3,
    /// Random body-velocity set points (`random`).
    Random,
    /// A waypoint file (`.csv` or `.toml`).
    Waypoints(PathBuf),
}

impl FromStr for CourseSpec {
    type Err = CourseError;

    /// `be1`, `be2`, `be3`, `random` (any case), or a path ending in `.csv` or `.toml`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let t = s.trim();
        match t.to_ascii_lowercase().as_str() {
            "be1" => Ok(Self::Be1),
            "be2" => Ok(Self::Be2),
            "be3" => Ok(Self::Be3),
            "random" => Ok(Self::Random),
            lower if lower.ends_with(".csv") || lower.ends_with(".toml") => {
                Ok(Self::Waypoints(PathBuf::from(t)))
            }
            _ => Err(CourseError::UnknownCourse(t.to_owned())),
        }
    }
}

impl TryFrom<String> for CourseSpec {
    type Error = CourseError;
    fn try_from(s: String) -> Result<Self, Self::Error> {
        s.parse()
    }
}

impl From<CourseSpec> for String {
    fn from(c: CourseSpec) -> String {
        c.to_string()
    }
}

impl fmt::Display for CourseSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Be1 => f.write_str("be1"),
            Self::Be2 => f.write_str("be2"),
            Self::Be3 => f.write_str("be3"),
            Self::Random => f.write_str("random"),
            Self::Waypoints(p) => write!(f, "{}", p.display()),
        }
    }
}

/// Why a course could not be built.
#[derive(Debug, thiserror::Error)]
pub enum CourseError {
    /// The course name is none of the known ones.
    #[error(
        "unknown course `{0}`: expected be1, be2, be3, random, or a path to a .csv or .toml waypoint file"
    )]
    UnknownCourse(String),
    /// The cruising speed is out of range.
    #[error("course speed {0} m/s is out of range (must be > 0 and <= {MAX_COURSE_SPEED_MPS})")]
    InvalidSpeed(f64),
    /// The start pose is not finite.
    #[error("start pose is not finite")]
    InvalidStart,
    /// The waypoint file is unusable.
    #[error(transparent)]
    Waypoints(#[from] WaypointError),
    /// The `random` course settings are inconsistent.
    #[error(
        "random course settings are invalid (ranges must be finite and ordered, period, duration and blends positive, jump probability in [0, 1])"
    )]
    InvalidRandomConfig,
    /// The waypoints do not make a path (fewer than two distinct points with the start).
    #[error("waypoints must give at least two distinct points (including the start position)")]
    TooFewPoints,
}

/// Options shared by all courses.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CourseOptions {
    /// Cruising speed of the built-in path courses and default speed of waypoints without
    /// one, m/s.
    pub speed_mps: f64,
    /// Settings of the `random` course.
    pub random: RandomCourseConfig,
}

impl Default for CourseOptions {
    fn default() -> Self {
        Self {
            speed_mps: DEFAULT_COURSE_SPEED_MPS,
            random: RandomCourseConfig::default(),
        }
    }
}

/// A path course: a reference path to follow with pure pursuit.
#[derive(Debug, Clone, PartialEq)]
pub struct PathCourse {
    name: String,
    start: StartPose,
    segments: Vec<Segment>,
    path: ReferencePath,
}

impl PathCourse {
    /// Course name (`be1`, ..., or the waypoint file path).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The pose the course was laid out from.
    pub fn start(&self) -> &StartPose {
        &self.start
    }

    /// Line and arc segments of a built-in course in its local frame (empty for waypoints).
    pub fn segments(&self) -> &[Segment] {
        &self.segments
    }

    /// The reference path in NED.
    pub fn reference_path(&self) -> &ReferencePath {
        &self.path
    }
}

/// The `random` course: random body-velocity set points around the start pose.
#[derive(Debug, Clone, PartialEq)]
pub struct RandomCourse {
    start: StartPose,
    config: RandomCourseConfig,
}

impl RandomCourse {
    /// The pose the vehicle starts from and stays near.
    pub fn start(&self) -> &StartPose {
        &self.start
    }

    /// The set point generator's settings.
    pub fn config(&self) -> &RandomCourseConfig {
        &self.config
    }
}

/// A course ready to fly.
#[derive(Debug, Clone, PartialEq)]
pub enum Course {
    /// Follow a reference path.
    Path(PathCourse),
    /// Random body-velocity set points.
    Random(RandomCourse),
}

impl Course {
    /// Builds the course `spec` laid out from `start` (waypoint files are read from disk).
    pub fn new(
        spec: &CourseSpec,
        start: StartPose,
        options: &CourseOptions,
    ) -> Result<Self, CourseError> {
        let speed = options.speed_mps;
        if !(speed.is_finite() && speed > 0.0 && speed <= MAX_COURSE_SPEED_MPS) {
            return Err(CourseError::InvalidSpeed(speed));
        }
        if !(start.position_ned_m.iter().all(|c| c.is_finite()) && start.yaw_rad.is_finite()) {
            return Err(CourseError::InvalidStart);
        }
        match spec {
            CourseSpec::Be1 => Ok(Self::from_segments("be1", be1_segments(), start, speed)),
            CourseSpec::Be2 => Ok(Self::from_segments("be2", be2_segments(), start, speed)),
            CourseSpec::Be3 => Ok(Self::from_segments("be3", be3_segments(), start, speed)),
            CourseSpec::Random if !options.random.is_valid() => {
                Err(CourseError::InvalidRandomConfig)
            }
            CourseSpec::Random => Ok(Self::Random(RandomCourse {
                start,
                config: options.random.clone(),
            })),
            CourseSpec::Waypoints(path) => {
                let wps = load_waypoints(path)?;
                Self::from_waypoints(&path.display().to_string(), &wps, start, speed)
            }
        }
    }

    /// A path course from line/arc `segments` (local frame of `start`) flown at `speed_mps`.
    pub fn from_segments(
        name: &str,
        segments: Vec<Segment>,
        start: StartPose,
        speed_mps: f64,
    ) -> Self {
        let points: Vec<Vector3<f64>> = sample_segments(&segments, SAMPLE_SPACING_M)
            .into_iter()
            .map(|p| start.local_to_ned(p))
            .collect();
        let speeds = vec![speed_mps; points.len()];
        let path = ReferencePath::new(points, speeds)
            .expect("built-in course segments have positive length");
        Self::Path(PathCourse {
            name: name.to_owned(),
            start,
            segments,
            path,
        })
    }

    /// A path course through `waypoints`: their north/east are offsets from the start
    /// position (metres, not rotated), depth is absolute. The start position is prepended
    /// when it is more than 0.5 m from the first waypoint. Each waypoint's speed applies to
    /// the leg leaving it (the first waypoint's also to the leg from the start);
    /// `default_speed_mps` is used where a waypoint has none.
    pub fn from_waypoints(
        name: &str,
        waypoints: &[Waypoint],
        start: StartPose,
        default_speed_mps: f64,
    ) -> Result<Self, CourseError> {
        let origin = start.position_ned_m;
        let mut points = Vec::with_capacity(waypoints.len() + 1);
        let mut speeds = Vec::with_capacity(waypoints.len() + 1);
        for wp in waypoints {
            points.push(Vector3::new(
                origin.x + wp.north_m,
                origin.y + wp.east_m,
                wp.depth_m,
            ));
            speeds.push(wp.speed_mps.unwrap_or(default_speed_mps));
        }
        if let (Some(first), Some(&v0)) = (points.first(), speeds.first())
            && (first - origin).norm() > 0.5
        {
            points.insert(0, origin);
            speeds.insert(0, v0);
        }
        // Densify the legs so that the speed profile resolves the corners.
        let mut dense = Vec::with_capacity(points.len());
        let mut dense_speeds = Vec::with_capacity(points.len());
        for (i, (p, v)) in points.iter().zip(&speeds).enumerate() {
            dense.push(*p);
            dense_speeds.push(*v);
            if let Some(next) = points.get(i + 1) {
                let n = ((next - p).norm() / SAMPLE_SPACING_M).ceil() as usize;
                for k in 1..n {
                    dense.push(p + (next - p) * (k as f64 / n as f64));
                    dense_speeds.push(*v);
                }
            }
        }
        let path = ReferencePath::new(dense, dense_speeds).ok_or(CourseError::TooFewPoints)?;
        Ok(Self::Path(PathCourse {
            name: name.to_owned(),
            start,
            segments: Vec::new(),
            path,
        }))
    }

    /// Reads a waypoint file and builds its course (see [`Course::from_waypoints`]).
    pub fn from_waypoint_file(
        file: &Path,
        start: StartPose,
        default_speed_mps: f64,
    ) -> Result<Self, CourseError> {
        let wps = load_waypoints(file)?;
        Self::from_waypoints(&file.display().to_string(), &wps, start, default_speed_mps)
    }

    /// Course name.
    pub fn name(&self) -> &str {
        match self {
            Self::Path(p) => p.name(),
            Self::Random(_) => "random",
        }
    }

    /// The start pose the course was laid out from.
    pub fn start(&self) -> &StartPose {
        match self {
            Self::Path(p) => p.start(),
            Self::Random(r) => r.start(),
        }
    }

    /// The reference path of a path course; `None` for `random`.
    pub fn reference_path(&self) -> Option<&ReferencePath> {
        match self {
            Self::Path(p) => Some(p.reference_path()),
            Self::Random(_) => None,
        }
    }

    /// Expected duration, seconds: path length over nominal speed (the guidance slows for
    /// sharp turns, so real runs take a little longer), or the random course's duration.
    pub fn nominal_duration_s(&self) -> f64 {
        match self {
            Self::Path(p) => p.reference_path().nominal_duration_s(),
            Self::Random(r) => r.config().duration_s,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn path_of(spec: CourseSpec, start: StartPose) -> PathCourse {
        match Course::new(&spec, start, &CourseOptions::default()).unwrap() {
            Course::Path(p) => p,
            Course::Random(_) => panic!("expected a path course"),
        }
    }

    /// Radius of the circle through three points, metres.
    fn circumradius(a: Vector3<f64>, b: Vector3<f64>, c: Vector3<f64>) -> f64 {
        let (ab, bc, ca) = (
            (b - a).xy().norm(),
            (c - b).xy().norm(),
            (a - c).xy().norm(),
        );
        let cross = (b - a).xy().perp(&(c - a).xy()).abs();
        ab * bc * ca / (2.0 * cross)
    }

    /// Signed heading change along the sampled path between arclengths (clockwise > 0).
    fn turn_between(path: &ReferencePath, s0: f64, s1: f64) -> f64 {
        let h0 = path.heading_at(s0).unwrap();
        let h1 = path.heading_at(s1).unwrap();
        let mut d = h1 - h0;
        while d > PI {
            d -= 2.0 * PI;
        }
        while d <= -PI {
            d += 2.0 * PI;
        }
        d
    }

    /// (start arclength, end arclength) of every segment.
    fn spans(segs: &[Segment]) -> Vec<(f64, f64)> {
        let mut s = 0.0;
        segs.iter()
            .map(|seg| {
                let a = s;
                s += seg.length_m();
                (a, s)
            })
            .collect()
    }

    #[test]
    fn course_names_parse_and_print() {
        assert_eq!("be1".parse::<CourseSpec>().unwrap(), CourseSpec::Be1);
        assert_eq!("BE2".parse::<CourseSpec>().unwrap(), CourseSpec::Be2);
        assert_eq!(" be3 ".parse::<CourseSpec>().unwrap(), CourseSpec::Be3);
        assert_eq!("Random".parse::<CourseSpec>().unwrap(), CourseSpec::Random);
        assert_eq!(
            "runs/lawnmower.CSV".parse::<CourseSpec>().unwrap(),
            CourseSpec::Waypoints(PathBuf::from("runs/lawnmower.CSV"))
        );
        let err = "be4".parse::<CourseSpec>().unwrap_err();
        assert!(err.to_string().contains("unknown course `be4`"), "{err}");
        assert_eq!(CourseSpec::Be3.to_string(), "be3");
        let c: CourseSpec = toml::from_str::<toml::Value>("c = 'wp.toml'").unwrap()["c"]
            .clone()
            .try_into()
            .unwrap();
        assert_eq!(c, CourseSpec::Waypoints(PathBuf::from("wp.toml")));
    }

    #[test]
    fn bad_speed_and_start_are_rejected() {
        let mut o = CourseOptions {
            speed_mps: 0.0,
            ..Default::default()
        };
        assert!(matches!(
            Course::new(&CourseSpec::Be1, StartPose::default(), &o),
            Err(CourseError::InvalidSpeed(_))
        ));
        o.speed_mps = 5.0;
        assert!(Course::new(&CourseSpec::Be1, StartPose::default(), &o).is_err());
        let mut o = CourseOptions::default();
        o.random.surge_mps = [1.0, 0.0];
        assert!(matches!(
            Course::new(&CourseSpec::Random, StartPose::default(), &o),
            Err(CourseError::InvalidRandomConfig)
        ));
        let bad = StartPose::new(f64::NAN, 0.0, 20.0, 0.0);
        assert!(matches!(
            Course::new(&CourseSpec::Be2, bad, &CourseOptions::default()),
            Err(CourseError::InvalidStart)
        ));
    }

    #[test]
    fn be1_geometry() {
        let c = path_of(CourseSpec::Be1, StartPose::default());
        let path = c.reference_path();
        let expect_len = 80.0 + 15.0 * PI / 2.0 + 50.0 + 4.0 * 0.75 * PI + 80.0;
        assert!(
            (path.length_m() - expect_len).abs() < 0.01,
            "{}",
            path.length_m()
        );
        assert!((expect_len - 242.99).abs() < 0.01);
        // About 300 s at the default 0.8 m/s.
        assert!((path.nominal_duration_s() - expect_len / 0.8).abs() < 0.1);
        // Every point at the start depth.
        assert!(path.points().iter().all(|p| (p.z - 20.0).abs() < 1e-12));
        // First leg straight north, 80 m.
        // (Arclength along the sampled chords is a few mm shorter than along the arcs, so
        // positions after an arc are compared to 1 cm.)
        assert!((path.point_at(80.0) - Vector3::new(80.0, 0.0, 20.0)).norm() < 1e-6);
        // Fixed turn: radius 15 m, 90 deg clockwise; centre (80, 15).
        let sp = spans(c.segments());
        let (a0, a1) = sp[1];
        let r = circumradius(
            path.point_at(a0 + 1.0),
            path.point_at((a0 + a1) / 2.0),
            path.point_at(a1 - 1.0),
        );
        assert!((r - 15.0).abs() < 0.01, "radius {r}");
        assert!((turn_between(path, a0 - 0.5, a1 + 0.5) - PI / 2.0).abs() < 1e-6);
        assert!((path.point_at(a1) - Vector3::new(95.0, 15.0, 20.0)).norm() < 1e-2);
        // Sharp turn: radius 4 m, 135 deg clockwise.
        let (b0, b1) = sp[3];
        let r = circumradius(
            path.point_at(b0 + 0.5),
            path.point_at((b0 + b1) / 2.0),
            path.point_at(b1 - 0.5),
        );
        assert!((r - 4.0).abs() < 0.01, "radius {r}");
        assert!((b1 - b0 - 3.0 * PI).abs() < 1e-9);
        let t = turn_between(path, b0 - 0.5, b1 + 0.5);
        assert!((t - 0.75 * PI).abs() < 1e-6, "{t}");
        // Last leg heads south-west (225 deg).
        let h = path.heading_at(path.length_m() - 1.0).unwrap();
        assert!((h - (-0.75 * PI)).abs() < 1e-6, "{h}");
        // The end: (88.17 - 56.57, 67.83 - 56.57).
        let e = path.end();
        let k = 2f64.sqrt() / 2.0;
        assert!((e.x - (91.0 - 4.0 * k - 80.0 * k)).abs() < 1e-6);
        assert!((e.y - (65.0 + 4.0 * k - 80.0 * k)).abs() < 1e-6);
    }

    #[test]
    fn be2_alternates_turn_direction_with_constant_radius() {
        let c = path_of(CourseSpec::Be2, StartPose::default());
        let path = c.reference_path();
        let segs = c.segments();
        let arcs: Vec<f64> = segs
            .iter()
            .filter_map(|s| match *s {
                Segment::Arc { radius_m, turn_rad } => {
                    assert_eq!(radius_m, 10.0);
                    Some(turn_rad)
                }
                Segment::Line { .. } => None,
            })
            .collect();
        assert_eq!(arcs.len(), 12);
        for w in arcs.windows(2) {
            assert!(
                w[0] * w[1] < 0.0,
                "consecutive arcs must turn opposite ways"
            );
        }
        // Net heading change zero: the course leaves in its start direction.
        assert!(arcs.iter().sum::<f64>().abs() < 1e-12);
        let expect_len = 20.0 + 10.0 * (2.0 * PI / 3.0 + 10.0 * 2.0 * PI / 3.0);
        assert!((path.length_m() - expect_len).abs() < 0.01);
        assert!((expect_len - 250.38).abs() < 0.01);
        // Measured on the sampled path: each arc's radius and turn sign.
        let sp = spans(segs);
        for (i, seg) in segs.iter().enumerate() {
            if let Segment::Arc { turn_rad, .. } = *seg {
                let (a, b) = sp[i];
                let r = circumradius(
                    path.point_at(a + 0.5),
                    path.point_at((a + b) / 2.0),
                    path.point_at(b - 0.5),
                );
                assert!((r - 10.0).abs() < 0.01, "arc {i} radius {r}");
                let t = turn_between(path, a + 0.1, b - 0.1);
                assert!(t.signum() == turn_rad.signum(), "arc {i}");
            }
        }
        // Amplitude: lateral (east) positions span 10 m peak to peak.
        let (min_e, max_e) = path
            .points()
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                (lo.min(p.y), hi.max(p.y))
            });
        assert!(
            min_e.abs() < 1e-9 && (max_e - 10.0).abs() < 0.01,
            "{min_e} {max_e}"
        );
        let end = path.end();
        let expect_north = 20.0 + 11.0 * 2.0 * 10.0 * (PI / 3.0).sin();
        // 5.5 wavelengths: it ends on a crest, 10 m east of the start line, heading north.
        assert!(
            (end.x - expect_north).abs() < 1e-6 && (end.y - 10.0).abs() < 1e-6,
            "{end}"
        );
        assert!(path.heading_at(path.length_m()).unwrap().abs() < 1e-9);
    }

    #[test]
    fn be3_is_a_u_with_both_curve_directions_and_both_axes() {
        let c = path_of(CourseSpec::Be3, StartPose::default());
        let path = c.reference_path();
        let segs = c.segments();
        let mut cw = 0;
        let mut ccw = 0;
        let mut north_south = 0.0;
        let mut east_west = 0.0;
        let sp = spans(segs);
        for (i, seg) in segs.iter().enumerate() {
            let (a, b) = sp[i];
            match *seg {
                Segment::Arc { radius_m, turn_rad } => {
                    assert_eq!(radius_m, 8.0);
                    assert!((turn_rad.abs() - PI / 2.0).abs() < 1e-12);
                    if turn_rad > 0.0 {
                        cw += 1
                    } else {
                        ccw += 1
                    }
                    let r = circumradius(
                        path.point_at(a + 0.3),
                        path.point_at((a + b) / 2.0),
                        path.point_at(b - 0.3),
                    );
                    assert!((r - 8.0).abs() < 0.01);
                }
                Segment::Line { length_m } => {
                    // Straights are axis-aligned: only one coordinate changes.
                    let d = path.point_at(b) - path.point_at(a);
                    // Compared to 1 cm: chord arclength lags the arcs by a few mm.
                    if d.y.abs() < 1e-2 {
                        north_south += length_m;
                        assert!((d.x.abs() - length_m).abs() < 1e-2);
                    } else {
                        assert!(d.x.abs() < 1e-2, "straight {i} is not axis aligned");
                        assert!((d.y.abs() - length_m).abs() < 1e-2);
                        east_west += length_m;
                    }
                }
            }
        }
        assert_eq!((cw, ccw), (2, 2));
        assert!((north_south - 70.0).abs() < 1e-9, "{north_south}");
        assert!((east_west - 120.0).abs() < 1e-9, "{east_west}");
        assert!((path.length_m() - (190.0 + 4.0 * 8.0 * PI / 2.0)).abs() < 0.01);
        // The U: the bottom lies 76 m east, the course ends 102 m north of the start on its axis.
        let end = path.end();
        assert!((end.x - 102.0).abs() < 1e-6 && end.y.abs() < 1e-6);
        let max_e = path
            .points()
            .iter()
            .map(|p| p.y)
            .fold(f64::NEG_INFINITY, f64::max);
        assert!((max_e - 76.0).abs() < 1e-6, "{max_e}");
    }

    #[test]
    fn courses_are_laid_out_from_the_start_pose() {
        let start = StartPose::new(100.0, -50.0, 35.0, PI / 2.0); // heading east
        let moved = path_of(CourseSpec::Be1, start);
        let base = path_of(CourseSpec::Be1, StartPose::default());
        let p = moved.reference_path();
        assert!((p.start() - Vector3::new(100.0, -50.0, 35.0)).norm() < 1e-9);
        // First leg now runs east: 80 m later we are at (100, 30).
        assert!((p.point_at(80.0) - Vector3::new(100.0, 30.0, 35.0)).norm() < 1e-6);
        assert!((p.length_m() - base.reference_path().length_m()).abs() < 1e-9);
        // Rotating base points by +90 deg (north -> east) and translating gives the moved path.
        for (a, b) in base.reference_path().points().iter().zip(p.points()) {
            let expect = Vector3::new(100.0 - a.y, -50.0 + a.x, 35.0);
            assert!((expect - b).norm() < 1e-9);
        }
    }

    #[test]
    fn waypoint_course_prepends_start_and_applies_offsets() {
        let wps = [
            Waypoint {
                north_m: 10.0,
                east_m: 0.0,
                depth_m: 22.0,
                speed_mps: Some(0.5),
            },
            Waypoint {
                north_m: 10.0,
                east_m: 20.0,
                depth_m: 22.0,
                speed_mps: None,
            },
        ];
        let start = StartPose::new(5.0, 5.0, 20.0, 1.0);
        let c = Course::from_waypoints("wp", &wps, start, 0.8).unwrap();
        let p = c.reference_path().unwrap();
        assert_eq!(p.start(), Vector3::new(5.0, 5.0, 20.0));
        let corner = Vector3::new(15.0, 5.0, 22.0);
        assert_eq!(p.end(), Vector3::new(15.0, 25.0, 22.0));
        let l1 = (100.0f64 + 4.0).sqrt();
        assert!((p.length_m() - (l1 + 20.0)).abs() < 1e-9);
        assert!((p.point_at(l1) - corner).norm() < 1e-9);
        // Densified legs: every sample within 0.25 m of the next, all on the two legs.
        assert!(
            p.arclength_m()
                .windows(2)
                .all(|w| w[1] - w[0] <= 0.25 + 1e-9)
        );
        assert_eq!(p.points().len(), 41 + 80 + 1);
        // Leg speeds: the first waypoint's on the transit leg and on its own leg; the last
        // waypoint has none (course default, unused at the end).
        assert!((p.speed_at(3.0) - 0.5).abs() < 1e-12);
        assert!((p.speed_at(l1 + 3.0) - 0.5).abs() < 1e-12);
        assert_eq!(p.speeds_mps().last(), Some(&0.8));
        let one = [Waypoint {
            north_m: 0.0,
            east_m: 0.0,
            depth_m: 20.0,
            speed_mps: None,
        }];
        assert!(matches!(
            Course::from_waypoints("one", &one, StartPose::default(), 0.8),
            Err(CourseError::TooFewPoints)
        ));
    }
}
