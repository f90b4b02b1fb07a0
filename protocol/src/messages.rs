//! Message types. Field order follows the `.msg` files in `protocol/msg/` exactly, because
//! CDR is positional: the `.msg` text is the schema, these structs are its Rust mirror
//! (checked field by field by the Python interop test).

use serde::{Deserialize, Serialize};

use crate::codec::{Message, ValidationError};

/// Upper bound on the number of thrusters in a [`ThrusterState`].
pub const MAX_THRUSTERS: usize = 16;
/// Upper bound on the vertices of a [`ReferencePath`].
pub const MAX_PATH_POINTS: usize = 20_000;
/// Upper bound on the entries of a [`Coefficients`] message.
pub const MAX_COEFFICIENTS: usize = 64;
/// Upper bound on the length in bytes of any string field.
pub const MAX_STRING_BYTES: usize = 64;
/// Upper bound on the dimension of an [`Innovation`] (DVL and 3-D fixes have 3).
pub const MAX_INNOVATION_DIM: usize = 3;

// ---------------------------------------------------------------------------------------------
// Standard ROS 2 types
// ---------------------------------------------------------------------------------------------

/// `builtin_interfaces/msg/Time`: seconds and nanoseconds since an epoch.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default, Serialize, Deserialize,
)]
pub struct Time {
    /// Whole seconds.
    pub sec: i32,
    /// Nanoseconds within the second, `0..1_000_000_000`.
    pub nanosec: u32,
}

impl Time {
    /// Time from nanoseconds since the epoch. Saturates at `i32::MAX` seconds (year 2038 on
    /// the Unix epoch; simulated clocks start at zero).
    pub fn from_ns(stamp_ns: u64) -> Self {
        let sec = (stamp_ns / 1_000_000_000).min(i32::MAX as u64) as i32;
        let nanosec = (stamp_ns % 1_000_000_000) as u32;
        Self { sec, nanosec }
    }

    /// Nanoseconds since the epoch; negative times (before the epoch) map to 0.
    pub fn as_ns(&self) -> u64 {
        if self.sec < 0 {
            0
        } else {
            self.sec as u64 * 1_000_000_000 + u64::from(self.nanosec)
        }
    }

    /// Seconds since the epoch as a float.
    pub fn as_secs_f64(&self) -> f64 {
        f64::from(self.sec) + f64::from(self.nanosec) * 1e-9
    }

