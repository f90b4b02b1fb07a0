//! Key expressions: the only place where Shoal keys are built and parsed.
//!
//! Layout (every segment after `shoal` is an [`Id`] or a fixed word):
//!
//! ```text
//! shoal/<fleet>/vehicles/<vehicle>/telemetry/<kind>   kind: imu dvl depth heading fix thrusters
//! shoal/<fleet>/vehicles/<vehicle>/truth              simulator ground truth
//! shoal/<fleet>/vehicles/<vehicle>/reference          the path guidance follows
//! shoal/<fleet>/vehicles/<vehicle>/estimate/<model>   one filter's estimate
//! shoal/<fleet>/vehicles/<vehicle>/innovation/<model> one filter's measurement updates
//! shoal/<fleet>/vehicles/<vehicle>/coefficients       identified coefficients
//! shoal/<fleet>/vehicles/<vehicle>/stats              per-vehicle estimator counters
//! shoal/<fleet>/vehicles/<vehicle>/state              queryable: current estimates
//! shoal/<fleet>/estimators/<instance>/stats           estimator instance counters
//! shoal/<fleet>/estimators/<instance>/alive           liveliness token of an instance
//! ```
//!
//! Vehicles and estimators live under different words (`vehicles`, `estimators`) so that
//! no id can collide with the other namespace.

use std::fmt;

/// Longest id accepted, in bytes.
pub const MAX_ID_LEN: usize = 32;

const ROOT: &str = "shoal";

/// A validated identifier (fleet, vehicle, model or estimator instance): 1 to 32 characters
/// of `[a-z0-9_-]`, starting with a letter or digit.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Id(String);

/// Why a key or id was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KeyError {
    /// An id is empty, too long, or has a character outside `[a-z0-9_-]`.
    #[error("invalid id {id:?}: {reason}")]
    InvalidId {
        /// The offending text (truncated to 64 characters).
        id: String,
        /// What is wrong.
        reason: &'static str,
    },
    /// The key does not follow the Shoal layout.
    #[error("not a Shoal key: {key:?} ({reason})")]
    Layout {
        /// The key (truncated to 128 characters).
        key: String,
        /// What is wrong.
        reason: &'static str,
    },
}

fn truncated(s: &str, max: usize) -> String {
    s.chars().take(max).collect()
}

/// Checks that `s` is a valid id, without allocating.
pub fn validate_id(s: &str) -> Result<&str, KeyError> {
    let reason = if s.is_empty() {
        Some("empty")
    } else if s.len() > MAX_ID_LEN {
        Some("longer than 32 characters")
    } else if !s
        .bytes()
        .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_' || b == b'-')
    {
        Some("only a-z, 0-9, '_' and '-' are allowed")
    } else if !s.as_bytes()[0].is_ascii_alphanumeric() {
        Some("must start with a letter or digit")
    } else {
        None
    };
    match reason {
        Some(reason) => Err(KeyError::InvalidId {
            id: truncated(s, 64),
            reason,
        }),
        None => Ok(s),
    }
}

impl Id {
    /// Validates and wraps `s`.
    pub fn new(s: impl Into<String>) -> Result<Self, KeyError> {
        let s = s.into();
        validate_id(&s)?;
        Ok(Self(s))
    }

    /// The id text.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for Id {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::str::FromStr for Id {
    type Err = KeyError;
    fn from_str(s: &str) -> Result<Self, KeyError> {
        Self::new(s)
    }
}

impl AsRef<str> for Id {
    fn as_ref(&self) -> &str {
        &self.0
    }
}

/// The telemetry streams a vehicle publishes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum TelemetryKind {
    /// [`crate::Imu`]
    Imu,
    /// [`crate::Dvl`]
    Dvl,
    /// [`crate::Depth`]
    Depth,
    /// [`crate::Heading`]
    Heading,
    /// [`crate::PositionFix`]
    Fix,
    /// [`crate::ThrusterState`]
    Thrusters,
}

impl TelemetryKind {
    /// Every kind, in a fixed order.
    pub const ALL: [Self; 6] = [
        Self::Imu,
        Self::Dvl,
        Self::Depth,
        Self::Heading,
        Self::Fix,
        Self::Thrusters,
    ];

    /// This kind's position in [`Self::ALL`] (for per-kind tables).
    pub const fn index(self) -> usize {
        self as usize
    }

    /// The key segment.
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Imu => "imu",
            Self::Dvl => "dvl",
            Self::Depth => "depth",
            Self::Heading => "heading",
            Self::Fix => "fix",
            Self::Thrusters => "thrusters",
        }
    }

    /// Parses a key segment.
    pub fn parse(segment: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.as_str() == segment)
    }
}

