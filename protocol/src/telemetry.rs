//! One enum over the telemetry messages, so a subscriber on the fleet wildcard can decode
//! whatever arrives by the kind named in its key.

use crate::codec::{DecodeError, EncodeError, Message, decode, encode_into};
use crate::keys::TelemetryKind;
use crate::messages::{Depth, Dvl, Heading, Imu, MsgHeader, PositionFix, ThrusterState};

/// A decoded telemetry message of any kind.
#[derive(Debug, Clone, PartialEq)]
pub enum Telemetry {
    /// IMU sample.
    Imu(Imu),
    /// DVL sample.
    Dvl(Dvl),
    /// Depth sample.
    Depth(Depth),
    /// Heading sample.
    Heading(Heading),
    /// Position fix.
    Fix(PositionFix),
    /// Thruster state.
    Thrusters(ThrusterState),
}

impl Telemetry {
    /// Decodes `payload` as the message type of `kind`.
    pub fn decode(kind: TelemetryKind, payload: &[u8]) -> Result<Self, DecodeError> {
        Ok(match kind {
            TelemetryKind::Imu => Self::Imu(decode(payload)?),
            TelemetryKind::Dvl => Self::Dvl(decode(payload)?),
            TelemetryKind::Depth => Self::Depth(decode(payload)?),
            TelemetryKind::Heading => Self::Heading(decode(payload)?),
            TelemetryKind::Fix => Self::Fix(decode(payload)?),
            TelemetryKind::Thrusters => Self::Thrusters(decode(payload)?),
        })
    }

    /// Encodes into `buf` (replacing its contents).
    pub fn encode_into(&self, buf: &mut Vec<u8>) -> Result<(), EncodeError> {
        match self {
            Self::Imu(m) => encode_into(m, buf),
            Self::Dvl(m) => encode_into(m, buf),
            Self::Depth(m) => encode_into(m, buf),
            Self::Heading(m) => encode_into(m, buf),
            Self::Fix(m) => encode_into(m, buf),
            Self::Thrusters(m) => encode_into(m, buf),
        }
    }

    /// The kind, i.e. the last key segment it travels on.
    pub fn kind(&self) -> TelemetryKind {
        match self {
            Self::Imu(_) => TelemetryKind::Imu,
            Self::Dvl(_) => TelemetryKind::Dvl,
            Self::Depth(_) => TelemetryKind::Depth,
            Self::Heading(_) => TelemetryKind::Heading,
            Self::Fix(_) => TelemetryKind::Fix,
            Self::Thrusters(_) => TelemetryKind::Thrusters,
        }
    }

    /// Stamp and sequence number.
    pub fn header(&self) -> MsgHeader {
        match self {
            Self::Imu(m) => m.header,
            Self::Dvl(m) => m.header,
            Self::Depth(m) => m.header,
            Self::Heading(m) => m.header,
            Self::Fix(m) => m.header,
            Self::Thrusters(m) => m.header,
        }
    }

    /// Measurement time in nanoseconds.
    pub fn stamp_ns(&self) -> u64 {
        self.header().stamp_ns()
    }

    /// The ROS 2 `.msg` path of the kind's message type.
    pub fn msg_path(kind: TelemetryKind) -> &'static str {
        match kind {
            TelemetryKind::Imu => Imu::MSG_PATH,
            TelemetryKind::Dvl => Dvl::MSG_PATH,
            TelemetryKind::Depth => Depth::MSG_PATH,
            TelemetryKind::Heading => Heading::MSG_PATH,
            TelemetryKind::Fix => PositionFix::MSG_PATH,
            TelemetryKind::Thrusters => ThrusterState::MSG_PATH,
        }
    }
}