    fn validate(&self, field: &'static str) -> Result<(), ValidationError> {
        if self.nanosec >= 1_000_000_000 {
            return Err(ValidationError::InvalidValue {
                field,
                reason: "nanosec must be below 1e9",
            });
        }
        Ok(())
    }
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[allow(missing_docs)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/msg/Point`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[allow(missing_docs)]
pub struct Point {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion` (Hamilton convention, `w` last as in ROS).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[allow(missing_docs)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl Quaternion {
    /// The identity rotation.
    pub const IDENTITY: Self = Self {
        x: 0.0,
        y: 0.0,
        z: 0.0,
        w: 1.0,
    };

    /// Rotation about the NED down axis by `yaw_rad` (roll and pitch zero).
    pub fn from_yaw(yaw_rad: f64) -> Self {
        let (s, c) = (0.5 * yaw_rad).sin_cos();
        Self {
            x: 0.0,
            y: 0.0,
            z: s,
            w: c,
        }
    }

    /// `Rz(yaw) Ry(pitch)`: yaw about down, then pitch (nose up positive) about the new
    /// starboard axis, roll zero (ZYX Euler convention).
    pub fn from_yaw_pitch(yaw_rad: f64, pitch_rad: f64) -> Self {
        let (sy, cy) = (0.5 * yaw_rad).sin_cos();
        let (sp, cp) = (0.5 * pitch_rad).sin_cos();
        Self {
            x: -sy * sp,
            y: cy * sp,
            z: sy * cp,
            w: cy * cp,
        }
    }

    /// `Rz(yaw) Ry(pitch) Rx(roll)` (ZYX Euler convention): the attitude of a filter that
    /// estimates roll too (the INS model).
    pub fn from_euler_zyx(roll_rad: f64, pitch_rad: f64, yaw_rad: f64) -> Self {
        let (sr, cr) = (0.5 * roll_rad).sin_cos();
        let (sp, cp) = (0.5 * pitch_rad).sin_cos();
        let (sy, cy) = (0.5 * yaw_rad).sin_cos();
        Self {
            x: sr * cp * cy - cr * sp * sy,
            y: cr * sp * cy + sr * cp * sy,
            z: cr * cp * sy - sr * sp * cy,
            w: cr * cp * cy + sr * sp * sy,
        }
    }

    /// Yaw of this rotation (ZYX Euler convention), radians in (-pi, pi].
    pub fn yaw_rad(&self) -> f64 {
        let Self { x, y, z, w } = *self;
        (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
    }

    fn validate(&self, field: &'static str) -> Result<(), ValidationError> {
        finite(field, &[self.x, self.y, self.z, self.w])?;
        let norm2 = self.x * self.x + self.y * self.y + self.z * self.z + self.w * self.w;
        if (norm2 - 1.0).abs() > 1e-3 {
            return Err(ValidationError::InvalidValue {
                field,
                reason: "quaternion must have unit norm",
            });
        }
        Ok(())
    }
}

/// A row-major 6x6 covariance (`float64[36]`). Serde only derives arrays up to 32 elements,
/// so this newtype serialises itself as a fixed-length tuple, which CDR writes without a
/// length prefix, exactly like the ROS 2 array.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Covariance6(pub [f64; 36]);

impl Default for Covariance6 {
    fn default() -> Self {
        Self([0.0; 36])
    }
}

impl Serialize for Covariance6 {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeTuple;
        let mut t = serializer.serialize_tuple(36)?;
        for v in &self.0 {
            t.serialize_element(v)?;
        }
        t.end()
    }
}

impl<'de> Deserialize<'de> for Covariance6 {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = Covariance6;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("36 float64 values")
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(
                self,
                mut seq: A,
            ) -> Result<Covariance6, A::Error> {
                let mut out = [0.0; 36];
                for (i, slot) in out.iter_mut().enumerate() {
                    *slot = seq
                        .next_element()?
                        .ok_or_else(|| serde::de::Error::invalid_length(i, &self))?;
                }
                Ok(Covariance6(out))
            }
        }
        deserializer.deserialize_tuple(36, V)
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Header {
    /// Time stamp of the data.
    pub stamp: Time,
    /// Coordinate frame of the data.
    pub frame_id: String,
}

/// `geometry_msgs/msg/Pose`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose {
    /// Position.
    pub position: Point,
    /// Orientation.
    pub orientation: Quaternion,
}

/// `geometry_msgs/msg/PoseWithCovariance`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    /// Pose.
    pub pose: Pose,
    /// Covariance of (x, y, z, roll, pitch, yaw).
    pub covariance: Covariance6,
}

/// `geometry_msgs/msg/Twist`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Twist {
    /// Linear velocity.
    pub linear: Vector3,
    /// Angular velocity.
    pub angular: Vector3,
}

/// `geometry_msgs/msg/TwistWithCovariance`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct TwistWithCovariance {
    /// Twist.
    pub twist: Twist,
    /// Covariance of (u, v, w, p, q, r).
    pub covariance: Covariance6,
}

/// `nav_msgs/msg/Odometry`: what Foxglove's 3D panel draws.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Odometry {
    /// Stamp and the frame of `pose` ("ned").
    pub header: Header,
    /// Frame of `twist` (`"<vehicle>/base_link"`).
    pub child_frame_id: String,
    /// Pose in `header.frame_id`.
    pub pose: PoseWithCovariance,
    /// Twist in `child_frame_id`.
    pub twist: TwistWithCovariance,
}

// ---------------------------------------------------------------------------------------------
// Shoal telemetry
// ---------------------------------------------------------------------------------------------

/// `shoal_msgs/msg/MsgHeader`: measurement stamp and per-publisher sequence number.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct MsgHeader {
    /// Measurement time on the sensor's clock (not the arrival time).
    pub stamp: Time,
    /// Sequence number per publisher and key, incremented by one per message.
    pub seq: u32,
}

impl MsgHeader {
    /// Header for a measurement taken at `stamp_ns`.
    pub fn new(stamp_ns: u64, seq: u32) -> Self {
        Self {
            stamp: Time::from_ns(stamp_ns),
            seq,
        }
    }

