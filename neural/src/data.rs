//! Training samples from telemetry: what a vehicle measured, resampled on a regular grid.
//!
//! At each grid instant `t` (default 10 Hz):
//!
//! - velocities `u, v, w`: the DVL (bottom lock only) interpolated linearly to `t` (both
//!   neighbours within 0.5 s, so DVL gaps give no samples); `r`: the mean gyro z over the
//!   grid cell;
//! - thrust: the latest rotor commands at or before `t` (at most 1 s old), through the
//!   vehicle's thruster model and allocation ([`shoal_estimator::generalized_thrust`]:
//!   X, Y, Z, N), or the raw commands ([`InputKind::Rotor`]);
//! - targets, [`TargetSource::Imu`] (the thesis): the mean over the grid cell of
//!   `f + R^T g_n - omega x v`, i.e. the specific force with gravity removed (attitude from
//!   the IMU's orientation when it reports one, else level) and the transport term that
//!   turns the inertial acceleration into the body-frame derivative of (u, v, w);
//!   [`TargetSource::Dvl`]: the slope of a least-squares line through the DVL velocities
//!   within `smoothing_s` of `t`. Both take `r_dot` as the slope of the gyro z over that
//!   window (no sensor measures angular acceleration);
//! - truth (simulator logs only, for evaluation): the slope of the true body velocity and
//!   yaw rate over +-0.15 s.
//!
//! The IMU targets carry the accelerometer's bias (turn-on sigma 0.2 m/s^2 on RexROV) and
//! the DVL targets its noise differentiated; the truth column says which hurts more.

use std::collections::BTreeMap;
use std::path::Path;
use std::str::FromStr;

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use shoal_estimator::generalized_thrust;
use shoal_protocol::{GroundTruth, LogEntry, RunLog, Telemetry, VehicleDescription};

use crate::error::NeuralError;
use crate::network::{InputKind, OUTPUTS};
use crate::train::Dataset;

/// Where the acceleration targets come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum TargetSource {
    /// Accelerometer specific force with gravity removed (the thesis' choice). Carries the
    /// accelerometer's bias, which the network learns as if it were dynamics.
    Imu,
    /// Smoothed derivative of the DVL velocity (the default: unbiased; on RexROV data its
    /// networks are 10-50x closer to the true acceleration, see docs/neural.md).
    #[default]
    Dvl,
}

impl TargetSource {
    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Imu => "imu",
            Self::Dvl => "dvl",
        }
    }
}

impl std::fmt::Display for TargetSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for TargetSource {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "imu" => Ok(Self::Imu),
            "dvl" => Ok(Self::Dvl),
            _ => Err(format!("unknown target source {s:?} (expected imu or dvl)")),
        }
    }
}

/// How samples are made.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureConfig {
    /// Network inputs after (u, v, w, r).
    pub input_kind: InputKind,
    /// Target source.
    pub target: TargetSource,
    /// Grid rate, Hz. Default 10.
    pub sample_hz: f64,
    /// Width of the derivative windows (DVL target, r_dot), s. Default 0.5.
    pub smoothing_s: f64,
    /// Gravity, m/s^2. Default 9.81.
    pub gravity_mps2: f64,
}

impl Default for FeatureConfig {
    fn default() -> Self {
        Self {
            input_kind: InputKind::Thrust,
            target: TargetSource::Dvl,
            sample_hz: 10.0,
            smoothing_s: 0.5,
            gravity_mps2: 9.81,
        }
    }
}