impl fmt::Display for TelemetryKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// What a vehicle key carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum VehicleStream<'a> {
    /// A telemetry stream.
    Telemetry(TelemetryKind),
    /// Simulator ground truth.
    Truth,
    /// Reference path.
    Reference,
    /// One model's estimate.
    Estimate {
        /// The model id.
        model: &'a str,
    },
    /// One model's measurement updates (innovations).
    Innovation {
        /// The model id.
        model: &'a str,
    },
    /// Identified coefficients.
    Coefficients,
    /// Per-vehicle estimator statistics.
    Stats,
    /// The queryable current state.
    State,
}

/// What an estimator-instance key carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum EstimatorStream {
    /// Instance statistics.
    Stats,
    /// Liveliness token.
    Alive,
}

/// A parsed Shoal key; ids borrow from the key text and are validated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ParsedKey<'a> {
    /// `shoal/<fleet>/vehicles/<vehicle>/...`
    Vehicle {
        /// Fleet id.
        fleet: &'a str,
        /// Vehicle id.
        vehicle: &'a str,
        /// The stream.
        stream: VehicleStream<'a>,
    },
    /// `shoal/<fleet>/estimators/<instance>/...`
    Estimator {
        /// Fleet id.
        fleet: &'a str,
        /// Instance id.
        instance: &'a str,
        /// The stream.
        stream: EstimatorStream,
    },
}

/// Parses any Shoal key. Never panics; wildcards are not keys and are refused.
pub fn parse(key: &str) -> Result<ParsedKey<'_>, KeyError> {
    let layout = |reason| KeyError::Layout {
        key: truncated(key, 128),
        reason,
    };
    let mut it = key.split('/');
    let mut next = |what| it.next().ok_or_else(|| layout(what));
    if next("empty")? != ROOT {
        return Err(layout("does not start with `shoal/`"));
    }
    let fleet = validate_id(next("missing fleet")?)?;
    let parsed = match next("missing `vehicles` or `estimators`")? {
        "vehicles" => {
            let vehicle = validate_id(next("missing vehicle")?)?;
            let stream = match next("missing stream")? {
                "telemetry" => {
                    let kind = next("missing telemetry kind")?;
                    VehicleStream::Telemetry(
                        TelemetryKind::parse(kind)
                            .ok_or_else(|| layout("unknown telemetry kind"))?,
                    )
                }
                "truth" => VehicleStream::Truth,
                "reference" => VehicleStream::Reference,
                "estimate" => VehicleStream::Estimate {
                    model: validate_id(next("missing model")?)?,
                },
                "innovation" => VehicleStream::Innovation {
                    model: validate_id(next("missing model")?)?,
                },
                "coefficients" => VehicleStream::Coefficients,
                "stats" => VehicleStream::Stats,
                "state" => VehicleStream::State,
                _ => return Err(layout("unknown vehicle stream")),
            };
            ParsedKey::Vehicle {
                fleet,
                vehicle,
                stream,
            }
        }
        "estimators" => {
            let instance = validate_id(next("missing instance")?)?;
            let stream = match next("missing stream")? {
                "stats" => EstimatorStream::Stats,
                "alive" => EstimatorStream::Alive,
                _ => return Err(layout("unknown estimator stream")),
            };
            ParsedKey::Estimator {
                fleet,
                instance,
                stream,
            }
        }
        _ => return Err(layout("expected `vehicles` or `estimators`")),
    };
    if it.next().is_some() {
        return Err(layout("extra segments"));
    }
    Ok(parsed)
}

fn vehicle_key(fleet: &Id, vehicle: &Id, rest: &str) -> String {
    format!("{ROOT}/{fleet}/vehicles/{vehicle}/{rest}")
}

/// `shoal/<fleet>/vehicles/<vehicle>/telemetry/<kind>`
pub fn telemetry(fleet: &Id, vehicle: &Id, kind: TelemetryKind) -> String {
    vehicle_key(fleet, vehicle, &format!("telemetry/{kind}"))
}

/// `shoal/<fleet>/vehicles/<vehicle>/truth`
pub fn truth(fleet: &Id, vehicle: &Id) -> String {
    vehicle_key(fleet, vehicle, "truth")
}

/// `shoal/<fleet>/vehicles/<vehicle>/reference`
pub fn reference(fleet: &Id, vehicle: &Id) -> String {
    vehicle_key(fleet, vehicle, "reference")
}

/// `shoal/<fleet>/vehicles/<vehicle>/estimate/<model>`
pub fn estimate(fleet: &Id, vehicle: &Id, model: &Id) -> String {
    vehicle_key(fleet, vehicle, &format!("estimate/{model}"))
}