    /// Measurement time in nanoseconds.
    pub fn stamp_ns(&self) -> u64 {
        self.stamp.as_ns()
    }
}

/// `shoal_msgs/msg/Imu`: accelerometer, gyro and optional attitude, body frame.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Imu {
    /// Stamp and sequence number.
    pub header: MsgHeader,
    /// Specific force f = a - g in the body frame (m/s^2); level and at rest: (0, 0, -9.81).
    pub specific_force_body_mps2: Vector3,
    /// Angular rate (p, q, r) in the body frame (rad/s).
    pub angular_rate_body_radps: Vector3,
    /// Whether `ned_from_body` holds an attitude solution.
    pub has_orientation: bool,
    /// Attitude (body to NED); identity when `has_orientation` is false.
    pub ned_from_body: Quaternion,
}

/// `shoal_msgs/msg/Dvl`: velocity over ground in the body frame.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Dvl {
    /// Stamp and sequence number.
    pub header: MsgHeader,
    /// (u, v, w) over ground (m/s); meaningful only with `bottom_lock`.
    pub velocity_body_mps: Vector3,
    /// False when bottom lock is lost.
    pub bottom_lock: bool,
    /// One-sigma noise (m/s), the same for each of the three axes.
    pub velocity_sigma_mps: f64,
}

/// `shoal_msgs/msg/Depth`: pressure and the depth derived from it.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Depth {
    /// Stamp and sequence number.
    pub header: MsgHeader,
    /// Absolute pressure (Pa).
    pub pressure_pa: f64,
    /// Depth, positive down (m).
    pub depth_m: f64,
    /// One-sigma noise of `depth_m` (m).
    pub depth_sigma_m: f64,
}

/// `shoal_msgs/msg/Heading`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Heading {
    /// Stamp and sequence number.
    pub header: MsgHeader,
    /// Yaw from north, clockwise positive, in (-pi, pi] (rad).
    pub yaw_rad: f64,
    /// One-sigma noise (rad).
    pub yaw_sigma_rad: f64,
}

/// Where a [`PositionFix`] comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FixSource {
    /// Acoustic (USBL/LBL-like): range-dependent noise, arrives late, outliers happen.
    Acoustic,
    /// Satellite positioning: only at the surface.
    Gps,
}

impl FixSource {
    /// The `source` byte on the wire.
    pub const fn to_wire(self) -> u8 {
        match self {
            Self::Acoustic => 0,
            Self::Gps => 1,
        }
    }

    /// Parses the `source` byte; unknown values are an error.
    pub fn from_wire(value: u8) -> Result<Self, ValidationError> {
        match value {
            0 => Ok(Self::Acoustic),
            1 => Ok(Self::Gps),
            value => Err(ValidationError::InvalidEnum {
                field: "source",
                value: u32::from(value),
            }),
        }
    }
}

/// `shoal_msgs/msg/PositionFix`: absolute position in the fleet's local NED frame.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PositionFix {
    /// Stamp (time of the fix, not of arrival) and sequence number.
    pub header: MsgHeader,
    /// `SOURCE_ACOUSTIC` (0) or `SOURCE_GPS` (1); see [`PositionFix::source`].
    pub source: u8,
    /// North, east, down (m).
    pub position_ned_m: Point,
    /// Row-major 3x3 covariance (m^2).
    pub covariance_ned_m2: [f64; 9],
}

impl PositionFix {
    /// The typed source (validated messages always have a known one).
    pub fn source(&self) -> Result<FixSource, ValidationError> {
        FixSource::from_wire(self.source)
    }
}

/// `shoal_msgs/msg/ThrusterState`: rotor commands (and thrust when measured).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ThrusterState {
    /// Stamp and sequence number.
    pub header: MsgHeader,
    /// Rotor command per thruster (thruster-model input units).
    pub rotor_command: Vec<f64>,
    /// Measured thrust per thruster (N), or empty.
    pub thrust_n: Vec<f64>,
}

/// `shoal_msgs/msg/GroundTruth`: simulator truth.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct GroundTruth {
    /// Stamp and sequence number.
    pub header: MsgHeader,
    /// Position, NED (m).
    pub position_ned_m: Point,
    /// Attitude, body to NED.
    pub ned_from_body: Quaternion,
    /// (u, v, w) over ground (m/s).
    pub velocity_body_mps: Vector3,
    /// (p, q, r) (rad/s).
    pub angular_rate_body_radps: Vector3,
    /// Water current, NED (m/s).
    pub current_ned_mps: Vector3,
}

