//! Sensor suite of a vehicle description: rates and noise figures of every sensor.
//!
//! The same figures serve two readers. The simulator (`shoal-agents`) draws its noise from
//! them, and the estimator sets its measurement noise from them, so both agree on what a
//! sensor is worth. Every table and every key is optional in the TOML file: an omitted key
//! takes the realistic default listed on its field, which comes from the RexROV reference
//! data (UUV Simulator's sensor macros and the ADIS16448 IMU figures). Unlike UUV Simulator,
//! whose noise amplitudes default to zero, **noise and bias are on by default**.
//!
//! ```toml
//! [sensors.dvl]
//! rate_hz = 7.0
//! velocity_sigma_mps = 0.015
//! outages_s = [[120.0, 90.0]]   # bottom lock lost for 90 s from t = 120 s
//!
//! [sensors.acoustic]
//! period_s = 10.0
//! ```
//!
//! Frames: NED world (x north, y east, z down), SNAME body (x forward, y starboard, z down).
//! All sensors sit at the body origin (no lever arms). [`SensorSuite::validate`] checks the
//! numbers and names the offending key, e.g. `sensors.dvl.rate_hz must be > 0, got 0`.

use serde::{Deserialize, Serialize};

use super::VehicleError;

/// Highest sensor rate accepted by [`SensorSuite::validate`], Hz.
pub const MAX_SENSOR_RATE_HZ: f64 = 1.0e6;

/// Rates and noise figures of the sensors a vehicle carries.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorSuite {
    /// Inertial measurement unit (accelerometer, gyro, optional attitude).
    pub imu: ImuConfig,
    /// Doppler velocity log (body velocity over ground).
    pub dvl: DvlConfig,
    /// Pressure sensor and the depth derived from it.
    pub pressure: PressureConfig,
    /// Heading sensor (compass / AHRS yaw).
    pub heading: HeadingConfig,
    /// Acoustic (USBL-like) position fixes.
    pub acoustic: AcousticFixConfig,
    /// Satellite positioning, available only at the surface.
    pub gps: GpsConfig,
    /// Thruster state report (rotor commands).
    pub thrusters: ThrusterStateConfig,
}

/// IMU figures (ADIS16448 as in UUV Simulator / RotorS). The accelerometer measures specific
/// force `f = a - g` in the body frame (level at rest: `(0, 0, -g)`); each channel carries white
/// noise, a turn-on bias drawn once per run and a first-order Gauss-Markov bias driven by the
/// bias random walk.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ImuConfig {
    /// Whether the IMU publishes at all. Default true.
    pub enabled: bool,
    /// Sample rate, Hz. Default 50.
    pub rate_hz: f64,
    /// Local gravity the accelerometer senses, m/s^2; must match the simulator's. Default 9.81.
    pub gravity_mps2: f64,
    /// Gyro white-noise density, rad/s/sqrt(Hz); per-sample sigma is this times sqrt(rate_hz). Default 0.0003394.
    pub gyro_noise_density_radps_per_sqrt_hz: f64,
    /// Gyro bias random walk (diffusion of the bias), rad/s^2/sqrt(Hz). Default 3.8785e-5.
    pub gyro_bias_random_walk_radps2_per_sqrt_hz: f64,
    /// Gyro bias correlation time, s (first-order Gauss-Markov); `inf` gives a pure random walk. Default 1000.
    pub gyro_bias_correlation_time_s: f64,
    /// Gyro turn-on bias sigma per axis, rad/s, drawn once per run. Default 0.0087.
    pub gyro_turn_on_bias_sigma_radps: f64,
    /// Accelerometer white-noise density, m/s^2/sqrt(Hz); per-sample sigma is this times sqrt(rate_hz). Default 0.004.
    pub accel_noise_density_mps2_per_sqrt_hz: f64,
    /// Accelerometer bias random walk (diffusion of the bias), m/s^3/sqrt(Hz). Default 0.006.
    pub accel_bias_random_walk_mps3_per_sqrt_hz: f64,
    /// Accelerometer bias correlation time, s (first-order Gauss-Markov); `inf` gives a pure random walk. Default 300.
    pub accel_bias_correlation_time_s: f64,
    /// Accelerometer turn-on bias sigma per axis, m/s^2, drawn once per run. Default 0.196.
    pub accel_turn_on_bias_sigma_mps2: f64,
    /// Whether the IMU also reports an attitude (an AHRS solution). Default false: RexROV's
    /// IMU reports rates and specific force only, heading comes from the heading sensor, and a
    /// white-noise attitude would be an optimistic stand-in for a real AHRS.
    pub has_orientation: bool,
    /// Attitude noise per body axis (small rotation vector), rad, when `has_orientation`. Default 0.01.
    pub orientation_sigma_rad: f64,
}