impl FeatureConfig {
    /// Inputs per sample for a vehicle with `thrusters` thrusters.
    pub fn inputs(&self, thrusters: usize) -> usize {
        match self.input_kind {
            InputKind::Thrust => 8,
            InputKind::Rotor => 4 + thrusters,
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct ImuSample {
    t_s: f64,
    accel: Vector3<f64>,
    gyro: Vector3<f64>,
    ned_from_body: Option<UnitQuaternion<f64>>,
}

/// Collects one vehicle's telemetry (and truth, if any) in any order.
#[derive(Debug, Clone, Default)]
pub struct SeriesBuilder {
    imu: Vec<ImuSample>,
    dvl: Vec<(f64, Vector3<f64>)>,
    rotor: Vec<(f64, Vec<f64>)>,
    truth: Vec<(f64, [f64; OUTPUTS])>,
}

fn v3(v: &shoal_protocol::Vector3) -> Vector3<f64> {
    Vector3::new(v.x, v.y, v.z)
}

fn secs(ns: u64) -> f64 {
    ns as f64 * 1e-9
}

impl SeriesBuilder {
    /// Takes one telemetry message (IMU, DVL with bottom lock, thruster state; others are
    /// not used).
    pub fn push(&mut self, msg: &Telemetry) {
        let t_s = secs(msg.stamp_ns());
        match msg {
            Telemetry::Imu(m) => {
                let q = &m.ned_from_body;
                self.imu.push(ImuSample {
                    t_s,
                    accel: v3(&m.specific_force_body_mps2),
                    gyro: v3(&m.angular_rate_body_radps),
                    ned_from_body: m.has_orientation.then(|| {
                        UnitQuaternion::from_quaternion(Quaternion::new(q.w, q.x, q.y, q.z))
                    }),
                });
            }
            Telemetry::Dvl(m) if m.bottom_lock => self.dvl.push((t_s, v3(&m.velocity_body_mps))),
            Telemetry::Thrusters(m) => self.rotor.push((t_s, m.rotor_command.clone())),
            _ => {}
        }
    }

    /// Takes one ground-truth sample.
    pub fn push_truth(&mut self, truth: &GroundTruth) {
        let v = &truth.velocity_body_mps;
        self.truth.push((
            secs(truth.header.stamp_ns()),
            [v.x, v.y, v.z, truth.angular_rate_body_radps.z],
        ));
    }

    /// Resamples into a dataset (see the module docs), in time order.
    pub fn build(mut self, description: &VehicleDescription, config: &FeatureConfig) -> Dataset {
        let by_time = |a: &f64, b: &f64| a.total_cmp(b);
        self.imu.sort_by(|a, b| by_time(&a.t_s, &b.t_s));
        self.dvl.sort_by(|a, b| by_time(&a.0, &b.0));
        self.rotor.sort_by(|a, b| by_time(&a.0, &b.0));
        self.truth.sort_by(|a, b| by_time(&a.0, &b.0));
        let thrusters = description.thrusters.units.len();
        let n_in = config.inputs(thrusters);
        let mut data = Dataset::new(n_in);
        let (Some(first_imu), Some(first_dvl), Some(first_rotor)) =
            (self.imu.first(), self.dvl.first(), self.rotor.first())
        else {
            return data;
        };
        let half_window = 0.5 * config.smoothing_s;
        let start = first_imu.t_s.max(first_dvl.0).max(first_rotor.0) + half_window;
        let end = self
            .imu
            .last()
            .map_or(0.0, |s| s.t_s)
            .min(self.dvl.last().map_or(0.0, |s| s.0))
            - half_window;
        let dt = 1.0 / config.sample_hz;
        let half_cell = 0.5 * dt;
        let g_n = Vector3::new(0.0, 0.0, config.gravity_mps2);
        let mut input = vec![0.0; n_in];
        let imu_t: Vec<f64> = self.imu.iter().map(|s| s.t_s).collect();
        let dvl_t: Vec<f64> = self.dvl.iter().map(|s| s.0).collect();
        let rotor_t: Vec<f64> = self.rotor.iter().map(|s| s.0).collect();
        let truth_t: Vec<f64> = self.truth.iter().map(|s| s.0).collect();
        let mut k = 0u64;
        loop {
            let t = start + k as f64 * dt;
            k += 1;
            if t > end {
                break;
            }
            // DVL velocity at t, interpolated between neighbours at most 0.5 s apart.
            let i = dvl_t.partition_point(|&s| s <= t);
            if i == 0 || i >= dvl_t.len() || dvl_t[i] - dvl_t[i - 1] > 0.5 {
                continue;
            }
            let (t0, v0) = self.dvl[i - 1];
            let (t1, v1) = self.dvl[i];
            let vel = v0 + (v1 - v0) * ((t - t0) / (t1 - t0));
            // Latest rotor commands.
            let j = rotor_t.partition_point(|&s| s <= t);
            if j == 0 || t - rotor_t[j - 1] > 1.0 {
                continue;
            }
            let cmds = &self.rotor[j - 1].1;
            // IMU samples of the grid cell and of the derivative window.
            let cell = range(&imu_t, t - half_cell, t + half_cell);
            let window = range(&imu_t, t - half_window, t + half_window);
            if cell.is_empty() || window.len() < 3 {
                continue;
            }
            let cell_n = cell.len() as f64;
            let r = self.imu[cell.clone()].iter().map(|s| s.gyro.z).sum::<f64>() / cell_n;
            let r_dot = slope(self.imu[window].iter().map(|s| (s.t_s - t, s.gyro.z)));
            let lin = match config.target {
                TargetSource::Imu => {
                    let mut acc = Vector3::zeros();
                    for s in &self.imu[cell] {
                        let g_b = s
                            .ned_from_body
                            .map_or(g_n, |q| q.inverse_transform_vector(&g_n));
                        acc += s.accel + g_b - s.gyro.cross(&vel);
                    }
                    acc / cell_n
                }
                TargetSource::Dvl => {
                    let w = range(&dvl_t, t - half_window, t + half_window);
                    if w.len() < 3 {
                        continue;
                    }
                    let pts = &self.dvl[w];
                    Vector3::from_fn(|a, _| slope(pts.iter().map(|(ts, v)| (ts - t, v[a]))))
                }
            };
            let truth = {
                let w = range(&truth_t, t - 0.15, t + 0.15);
                if w.len() >= 2 {
                    let pts = &self.truth[w];
                    std::array::from_fn(|a| slope(pts.iter().map(|(ts, v)| (ts - t, v[a]))))
                } else {
                    [f64::NAN; OUTPUTS]
                }
            };
            input[..4].copy_from_slice(&[vel.x, vel.y, vel.z, r]);
            match config.input_kind {
                InputKind::Thrust => {
                    let tau = generalized_thrust(description, cmds);
                    input[4..].copy_from_slice(&[tau[0], tau[1], tau[2], tau[5]]);
                }
                InputKind::Rotor => {
                    for (slot, c) in input[4..]
                        .iter_mut()
                        .zip(cmds.iter().chain(std::iter::repeat(&0.0)))
                    {
                        *slot = if c.is_finite() { *c } else { 0.0 };
                    }
                }
            }
            if input.iter().all(|v| v.is_finite())
                && r_dot.is_finite()
                && lin.iter().all(|v| v.is_finite())
            {
                data.push(&input, [lin.x, lin.y, lin.z, r_dot], truth);
            }
        }
        data
    }
}

/// Index range of the sorted `t` within `[lo, hi)`.
fn range(t: &[f64], lo: f64, hi: f64) -> std::ops::Range<usize> {
    t.partition_point(|&s| s < lo)..t.partition_point(|&s| s < hi)
}

/// Least-squares slope of `(x, y)` points (NaN for fewer than two distinct x).
fn slope(points: impl Iterator<Item = (f64, f64)> + Clone) -> f64 {
    let (mut n, mut sx, mut sy) = (0.0, 0.0, 0.0);
    for (x, y) in points.clone() {
        n += 1.0;
        sx += x;
        sy += y;
    }
    let (mx, my) = (sx / n, sy / n);
    let (mut sxy, mut sxx) = (0.0, 0.0);
    for (x, y) in points {
        sxy += (x - mx) * (y - my);
        sxx += (x - mx) * (x - mx);
    }
    if sxx > 0.0 { sxy / sxx } else { f64::NAN }
}

/// One vehicle's samples from one log.
#[derive(Debug, Clone)]
pub struct VehicleSeries {
    /// The vehicle id.
    pub vehicle: String,
    /// Its samples in time order.
    pub data: Dataset,
}

/// Reads an MCAP log (`shoal sim --out`, or the estimator's log) and builds each vehicle's
/// samples. The vehicle description comes from the log's `shoal.sim` metadata when present,
/// else from `fallback`; without either the log is refused.
pub fn read_series(
    path: impl AsRef<Path>,
    config: &FeatureConfig,
    fallback: Option<&VehicleDescription>,
) -> Result<Vec<VehicleSeries>, NeuralError> {
    let path = path.as_ref();
    let log = RunLog::read(path)?;
    let from_log = log
        .summary
        .metadata
        .get("shoal.sim")
        .and_then(|m| m.get("vehicle_description"))
        .map(|text| VehicleDescription::from_toml_str(text))
        .transpose()
        .map_err(|e| NeuralError::Data(format!("{}: vehicle description: {e}", path.display())))?;
    let description = match (&from_log, fallback) {
        (Some(d), _) => d,
        (None, Some(d)) => d,
        (None, None) => {
            return Err(NeuralError::Data(format!(
                "{} has no vehicle description (shoal.sim metadata); name one",
                path.display()
            )));
        }
    };
    let mut builders: BTreeMap<String, SeriesBuilder> = BTreeMap::new();
    for record in &log.records {
        match &record.entry {
            LogEntry::Telemetry { vehicle, telemetry } => {
                builders
                    .entry(vehicle.to_string())
                    .or_default()
                    .push(telemetry);
            }
            LogEntry::Truth { vehicle, truth } => {
                builders
                    .entry(vehicle.to_string())
                    .or_default()
                    .push_truth(truth);
            }
            _ => {}
        }
    }
    Ok(builders
        .into_iter()
        .map(|(vehicle, b)| VehicleSeries {
            vehicle,
            data: b.build(description, config),
        })
        .filter(|s| !s.data.is_empty())
        .collect())
}

/// Splits each series by time: the first `1 - val_fraction` of its samples train, the rest
/// validate (no shuffling across the cut, so neighbouring, correlated samples do not end
/// up on both sides).
pub fn split_by_time(series: &[VehicleSeries], val_fraction: f64) -> (Dataset, Dataset) {
    let n_in = series.first().map_or(8, |s| s.data.inputs_per_sample);
    let (mut train, mut val) = (Dataset::new(n_in), Dataset::new(n_in));
    for s in series {
        let n = s.data.len();
        let cut = ((n as f64) * (1.0 - val_fraction)).round() as usize;
        train.extend(&s.data.slice(0..cut.min(n)));
        val.extend(&s.data.slice(cut.min(n)..n));
    }
    (train, val)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slope_of_a_line() {
        let pts = [(0.0, 1.0), (0.1, 1.3), (0.2, 1.6), (0.3, 1.9)];
        assert!((slope(pts.iter().copied()) - 3.0).abs() < 1e-12);
        assert!(slope([(0.0, 1.0)].iter().copied()).is_nan());
    }
}