/// `shoal_msgs/msg/ReferencePath`: the path the guidance follows.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ReferencePath {
    /// Stamp and sequence number.
    pub header: MsgHeader,
    /// Course name.
    pub course: String,
    /// Vertex north coordinates (m).
    pub north_m: Vec<f64>,
    /// Vertex east coordinates (m).
    pub east_m: Vec<f64>,
    /// Vertex down coordinates (m).
    pub down_m: Vec<f64>,
}

// ---------------------------------------------------------------------------------------------
// Shoal outputs
// ---------------------------------------------------------------------------------------------

/// `shoal_msgs/msg/Estimate`: one filter's estimate, wrapping a standard odometry.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Estimate {
    /// Stamp (time the state refers to) and sequence number.
    pub header: MsgHeader,
    /// Process model name.
    pub model: String,
    /// Pose in NED and body twist with covariances.
    pub odometry: Odometry,
    /// Whether the water-current fields hold an estimate.
    pub has_current: bool,
    /// Water current north (m/s).
    pub current_north_mps: f64,
    /// Water current east (m/s).
    pub current_east_mps: f64,
}

/// Identifiability verdict of one coefficient.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum CoefficientStatus {
    /// The data excites it: the value comes from the fit.
    Identified,
    /// The data does not excite it: the value is held at its prior.
    NotExcited,
    /// The fit hit a physical constraint (sign, bound) and was clamped.
    Constrained,
}

impl CoefficientStatus {
    /// The status byte on the wire.
    pub const fn to_wire(self) -> u8 {
        match self {
            Self::Identified => 0,
            Self::NotExcited => 1,
            Self::Constrained => 2,
        }
    }

    /// Parses a status byte; unknown values are an error.
    pub fn from_wire(value: u8) -> Result<Self, ValidationError> {
        match value {
            0 => Ok(Self::Identified),
            1 => Ok(Self::NotExcited),
            2 => Ok(Self::Constrained),
            value => Err(ValidationError::InvalidEnum {
                field: "status",
                value: u32::from(value),
            }),
        }
    }
}

/// `shoal_msgs/msg/Coefficients`: identified hydrodynamic coefficients.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Coefficients {
    /// Stamp and sequence number.
    pub header: MsgHeader,
    /// Coefficient names.
    pub names: Vec<String>,
    /// Values (SI).
    pub values: Vec<f64>,
    /// One-sigma standard deviations (SI).
    pub std_devs: Vec<f64>,
    /// One status byte per coefficient ([`CoefficientStatus`]).
    pub status: Vec<u8>,
    /// Rows fitted at this refit (the held-out rows not counted).
    pub window_rows: u32,
    /// Whether this set was handed to the dynamic model.
    pub adopted: bool,
}

/// Which measurement model an [`Innovation`] comes from; the same kinds as the estimator's
/// `MeasurementKind`, each with its own gate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum InnovationKind {
    /// DVL body velocity (u, v, w), m/s.
    Dvl,
    /// Gyro z as a measurement of the yaw rate, rad/s.
    YawRate,
    /// Heading, rad.
    Heading,
    /// Depth, m.
    Depth,
    /// Position fix (north, east and optionally down), m.
    Position,
}

impl InnovationKind {
    /// Every kind, in wire order.
    pub const ALL: [Self; 5] = [
        Self::Dvl,
        Self::YawRate,
        Self::Heading,
        Self::Depth,
        Self::Position,
    ];

    /// The `kind` byte on the wire.
    pub const fn to_wire(self) -> u8 {
        match self {
            Self::Dvl => 0,
            Self::YawRate => 1,
            Self::Heading => 2,
            Self::Depth => 3,
            Self::Position => 4,
        }
    }

    /// Parses the `kind` byte; unknown values are an error.
    pub fn from_wire(value: u8) -> Result<Self, ValidationError> {
        Self::ALL
            .into_iter()
            .find(|k| k.to_wire() == value)
            .ok_or(ValidationError::InvalidEnum {
                field: "kind",
                value: u32::from(value),
            })
    }