impl Default for ImuConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            rate_hz: 50.0,
            gravity_mps2: 9.81,
            gyro_noise_density_radps_per_sqrt_hz: 0.000_339_4,
            gyro_bias_random_walk_radps2_per_sqrt_hz: 3.8785e-5,
            gyro_bias_correlation_time_s: 1000.0,
            gyro_turn_on_bias_sigma_radps: 0.0087,
            accel_noise_density_mps2_per_sqrt_hz: 0.004,
            accel_bias_random_walk_mps3_per_sqrt_hz: 0.006,
            accel_bias_correlation_time_s: 300.0,
            accel_turn_on_bias_sigma_mps2: 0.196,
            has_orientation: false,
            orientation_sigma_rad: 0.01,
        }
    }
}

impl ImuConfig {
    /// Per-sample gyro white-noise sigma, rad/s: density times sqrt(rate).
    pub fn gyro_white_sigma_radps(&self) -> f64 {
        self.gyro_noise_density_radps_per_sqrt_hz * self.rate_hz.sqrt()
    }

    /// Per-sample accelerometer white-noise sigma, m/s^2: density times sqrt(rate).
    pub fn accel_white_sigma_mps2(&self) -> f64 {
        self.accel_noise_density_mps2_per_sqrt_hz * self.rate_hz.sqrt()
    }

    /// Stationary standard deviation of the gyro Gauss-Markov bias, rad/s:
    /// `random_walk * sqrt(tau / 2)` (infinite for a pure random walk).
    pub fn gyro_bias_stationary_sigma_radps(&self) -> f64 {
        self.gyro_bias_random_walk_radps2_per_sqrt_hz
            * (0.5 * self.gyro_bias_correlation_time_s).sqrt()
    }

    /// Stationary standard deviation of the accelerometer Gauss-Markov bias, m/s^2:
    /// `random_walk * sqrt(tau / 2)` (infinite for a pure random walk).
    pub fn accel_bias_stationary_sigma_mps2(&self) -> f64 {
        self.accel_bias_random_walk_mps3_per_sqrt_hz
            * (0.5 * self.accel_bias_correlation_time_s).sqrt()
    }
}

/// Doppler velocity log figures. While bottom lock is lost the DVL keeps publishing at its
/// rate, with `bottom_lock = false` and a zero velocity, as a real DVL does.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DvlConfig {
    /// Whether the DVL publishes at all. Default true.
    pub enabled: bool,
    /// Ping rate, Hz (typically 5-10). Default 7 (UUV Simulator's RexROV DVL).
    pub rate_hz: f64,
    /// White noise per body axis on the velocity over ground, m/s; also the reported sigma. Default 0.015.
    pub velocity_sigma_mps: f64,
    /// Scheduled losses of bottom lock as `[start_s, duration_s]` windows of simulated time
    /// (lock lost for `start_s <= t < start_s + duration_s`). Default none.
    pub outages_s: Vec<[f64; 2]>,
    /// Probability that any one ping loses bottom lock at random, in [0, 1]. Default 0.
    pub dropout_probability: f64,
    /// Depth of a flat seabed, m (NED, positive down); omitted = no seabed modelled, lock is never lost for range. Default none.
    pub seabed_depth_m: Option<f64>,
    /// Largest altitude above the seabed at which the DVL keeps bottom lock, m (used only with `seabed_depth_m`). Default 90.
    pub max_altitude_m: f64,
}

impl Default for DvlConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            rate_hz: 7.0,
            velocity_sigma_mps: 0.015,
            outages_s: Vec::new(),
            dropout_probability: 0.0,
            seabed_depth_m: None,
            max_altitude_m: 90.0,
        }
    }
}