/// `shoal/<fleet>/vehicles/<vehicle>/innovation/<model>`
pub fn innovation(fleet: &Id, vehicle: &Id, model: &Id) -> String {
    vehicle_key(fleet, vehicle, &format!("innovation/{model}"))
}

/// `shoal/<fleet>/vehicles/<vehicle>/coefficients`
pub fn coefficients(fleet: &Id, vehicle: &Id) -> String {
    vehicle_key(fleet, vehicle, "coefficients")
}

/// `shoal/<fleet>/vehicles/<vehicle>/stats`
pub fn vehicle_stats(fleet: &Id, vehicle: &Id) -> String {
    vehicle_key(fleet, vehicle, "stats")
}

/// `shoal/<fleet>/vehicles/<vehicle>/state` (queryable)
pub fn vehicle_state(fleet: &Id, vehicle: &Id) -> String {
    vehicle_key(fleet, vehicle, "state")
}

/// `shoal/<fleet>/estimators/<instance>/stats`
pub fn estimator_stats(fleet: &Id, instance: &Id) -> String {
    format!("{ROOT}/{fleet}/estimators/{instance}/stats")
}

/// `shoal/<fleet>/estimators/<instance>/alive` (liveliness token)
pub fn estimator_alive(fleet: &Id, instance: &Id) -> String {
    format!("{ROOT}/{fleet}/estimators/{instance}/alive")
}

/// Selectors: wildcard key expressions for subscribers and queries.
pub mod select {
    use super::{Id, ROOT, TelemetryKind};

    /// All telemetry of every vehicle of a fleet.
    pub fn fleet_telemetry(fleet: &Id) -> String {
        format!("{ROOT}/{fleet}/vehicles/*/telemetry/*")
    }

    /// One telemetry kind of every vehicle of a fleet.
    pub fn fleet_telemetry_kind(fleet: &Id, kind: TelemetryKind) -> String {
        format!("{ROOT}/{fleet}/vehicles/*/telemetry/{kind}")
    }

    /// All telemetry of every fleet.
    pub fn all_telemetry() -> String {
        format!("{ROOT}/*/vehicles/*/telemetry/*")
    }

    /// All telemetry of one vehicle.
    pub fn vehicle_telemetry(fleet: &Id, vehicle: &Id) -> String {
        format!("{ROOT}/{fleet}/vehicles/{vehicle}/telemetry/*")
    }

    /// Everything a vehicle's keys carry (telemetry, truth, estimates, ...).
    pub fn vehicle_all(fleet: &Id, vehicle: &Id) -> String {
        format!("{ROOT}/{fleet}/vehicles/{vehicle}/**")
    }

    /// Every model's estimate of one vehicle.
    pub fn vehicle_estimates(fleet: &Id, vehicle: &Id) -> String {
        format!("{ROOT}/{fleet}/vehicles/{vehicle}/estimate/*")
    }

    /// Every estimate of every vehicle of a fleet.
    pub fn fleet_estimates(fleet: &Id) -> String {
        format!("{ROOT}/{fleet}/vehicles/*/estimate/*")
    }

    /// Every model's innovations of one vehicle.
    pub fn vehicle_innovations(fleet: &Id, vehicle: &Id) -> String {
        format!("{ROOT}/{fleet}/vehicles/{vehicle}/innovation/*")
    }

    /// Every innovation of every vehicle of a fleet.
    pub fn fleet_innovations(fleet: &Id) -> String {
        format!("{ROOT}/{fleet}/vehicles/*/innovation/*")
    }

    /// Ground truth of every vehicle of a fleet.
    pub fn fleet_truth(fleet: &Id) -> String {
        format!("{ROOT}/{fleet}/vehicles/*/truth")
    }

    /// Reference paths of every vehicle of a fleet.
    pub fn fleet_reference(fleet: &Id) -> String {
        format!("{ROOT}/{fleet}/vehicles/*/reference")
    }

    /// Coefficients of every vehicle of a fleet.
    pub fn fleet_coefficients(fleet: &Id) -> String {
        format!("{ROOT}/{fleet}/vehicles/*/coefficients")
    }

    /// State queryables of every vehicle of a fleet.
    pub fn fleet_state(fleet: &Id) -> String {
        format!("{ROOT}/{fleet}/vehicles/*/state")
    }

    /// Liveliness tokens of every estimator instance of a fleet.
    pub fn estimators_alive(fleet: &Id) -> String {
        format!("{ROOT}/{fleet}/estimators/*/alive")
    }