    /// Lower-case name (`dvl`, `yaw_rate`, `heading`, `depth`, `position`).
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Dvl => "dvl",
            Self::YawRate => "yaw_rate",
            Self::Heading => "heading",
            Self::Depth => "depth",
            Self::Position => "position",
        }
    }

    /// Unit of the innovation's elements.
    pub const fn unit(self) -> &'static str {
        match self {
            Self::Dvl => "m/s",
            Self::YawRate => "rad/s",
            Self::Heading => "rad",
            Self::Depth | Self::Position => "m",
        }
    }
}

/// `shoal_msgs/msg/Innovation`: one measurement update of one filter.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Innovation {
    /// Stamp of the measurement (not of the update) and sequence number.
    pub header: MsgHeader,
    /// Process model name.
    pub model: String,
    /// One [`InnovationKind`] byte; see [`Innovation::kind`].
    pub kind: u8,
    /// y = z - h(x), 1 to [`MAX_INNOVATION_DIM`] elements, in the kind's unit.
    pub innovation: Vec<f64>,
    /// S = H P H' + R, row-major, `innovation.len()^2` elements.
    pub innovation_covariance: Vec<f64>,
    /// Normalised innovation squared y' S^-1 y.
    pub nis: f64,
    /// Rejected by the gate (not applied).
    pub gated: bool,
}

impl Innovation {
    /// The typed kind (validated messages always have a known one).
    pub fn kind(&self) -> Result<InnovationKind, ValidationError> {
        InnovationKind::from_wire(self.kind)
    }

    /// The dimension of the innovation.
    pub fn dimension(&self) -> usize {
        self.innovation.len()
    }

    /// Diagonal element `i` of S.
    pub fn variance(&self, i: usize) -> f64 {
        self.innovation_covariance[i * self.innovation.len() + i]
    }
}

/// `shoal_msgs/msg/VehicleStatistics`: per-vehicle estimator counters.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[allow(missing_docs)] // documented field by field in the .msg file and docs/protocol.md
pub struct VehicleStatistics {
    pub header: MsgHeader,
    pub messages: u64,
    pub accepted: u64,
    pub gated: u64,
    pub invalid: u64,
    pub late_dropped: u64,
    pub late_applied: u64,
    pub latency_p50_ms: f64,
    pub latency_p99_ms: f64,
    pub rejected_stamp: u64,
    pub duplicates: u64,
    pub clock_resets: u64,
}

/// `shoal_msgs/msg/EstimatorStatistics`: counters of one estimator instance.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[allow(missing_docs)] // documented field by field in the .msg file and docs/protocol.md
pub struct EstimatorStatistics {
    pub header: MsgHeader,
    pub instance: String,
    pub vehicles: u32,
    pub received: u64,
    pub decoded: u64,
    pub rejected_key: u64,
    pub rejected_truncated: u64,
    pub rejected_encapsulation: u64,
    pub rejected_oversize: u64,
    pub rejected_non_finite: u64,
    pub rejected_invalid: u64,
    pub dropped_overflow: u64,
    pub dropped_late: u64,
    pub queue_depth: u32,
    pub rejected_stamp: u64,
    pub dropped_duplicate: u64,
    pub clock_resets: u64,
    pub dropped_refused: u64,
    pub log_errors: u64,
}

// ---------------------------------------------------------------------------------------------
// Validation
// ---------------------------------------------------------------------------------------------

fn finite(field: &'static str, values: &[f64]) -> Result<(), ValidationError> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(ValidationError::NonFinite { field })
    }
}

fn non_negative(field: &'static str, value: f64) -> Result<(), ValidationError> {
    finite(field, &[value])?;
    if value < 0.0 {
        return Err(ValidationError::InvalidValue {
            field,
            reason: "must not be negative",
        });
    }
    Ok(())
}

fn max_len(field: &'static str, len: usize, max: usize) -> Result<(), ValidationError> {
    if len > max {
        return Err(ValidationError::TooLong { field, len, max });
    }
    Ok(())
}

fn string(field: &'static str, s: &str) -> Result<(), ValidationError> {
    max_len(field, s.len(), MAX_STRING_BYTES)?;
    if s.contains('\0') {
        return Err(ValidationError::InvalidValue {
            field,
            reason: "must not contain NUL",
        });
    }
    Ok(())
}