/// Pressure sensor figures. The sensor measures `pressure = surface + k * depth + noise` and
/// derives `depth = (pressure - surface) / k`, so the depth noise is the pressure noise over
/// `k`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PressureConfig {
    /// Whether the pressure sensor publishes at all. Default true.
    pub enabled: bool,
    /// Sample rate, Hz. Default 10.
    pub rate_hz: f64,
    /// White noise on the absolute pressure, Pa. Default 3000 (UUV Simulator's 3 kPa, about 0.3 m).
    pub pressure_sigma_pa: f64,
    /// Atmospheric pressure at the surface, Pa. Default 101325.
    pub surface_pressure_pa: f64,
    /// Hydrostatic gradient `rho g`, Pa per metre of depth, used both to simulate and to convert. Default 10084.68 (1028 kg/m^3 * 9.81 m/s^2).
    pub hydrostatic_pa_per_m: f64,
}

impl Default for PressureConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            rate_hz: 10.0,
            pressure_sigma_pa: 3000.0,
            surface_pressure_pa: 101_325.0,
            hydrostatic_pa_per_m: 1028.0 * 9.81,
        }
    }
}

impl PressureConfig {
    /// One-sigma noise of the derived depth, m: `pressure_sigma_pa / hydrostatic_pa_per_m`.
    pub fn depth_sigma_m(&self) -> f64 {
        self.pressure_sigma_pa / self.hydrostatic_pa_per_m
    }
}

/// Heading sensor figures: true yaw plus white noise, wrapped to (-pi, pi].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HeadingConfig {
    /// Whether the heading sensor publishes at all. Default true.
    pub enabled: bool,
    /// Sample rate, Hz. Default 10.
    pub rate_hz: f64,
    /// White noise on the yaw, rad; also the reported sigma. Default 0.02 (about 1.1 degrees).
    pub yaw_sigma_rad: f64,
}

impl Default for HeadingConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            rate_hz: 10.0,
            yaw_sigma_rad: 0.02,
        }
    }
}

/// Acoustic (USBL-like) position fix figures. Sigma grows with the slant range `r` from the
/// transceiver: `sigma = sigma_base_m + sigma_range_fraction * r` per NED axis. A fix is stamped
/// at its measurement time and arrives `r / sound_speed_mps + processing_delay_s` later. A
/// fraction of fixes are outliers, displaced horizontally by 5-20 m and not flagged.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AcousticFixConfig {
    /// Whether acoustic fixes are produced at all. Default true.
    pub enabled: bool,
    /// Time between fixes, s. Default 10.
    pub period_s: f64,
    /// Range-independent part of the per-axis sigma, m. Default 0.5.
    pub sigma_base_m: f64,
    /// Range-proportional part of the per-axis sigma, as a fraction of the slant range (0.005 = 0.5 %). Default 0.005.
    pub sigma_range_fraction: f64,
    /// Transceiver position in the fleet's NED frame, m. Default `[0, 0, 0]` (surface, fleet origin).
    pub transceiver_position_ned_m: [f64; 3],
    /// Speed of sound used for the acoustic travel time, m/s. Default 1500.
    pub sound_speed_mps: f64,
    /// Processing and transmission time added to the travel time, s. Default 1.
    pub processing_delay_s: f64,
    /// Probability that a fix is an outlier, in [0, 1]. Default 0.02.
    pub outlier_probability: f64,
    /// Smallest horizontal displacement of an outlier, m. Default 5.
    pub outlier_min_m: f64,
    /// Largest horizontal displacement of an outlier, m. Default 20.
    pub outlier_max_m: f64,
}

impl Default for AcousticFixConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            period_s: 10.0,
            sigma_base_m: 0.5,
            sigma_range_fraction: 0.005,
            transceiver_position_ned_m: [0.0; 3],
            sound_speed_mps: 1500.0,
            processing_delay_s: 1.0,
            outlier_probability: 0.02,
            outlier_min_m: 5.0,
            outlier_max_m: 20.0,
        }
    }
}