    /// Statistics of every estimator instance of a fleet.
    pub fn estimators_stats(fleet: &Id) -> String {
        format!("{ROOT}/{fleet}/estimators/*/stats")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn id(s: &str) -> Id {
        Id::new(s).unwrap()
    }

    #[test]
    fn ids_are_validated() {
        assert!(Id::new("rov-1_a").is_ok());
        assert!(Id::new("0").is_ok());
        for bad in [
            "",
            "Rov",
            "a/b",
            "a*",
            "a b",
            "-a",
            "_a",
            "é",
            &"a".repeat(33),
        ] {
            assert!(Id::new(bad).is_err(), "{bad:?} accepted");
        }
        assert!(Id::new("a".repeat(32)).is_ok());
    }

    #[test]
    fn kind_index_is_the_position_in_all() {
        for (i, kind) in TelemetryKind::ALL.into_iter().enumerate() {
            assert_eq!(kind.index(), i, "{kind:?}");
        }
    }

    #[test]
    fn every_built_key_parses_back() {
        let (f, v, m, i) = (id("fleet1"), id("rov7"), id("dynamic"), id("est-0"));
        for kind in TelemetryKind::ALL {
            assert_eq!(
                parse(&telemetry(&f, &v, kind)).unwrap(),
                ParsedKey::Vehicle {
                    fleet: "fleet1",
                    vehicle: "rov7",
                    stream: VehicleStream::Telemetry(kind)
                }
            );
        }
        let cases = [
            (truth(&f, &v), VehicleStream::Truth),
            (reference(&f, &v), VehicleStream::Reference),
            (
                estimate(&f, &v, &m),
                VehicleStream::Estimate { model: "dynamic" },
            ),
            (
                innovation(&f, &v, &m),
                VehicleStream::Innovation { model: "dynamic" },
            ),
            (coefficients(&f, &v), VehicleStream::Coefficients),
            (vehicle_stats(&f, &v), VehicleStream::Stats),
            (vehicle_state(&f, &v), VehicleStream::State),
        ];
        for (key, stream) in cases {
            assert_eq!(
                parse(&key).unwrap(),
                ParsedKey::Vehicle {
                    fleet: "fleet1",
                    vehicle: "rov7",
                    stream
                }
            );
        }
        assert_eq!(
            parse(&estimator_alive(&f, &i)).unwrap(),
            ParsedKey::Estimator {
                fleet: "fleet1",
                instance: "est-0",
                stream: EstimatorStream::Alive
            }
        );
        assert_eq!(
            parse(&estimator_stats(&f, &i)).unwrap(),
            ParsedKey::Estimator {
                fleet: "fleet1",
                instance: "est-0",
                stream: EstimatorStream::Stats
            }
        );
        assert_eq!(
            telemetry(&f, &v, TelemetryKind::Fix),
            "shoal/fleet1/vehicles/rov7/telemetry/fix"
        );
    }

    #[test]
    fn malformed_keys_are_refused() {
        for bad in [
            "",
            "shoal",
            "other/f/vehicles/v/truth",
            "shoal/f",
            "shoal/f/vehicles",
            "shoal/f/vehicles/v",
            "shoal/f/vehicles/v/telemetry",
            "shoal/f/vehicles/v/telemetry/gps",
            "shoal/f/vehicles/v/truth/extra",
            "shoal/f/vehicles/V/truth",
            "shoal/f/vehicles/*/truth",
            "shoal/f/vehicles/v/estimate",
            "shoal/f/vehicles/v/estimate/**",
            "shoal/f/vehicles/v/innovation",
            "shoal/f/vehicles/v/innovation/*",
            "shoal/f/vehicles/v/innovation/Dyn",
            "shoal/f/vehicles/v/innovation/dynamic/dvl",
            "shoal/f/robots/v/truth",
            "shoal/f/estimators/e/other",
            "shoal//vehicles/v/truth",
        ] {
            assert!(parse(bad).is_err(), "{bad:?} parsed");
        }
    }

    #[test]
    fn selectors_have_the_documented_shape() {
        let (f, v) = (id("f"), id("v"));
        assert_eq!(
            select::fleet_telemetry(&f),
            "shoal/f/vehicles/*/telemetry/*"
        );
        assert_eq!(select::all_telemetry(), "shoal/*/vehicles/*/telemetry/*");
        assert_eq!(
            select::vehicle_estimates(&f, &v),
            "shoal/f/vehicles/v/estimate/*"
        );
        assert_eq!(select::estimators_alive(&f), "shoal/f/estimators/*/alive");
        assert_eq!(
            select::vehicle_innovations(&f, &v),
            "shoal/f/vehicles/v/innovation/*"
        );
        assert_eq!(
            select::fleet_innovations(&f),
            "shoal/f/vehicles/*/innovation/*"
        );
        assert_eq!(
            innovation(&f, &v, &id("kinematic")),
            "shoal/f/vehicles/v/innovation/kinematic"
        );
    }
}