fn equal_len(field: &'static str, len: usize, expected: usize) -> Result<(), ValidationError> {
    if len != expected {
        return Err(ValidationError::InvalidValue {
            field,
            reason: "length differs from the other arrays",
        });
    }
    Ok(())
}

impl Vector3 {
    fn validate(&self, field: &'static str) -> Result<(), ValidationError> {
        finite(field, &[self.x, self.y, self.z])
    }
}

impl Point {
    fn validate(&self, field: &'static str) -> Result<(), ValidationError> {
        finite(field, &[self.x, self.y, self.z])
    }
}

/// A covariance may carry -1 on the diagonal for "not estimated" (see Estimate.msg), so
/// only finiteness is required here.
impl Covariance6 {
    fn validate(&self, field: &'static str) -> Result<(), ValidationError> {
        finite(field, &self.0)
    }
}

macro_rules! message {
    ($ty:ty, $path:literal, |$m:ident| $body:block) => {
        message!($ty, $path, header: |m| Some(m.header), |$m| $body);
    };
    ($ty:ty, $path:literal, header: |$h:ident| $header:expr, |$m:ident| $body:block) => {
        impl Message for $ty {
            const MSG_PATH: &'static str = $path;
            fn header_stamp_seq(&self) -> Option<MsgHeader> {
                let $h = self;
                $header
            }
            fn validate(&self) -> Result<(), ValidationError> {
                let $m = self;
                $body
            }
        }
    };
}

message!(Odometry, "nav_msgs/Odometry", header: |_m| None, |m| {
    m.header.stamp.validate("header.stamp")?;
    string("header.frame_id", &m.header.frame_id)?;
    string("child_frame_id", &m.child_frame_id)?;
    m.pose.pose.position.validate("pose.pose.position")?;
    m.pose.pose.orientation.validate("pose.pose.orientation")?;
    m.pose.covariance.validate("pose.covariance")?;
    m.twist.twist.linear.validate("twist.twist.linear")?;
    m.twist.twist.angular.validate("twist.twist.angular")?;
    m.twist.covariance.validate("twist.covariance")
});

message!(Imu, "shoal_msgs/Imu", |m| {
    m.header.stamp.validate("header.stamp")?;
    m.specific_force_body_mps2
        .validate("specific_force_body_mps2")?;
    m.angular_rate_body_radps
        .validate("angular_rate_body_radps")?;
    if m.has_orientation {
        m.ned_from_body.validate("ned_from_body")?;
    } else {
        finite(
            "ned_from_body",
            &[
                m.ned_from_body.x,
                m.ned_from_body.y,
                m.ned_from_body.z,
                m.ned_from_body.w,
            ],
        )?;
    }
    Ok(())
});

message!(Dvl, "shoal_msgs/Dvl", |m| {
    m.header.stamp.validate("header.stamp")?;
    m.velocity_body_mps.validate("velocity_body_mps")?;
    non_negative("velocity_sigma_mps", m.velocity_sigma_mps)
});

message!(Depth, "shoal_msgs/Depth", |m| {
    m.header.stamp.validate("header.stamp")?;
    finite("pressure_pa", &[m.pressure_pa])?;
    finite("depth_m", &[m.depth_m])?;
    non_negative("depth_sigma_m", m.depth_sigma_m)
});

message!(Heading, "shoal_msgs/Heading", |m| {
    m.header.stamp.validate("header.stamp")?;
    finite("yaw_rad", &[m.yaw_rad])?;
    if m.yaw_rad.abs() > std::f64::consts::PI + 1e-9 {
        return Err(ValidationError::InvalidValue {
            field: "yaw_rad",
            reason: "must be wrapped to (-pi, pi]",
        });
    }
    non_negative("yaw_sigma_rad", m.yaw_sigma_rad)
});

message!(PositionFix, "shoal_msgs/PositionFix", |m| {
    m.header.stamp.validate("header.stamp")?;
    FixSource::from_wire(m.source)?;
    m.position_ned_m.validate("position_ned_m")?;
    finite("covariance_ned_m2", &m.covariance_ned_m2)?;
    for i in 0..3 {
        if m.covariance_ned_m2[4 * i] < 0.0 {
            return Err(ValidationError::InvalidValue {
                field: "covariance_ned_m2",
                reason: "diagonal must not be negative",
            });
        }
    }
    Ok(())
});