impl AcousticFixConfig {
    /// Slant range from the transceiver to `position_ned_m`, m.
    pub fn slant_range_m(&self, position_ned_m: [f64; 3]) -> f64 {
        let t = self.transceiver_position_ned_m;
        let d = [
            position_ned_m[0] - t[0],
            position_ned_m[1] - t[1],
            position_ned_m[2] - t[2],
        ];
        (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
    }

    /// Nominal per-axis sigma at slant range `range_m`, m.
    pub fn sigma_m(&self, range_m: f64) -> f64 {
        self.sigma_base_m + self.sigma_range_fraction * range_m
    }

    /// Delay between a fix's stamp and its arrival at slant range `range_m`, s.
    pub fn delay_s(&self, range_m: f64) -> f64 {
        range_m / self.sound_speed_mps + self.processing_delay_s
    }
}

/// GPS figures. Fixes exist only while the vehicle is at the surface.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GpsConfig {
    /// Whether the GPS receiver is fitted at all. Default true (it fixes only at the surface).
    pub enabled: bool,
    /// Fix rate while at the surface, Hz. Default 1.
    pub rate_hz: f64,
    /// The antenna is out of the water while the body origin is shallower than this, m. Default 0.5.
    pub max_depth_m: f64,
    /// White noise on north and east, m; also the reported sigma. Default 2.5.
    pub horizontal_sigma_m: f64,
    /// White noise on down, m; also the reported sigma. Default 5.
    pub vertical_sigma_m: f64,
    /// Delay between a fix's stamp and its arrival, s. Default 0.
    pub latency_s: f64,
}

impl Default for GpsConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            rate_hz: 1.0,
            max_depth_m: 0.5,
            horizontal_sigma_m: 2.5,
            vertical_sigma_m: 5.0,
            latency_s: 0.0,
        }
    }
}

/// Thruster state report: the rotor commands the vehicle sent (no thrust measurement).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ThrusterStateConfig {
    /// Whether thruster states are published at all. Default true.
    pub enabled: bool,
    /// Report rate, Hz. Default 50, the simulator's control rate: the thrust between two
    /// reports is unknown to the estimator, and reports at a fifth of the rate the
    /// controller changes the set points biased the identified added masses by -2 to
    /// -7 % (docs/identification.md, section 2). Report at the control rate.
    pub rate_hz: f64,
}

impl Default for ThrusterStateConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            rate_hz: 50.0,
        }
    }
}

type Check = Result<(), VehicleError>;

fn invalid(key: &str, message: String) -> VehicleError {
    VehicleError::Invalid {
        key: format!("sensors.{key}"),
        message,
    }
}

fn finite(key: &str, v: f64) -> Check {
    if v.is_finite() {
        Ok(())
    } else {
        Err(invalid(key, format!("must be a finite number, got {v}")))
    }
}

fn non_negative(key: &str, v: f64) -> Check {
    finite(key, v)?;
    if v >= 0.0 {
        Ok(())
    } else {
        Err(invalid(key, format!("must be >= 0, got {v}")))
    }
}

fn positive(key: &str, v: f64) -> Check {
    finite(key, v)?;
    if v > 0.0 {
        Ok(())
    } else {
        Err(invalid(key, format!("must be > 0, got {v}")))
    }
}

fn rate(key: &str, v: f64) -> Check {
    positive(key, v)?;
    if v <= MAX_SENSOR_RATE_HZ {
        Ok(())
    } else {
        Err(invalid(
            key,
            format!("must be <= {MAX_SENSOR_RATE_HZ}, got {v}"),
        ))
    }
}

fn probability(key: &str, v: f64) -> Check {
    finite(key, v)?;
    if (0.0..=1.0).contains(&v) {
        Ok(())
    } else {
        Err(invalid(key, format!("must be in [0, 1], got {v}")))
    }
}

/// A correlation time: positive, `inf` allowed (pure random walk).
fn correlation_time(key: &str, v: f64) -> Check {
    if v > 0.0 && !v.is_nan() {
        Ok(())
    } else {
        Err(invalid(
            key,
            format!("must be > 0 (inf for a pure random walk), got {v}"),
        ))
    }
}

