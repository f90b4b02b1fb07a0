//! Sensor side of the standard scenarios. Scenario names live here, not in the protocol:
//! they describe simulated runs, not vehicles.

use std::fmt;
use std::str::FromStr;

use shoal_protocol::{AcousticFixConfig, SensorSuite};

/// The sensor configuration of a standard scenario, applied on top of a vehicle's suite.
/// Only the sensor side: the scenario's course and depth are set elsewhere.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SensorPreset {
    /// `nominal`: every sensor on, no scheduled DVL outage.
    Nominal,
    /// `dvl-outage`: the design's standard scenario. Acoustic fixes every 10 s (sigma 0.5 m
    /// plus 0.5 % of range, about 1 s late, 2 % outliers of 5-20 m), DVL bottom lock lost
    /// for 90 s from t = 120 s, IMU, heading and depth on. Run it at 20 m depth (no GPS).
    DvlOutage,
    /// `surface-gps`: every sensor on, GPS included; run it at the surface.
    SurfaceGps,
}

impl SensorPreset {
    /// Every preset, in documentation order.
    pub const ALL: [Self; 3] = [Self::Nominal, Self::DvlOutage, Self::SurfaceGps];

    /// Start of the `dvl-outage` scenario's DVL outage, s.
    pub const DVL_OUTAGE_START_S: f64 = 120.0;
    /// Length of the `dvl-outage` scenario's DVL outage, s.
    pub const DVL_OUTAGE_DURATION_S: f64 = 90.0;

    /// The scenario name, e.g. `dvl-outage`.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Nominal => "nominal",
            Self::DvlOutage => "dvl-outage",
            Self::SurfaceGps => "surface-gps",
        }
    }

    /// `base` (the vehicle's own figures) with this scenario's switches applied.
    pub fn apply(self, base: &SensorSuite) -> SensorSuite {
        let mut s = base.clone();
        s.imu.enabled = true;
        s.heading.enabled = true;
        s.pressure.enabled = true;
        s.dvl.enabled = true;
        s.thrusters.enabled = true;
        match self {
            Self::Nominal => {
                s.dvl.outages_s.clear();
                s.acoustic.enabled = true;
                s.gps.enabled = true;
            }
            Self::DvlOutage => {
                s.dvl.outages_s = vec![[Self::DVL_OUTAGE_START_S, Self::DVL_OUTAGE_DURATION_S]];
                s.acoustic = AcousticFixConfig {
                    enabled: true,
                    period_s: 10.0,
                    sigma_base_m: 0.5,
                    sigma_range_fraction: 0.005,
                    processing_delay_s: 1.0,
                    outlier_probability: 0.02,
                    outlier_min_m: 5.0,
                    outlier_max_m: 20.0,
                    transceiver_position_ned_m: s.acoustic.transceiver_position_ned_m,
                    sound_speed_mps: s.acoustic.sound_speed_mps,
                };
            }
            Self::SurfaceGps => {
                s.dvl.outages_s.clear();
                s.acoustic.enabled = true;
                s.gps.enabled = true;
            }
        }
        s
    }

    /// The preset applied to the default (RexROV) figures.
    pub fn suite(self) -> SensorSuite {
        self.apply(&SensorSuite::default())
    }
}

impl fmt::Display for SensorPreset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A scenario name that is not one of [`SensorPreset::ALL`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown scenario {0:?}: expected nominal, dvl-outage or surface-gps")]
pub struct UnknownSensorPreset(pub String);

impl FromStr for SensorPreset {
    type Err = UnknownSensorPreset;

    fn from_str(name: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|p| p.name() == name)
            .ok_or_else(|| UnknownSensorPreset(name.to_string()))
    }
}