message!(ThrusterState, "shoal_msgs/ThrusterState", |m| {
    m.header.stamp.validate("header.stamp")?;
    max_len("rotor_command", m.rotor_command.len(), MAX_THRUSTERS)?;
    max_len("thrust_n", m.thrust_n.len(), MAX_THRUSTERS)?;
    finite("rotor_command", &m.rotor_command)?;
    finite("thrust_n", &m.thrust_n)?;
    if !m.thrust_n.is_empty() {
        equal_len("thrust_n", m.thrust_n.len(), m.rotor_command.len())?;
    }
    Ok(())
});

message!(GroundTruth, "shoal_msgs/GroundTruth", |m| {
    m.header.stamp.validate("header.stamp")?;
    m.position_ned_m.validate("position_ned_m")?;
    m.ned_from_body.validate("ned_from_body")?;
    m.velocity_body_mps.validate("velocity_body_mps")?;
    m.angular_rate_body_radps
        .validate("angular_rate_body_radps")?;
    m.current_ned_mps.validate("current_ned_mps")
});

message!(ReferencePath, "shoal_msgs/ReferencePath", |m| {
    m.header.stamp.validate("header.stamp")?;
    string("course", &m.course)?;
    max_len("north_m", m.north_m.len(), MAX_PATH_POINTS)?;
    equal_len("east_m", m.east_m.len(), m.north_m.len())?;
    equal_len("down_m", m.down_m.len(), m.north_m.len())?;
    finite("north_m", &m.north_m)?;
    finite("east_m", &m.east_m)?;
    finite("down_m", &m.down_m)
});

message!(Estimate, "shoal_msgs/Estimate", |m| {
    m.header.stamp.validate("header.stamp")?;
    string("model", &m.model)?;
    m.odometry.validate()?;
    finite("current_north_mps", &[m.current_north_mps])?;
    finite("current_east_mps", &[m.current_east_mps])
});

message!(Coefficients, "shoal_msgs/Coefficients", |m| {
    m.header.stamp.validate("header.stamp")?;
    max_len("names", m.names.len(), MAX_COEFFICIENTS)?;
    for name in &m.names {
        string("names", name)?;
    }
    equal_len("values", m.values.len(), m.names.len())?;
    equal_len("std_devs", m.std_devs.len(), m.names.len())?;
    equal_len("status", m.status.len(), m.names.len())?;
    finite("values", &m.values)?;
    for &s in &m.std_devs {
        non_negative("std_devs", s)?;
    }
    for &s in &m.status {
        CoefficientStatus::from_wire(s)?;
    }
    Ok(())
});

message!(Innovation, "shoal_msgs/Innovation", |m| {
    m.header.stamp.validate("header.stamp")?;
    string("model", &m.model)?;
    InnovationKind::from_wire(m.kind)?;
    let n = m.innovation.len();
    max_len("innovation", n, MAX_INNOVATION_DIM)?;
    if n == 0 {
        return Err(ValidationError::InvalidValue {
            field: "innovation",
            reason: "must have at least one element",
        });
    }
    max_len(
        "innovation_covariance",
        m.innovation_covariance.len(),
        MAX_INNOVATION_DIM * MAX_INNOVATION_DIM,
    )?;
    if m.innovation_covariance.len() != n * n {
        return Err(ValidationError::InvalidValue {
            field: "innovation_covariance",
            reason: "must have len(innovation)^2 elements",
        });
    }
    finite("innovation", &m.innovation)?;
    finite("innovation_covariance", &m.innovation_covariance)?;
    for i in 0..n {
        if m.innovation_covariance[i * n + i] < 0.0 {
            return Err(ValidationError::InvalidValue {
                field: "innovation_covariance",
                reason: "diagonal must not be negative",
            });
        }
    }
    non_negative("nis", m.nis)
});

message!(VehicleStatistics, "shoal_msgs/VehicleStatistics", |m| {
    m.header.stamp.validate("header.stamp")?;
    non_negative("latency_p50_ms", m.latency_p50_ms)?;
    non_negative("latency_p99_ms", m.latency_p99_ms)
});

message!(EstimatorStatistics, "shoal_msgs/EstimatorStatistics", |m| {
    m.header.stamp.validate("header.stamp")?;
    string("instance", &m.instance)
});