impl SensorSuite {
    /// Checks every figure, enabled sensor or not: rates in (0, [`MAX_SENSOR_RATE_HZ`]],
    /// sigmas, densities, delays >= 0, probabilities in [0, 1], correlation times > 0 (`inf`
    /// allowed), finite numbers. The error names the first offending key, e.g.
    /// `sensors.dvl.rate_hz must be > 0, got 0`.
    pub fn validate(&self) -> Result<(), VehicleError> {
        let i = &self.imu;
        rate("imu.rate_hz", i.rate_hz)?;
        positive("imu.gravity_mps2", i.gravity_mps2)?;
        non_negative(
            "imu.gyro_noise_density_radps_per_sqrt_hz",
            i.gyro_noise_density_radps_per_sqrt_hz,
        )?;
        non_negative(
            "imu.gyro_bias_random_walk_radps2_per_sqrt_hz",
            i.gyro_bias_random_walk_radps2_per_sqrt_hz,
        )?;
        correlation_time(
            "imu.gyro_bias_correlation_time_s",
            i.gyro_bias_correlation_time_s,
        )?;
        non_negative(
            "imu.gyro_turn_on_bias_sigma_radps",
            i.gyro_turn_on_bias_sigma_radps,
        )?;
        non_negative(
            "imu.accel_noise_density_mps2_per_sqrt_hz",
            i.accel_noise_density_mps2_per_sqrt_hz,
        )?;
        non_negative(
            "imu.accel_bias_random_walk_mps3_per_sqrt_hz",
            i.accel_bias_random_walk_mps3_per_sqrt_hz,
        )?;
        correlation_time(
            "imu.accel_bias_correlation_time_s",
            i.accel_bias_correlation_time_s,
        )?;
        non_negative(
            "imu.accel_turn_on_bias_sigma_mps2",
            i.accel_turn_on_bias_sigma_mps2,
        )?;
        non_negative("imu.orientation_sigma_rad", i.orientation_sigma_rad)?;

        let d = &self.dvl;
        rate("dvl.rate_hz", d.rate_hz)?;
        non_negative("dvl.velocity_sigma_mps", d.velocity_sigma_mps)?;
        for (k, [start, duration]) in d.outages_s.iter().enumerate() {
            non_negative(&format!("dvl.outages_s[{k}][0]"), *start)?;
            non_negative(&format!("dvl.outages_s[{k}][1]"), *duration)?;
        }
        probability("dvl.dropout_probability", d.dropout_probability)?;
        if let Some(seabed) = d.seabed_depth_m {
            finite("dvl.seabed_depth_m", seabed)?;
        }
        positive("dvl.max_altitude_m", d.max_altitude_m)?;

        let p = &self.pressure;
        rate("pressure.rate_hz", p.rate_hz)?;
        non_negative("pressure.pressure_sigma_pa", p.pressure_sigma_pa)?;
        non_negative("pressure.surface_pressure_pa", p.surface_pressure_pa)?;
        positive("pressure.hydrostatic_pa_per_m", p.hydrostatic_pa_per_m)?;

        let h = &self.heading;
        rate("heading.rate_hz", h.rate_hz)?;
        non_negative("heading.yaw_sigma_rad", h.yaw_sigma_rad)?;

        let a = &self.acoustic;
        positive("acoustic.period_s", a.period_s)?;
        if a.period_s < 1.0 / MAX_SENSOR_RATE_HZ {
            return Err(invalid(
                "acoustic.period_s",
                format!(
                    "must be >= {}, got {}",
                    1.0 / MAX_SENSOR_RATE_HZ,
                    a.period_s
                ),
            ));
        }
        non_negative("acoustic.sigma_base_m", a.sigma_base_m)?;
        non_negative("acoustic.sigma_range_fraction", a.sigma_range_fraction)?;
        for (k, v) in a.transceiver_position_ned_m.iter().enumerate() {
            finite(&format!("acoustic.transceiver_position_ned_m[{k}]"), *v)?;
        }
        positive("acoustic.sound_speed_mps", a.sound_speed_mps)?;
        non_negative("acoustic.processing_delay_s", a.processing_delay_s)?;
        probability("acoustic.outlier_probability", a.outlier_probability)?;
        non_negative("acoustic.outlier_min_m", a.outlier_min_m)?;
        non_negative("acoustic.outlier_max_m", a.outlier_max_m)?;
        if a.outlier_max_m < a.outlier_min_m {
            return Err(invalid(
                "acoustic.outlier_max_m",
                format!(
                    "must be >= acoustic.outlier_min_m ({}), got {}",
                    a.outlier_min_m, a.outlier_max_m
                ),
            ));
        }

        let g = &self.gps;
        rate("gps.rate_hz", g.rate_hz)?;
        finite("gps.max_depth_m", g.max_depth_m)?;
        non_negative("gps.horizontal_sigma_m", g.horizontal_sigma_m)?;
        non_negative("gps.vertical_sigma_m", g.vertical_sigma_m)?;
        non_negative("gps.latency_s", g.latency_s)?;

        rate("thrusters.rate_hz", self.thrusters.rate_hz)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn omitted_keys_take_the_realistic_defaults() {
        let s: SensorSuite = toml::from_str("").unwrap();
        assert_eq!(s, SensorSuite::default());
        let s: SensorSuite = toml::from_str("[dvl]\nrate_hz = 5.0\n").unwrap();
        assert_eq!(s.dvl.rate_hz, 5.0);
        assert_eq!(s.dvl.velocity_sigma_mps, 0.015);
        assert_eq!(s.imu, ImuConfig::default());
        assert_eq!(s.imu.rate_hz, 50.0);
        assert!(s.acoustic.enabled && s.acoustic.outlier_probability == 0.02);
        s.validate().unwrap();
        assert!((s.pressure.depth_sigma_m() - 0.2975).abs() < 1e-4);
        assert!((s.imu.gyro_white_sigma_radps() - 0.0003394 * 50f64.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn unknown_keys_are_rejected() {
        let err = toml::from_str::<SensorSuite>("[dvl]\nrate = 5.0\n").unwrap_err();
        assert!(err.to_string().contains("rate"), "{err}");
        assert!(toml::from_str::<SensorSuite>("[sonar]\n").is_err());
    }

    #[test]
    fn round_trips_through_toml_including_infinite_correlation_and_outages() {
        let mut s = SensorSuite::default();
        s.imu.gyro_bias_correlation_time_s = f64::INFINITY;
        s.dvl.outages_s = vec![[120.0, 90.0]];
        s.dvl.seabed_depth_m = Some(60.0);
        let text = toml::to_string(&s).unwrap();
        let back: SensorSuite = toml::from_str(&text).unwrap();
        assert_eq!(back, s);
        back.validate().unwrap();
        let parsed: SensorSuite =
            toml::from_str("[imu]\naccel_bias_correlation_time_s = inf\n").unwrap();
        assert!(parsed.imu.accel_bias_correlation_time_s.is_infinite());
        parsed.validate().unwrap();
    }

    #[test]
    fn validation_names_the_key() {
        let check = |edit: fn(&mut SensorSuite), expected: &str| {
            let mut s = SensorSuite::default();
            edit(&mut s);
            let err = s.validate().unwrap_err().to_string();
            assert!(
                err.starts_with(expected),
                "{err:?} should start with {expected:?}"
            );
        };
        check(|s| s.dvl.rate_hz = 0.0, "sensors.dvl.rate_hz must be > 0");
        check(
            |s| s.imu.rate_hz = f64::NAN,
            "sensors.imu.rate_hz must be a finite",
        );
        check(
            |s| s.imu.gyro_noise_density_radps_per_sqrt_hz = -1.0,
            "sensors.imu.gyro_noise_density_radps_per_sqrt_hz must be >= 0",
        );
        check(
            |s| s.imu.accel_bias_correlation_time_s = 0.0,
            "sensors.imu.accel_bias_correlation_time_s must be > 0",
        );
        check(
            |s| s.acoustic.outlier_probability = 1.5,
            "sensors.acoustic.outlier_probability must be in [0, 1]",
        );
        check(
            |s| s.dvl.dropout_probability = -0.1,
            "sensors.dvl.dropout_probability must be in [0, 1]",
        );
        check(
            |s| s.dvl.outages_s = vec![[10.0, -1.0]],
            "sensors.dvl.outages_s[0][1] must be >= 0",
        );
        check(
            |s| s.acoustic.period_s = 0.0,
            "sensors.acoustic.period_s must be > 0",
        );
        check(
            |s| s.acoustic.period_s = 1e-9,
            "sensors.acoustic.period_s must be >=",
        );
        check(
            |s| s.acoustic.outlier_max_m = 1.0,
            "sensors.acoustic.outlier_max_m must be >= acoustic.outlier_min_m",
        );
        check(
            |s| s.pressure.pressure_sigma_pa = -3.0,
            "sensors.pressure.pressure_sigma_pa",
        );
        check(
            |s| s.heading.rate_hz = 1e9,
            "sensors.heading.rate_hz must be <=",
        );
        check(
            |s| s.gps.horizontal_sigma_m = f64::INFINITY,
            "sensors.gps.horizontal_sigma_m",
        );
        check(
            |s| s.thrusters.rate_hz = -10.0,
            "sensors.thrusters.rate_hz must be > 0",
        );
    }

    #[test]
    fn acoustic_model_helpers() {
        let a = AcousticFixConfig::default();
        let r = a.slant_range_m([30.0, 40.0, 0.0]);
        assert_eq!(r, 50.0);
        assert!((a.sigma_m(r) - 0.75).abs() < 1e-12);
        assert!((a.delay_s(1500.0) - 2.0).abs() < 1e-12);
    }
}
