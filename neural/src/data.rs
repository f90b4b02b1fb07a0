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
//!   window (no sensor measures angular acceleration). [`TargetSource::Truth`] takes the
//!   truth column below (simulator logs only; a diagnosis of what target noise costs);
//! - window targets, [`TargetSource::DvlWindow`]: the grid is cut into windows of
//!   `window_s`, one after the other; a window's rows are its grid instants (cell centres)
//!   and its one target is the DVL velocity change across the window over its length (and
//!   the change of the cell-mean gyro z), i.e. the mean acceleration over the window. The
//!   network is trained so that the mean of its outputs on the rows matches it (the
//!   midpoint rule for the integral of the acceleration). The DVL noise then enters once
//!   per window, divided by the window length, instead of through a 0.5 s slope;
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
    /// networks are one to two orders of magnitude closer to the true acceleration in u, v
    /// and w, see docs/neural.md, "Test set").
    #[default]
    Dvl,
    /// The DVL velocity change over a window of [`FeatureConfig::window_s`], divided by
    /// its length: the mean acceleration over the window, which the mean of the network's
    /// outputs on the window's samples is trained to match. Nothing is differentiated
    /// sample by sample, so the DVL noise enters once per window instead of amplified by a
    /// short slope.
    DvlWindow,
    /// The differentiated ground truth (simulator logs only): what noise-free targets would
    /// give, for diagnosis. A real vehicle has no such log.
    Truth,
}

impl TargetSource {
    /// Every source, in command-line order.
    pub const ALL: [Self; 4] = [Self::Imu, Self::Dvl, Self::DvlWindow, Self::Truth];

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Imu => "imu",
            Self::Dvl => "dvl",
            Self::DvlWindow => "dvl-window",
            Self::Truth => "truth",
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
        let lower = s.to_ascii_lowercase();
        Self::ALL
            .into_iter()
            .find(|t| t.name() == lower)
            .ok_or_else(|| {
                format!("unknown target source {s:?} (expected imu, dvl, dvl-window or truth)")
            })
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
    /// Length of a [`TargetSource::DvlWindow`] window, s (rounded to whole grid cells, at
    /// least one). Default 1.
    pub window_s: f64,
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
            window_s: 1.0,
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

    /// Grid samples per target: those of a window for [`TargetSource::DvlWindow`], else 1.
    pub fn rows_per_target(&self) -> usize {
        match self.target {
            TargetSource::DvlWindow => ((self.window_s * self.sample_hz).round() as usize).max(1),
            _ => 1,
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
        let n_in = config.inputs(description.thrusters.units.len());
        let k_rows = config.rows_per_target();
        let mut data = Dataset::windowed(n_in, k_rows);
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
        let grid = Grid {
            series: &self,
            imu_t: self.imu.iter().map(|s| s.t_s).collect(),
            dvl_t: self.dvl.iter().map(|s| s.0).collect(),
            rotor_t: self.rotor.iter().map(|s| s.0).collect(),
            truth_t: self.truth.iter().map(|s| s.0).collect(),
            half_cell: 0.5 * dt,
            half_window,
            g_n: Vector3::new(0.0, 0.0, config.gravity_mps2),
            description,
            config,
        };
        let mut input = vec![0.0; n_in * k_rows];
        let mut truth = vec![[f64::NAN; OUTPUTS]; k_rows];
        if config.target == TargetSource::DvlWindow {
            // Windows of k_rows cells, one after the other: rows at the cell centres,
            // the target from the DVL velocity at the window's two ends (the midpoint rule
            // for the integral of the acceleration).
            let length = k_rows as f64 * dt;
            let mut w = 0u64;
            loop {
                let t0 = start + w as f64 * length;
                w += 1;
                if t0 + length > end {
                    break;
                }
                let rows_ok = (0..k_rows).all(|j| {
                    let row = &mut input[j * n_in..(j + 1) * n_in];
                    grid.row(t0 + (j as f64 + 0.5) * dt, row)
                        .map(|(_, t)| truth[j] = t)
                        .is_some()
                });
                let ends = grid.dvl_at(t0).zip(grid.dvl_at(t0 + length));
                let rates = grid.gyro_mean(t0).zip(grid.gyro_mean(t0 + length));
                let (true, Some((v0, v1)), Some((r0, r1))) = (rows_ok, ends, rates) else {
                    continue;
                };
                let dv = (v1 - v0) / length;
                let target = [dv.x, dv.y, dv.z, (r1 - r0) / length];
                if target.iter().all(|v| v.is_finite()) {
                    data.push_window(&input, target, &truth);
                }
            }
            return data;
        }
        let mut k = 0u64;
        loop {
            let t = start + k as f64 * dt;
            k += 1;
            if t > end {
                break;
            }
            let Some((vel, truth)) = grid.row(t, &mut input) else {
                continue;
            };
            let window = range(&grid.imu_t, t - half_window, t + half_window);
            if window.len() < 3 {
                continue;
            }
            let r_dot = slope(self.imu[window].iter().map(|s| (s.t_s - t, s.gyro.z)));
            let target = match config.target {
                TargetSource::Imu => {
                    let cell = range(&grid.imu_t, t - grid.half_cell, t + grid.half_cell);
                    let mut acc = Vector3::zeros();
                    for s in &self.imu[cell.clone()] {
                        let g_b = s
                            .ned_from_body
                            .map_or(grid.g_n, |q| q.inverse_transform_vector(&grid.g_n));
                        acc += s.accel + g_b - s.gyro.cross(&vel);
                    }
                    let acc = acc / cell.len() as f64;
                    [acc.x, acc.y, acc.z, r_dot]
                }
                TargetSource::Dvl => {
                    let w = range(&grid.dvl_t, t - half_window, t + half_window);
                    if w.len() < 3 {
                        continue;
                    }
                    let pts = &self.dvl[w];
                    let lin =
                        Vector3::from_fn(|a, _| slope(pts.iter().map(|(ts, v)| (ts - t, v[a]))));
                    [lin.x, lin.y, lin.z, r_dot]
                }
                TargetSource::Truth => truth,
                TargetSource::DvlWindow => unreachable!("windows are built above"),
            };
            if target.iter().all(|v| v.is_finite()) {
                data.push(&input, target, truth);
            }
        }
        data
    }
}

/// One vehicle's sorted series and their time stamps, sampled at grid instants.
struct Grid<'a> {
    series: &'a SeriesBuilder,
    imu_t: Vec<f64>,
    dvl_t: Vec<f64>,
    rotor_t: Vec<f64>,
    truth_t: Vec<f64>,
    half_cell: f64,
    half_window: f64,
    g_n: Vector3<f64>,
    description: &'a VehicleDescription,
    config: &'a FeatureConfig,
}

impl Grid<'_> {
    /// DVL velocity at `t`, interpolated between neighbours at most 0.5 s apart (DVL gaps
    /// give none).
    fn dvl_at(&self, t: f64) -> Option<Vector3<f64>> {
        let i = self.dvl_t.partition_point(|&s| s <= t);
        if i == 0 || i >= self.dvl_t.len() || self.dvl_t[i] - self.dvl_t[i - 1] > 0.5 {
            return None;
        }
        let (t0, v0) = self.series.dvl[i - 1];
        let (t1, v1) = self.series.dvl[i];
        Some(v0 + (v1 - v0) * ((t - t0) / (t1 - t0)))
    }

    /// Mean gyro z over the grid cell centred on `t`.
    fn gyro_mean(&self, t: f64) -> Option<f64> {
        let cell = range(&self.imu_t, t - self.half_cell, t + self.half_cell);
        if cell.is_empty() {
            return None;
        }
        let n = cell.len() as f64;
        Some(self.series.imu[cell].iter().map(|s| s.gyro.z).sum::<f64>() / n)
    }

    /// The network inputs at `t` into `input` (velocities, r, thrust or rotor commands),
    /// with the DVL velocity and the true acceleration (NaN without truth); `None` where a
    /// sensor has no data close enough or an input is not finite.
    fn row(&self, t: f64, input: &mut [f64]) -> Option<(Vector3<f64>, [f64; OUTPUTS])> {
        let vel = self.dvl_at(t)?;
        // Latest rotor commands, at most 1 s old.
        let j = self.rotor_t.partition_point(|&s| s <= t);
        if j == 0 || t - self.rotor_t[j - 1] > 1.0 {
            return None;
        }
        let cmds = &self.series.rotor[j - 1].1;
        // The derivative windows of the per-sample targets need IMU samples around t too.
        if range(&self.imu_t, t - self.half_window, t + self.half_window).len() < 3 {
            return None;
        }
        let r = self.gyro_mean(t)?;
        let truth = {
            let w = range(&self.truth_t, t - 0.15, t + 0.15);
            if w.len() >= 2 {
                let pts = &self.series.truth[w];
                std::array::from_fn(|a| slope(pts.iter().map(|(ts, v)| (ts - t, v[a]))))
            } else {
                [f64::NAN; OUTPUTS]
            }
        };
        let input = &mut input[..self.config.inputs(self.description.thrusters.units.len())];
        input[..4].copy_from_slice(&[vel.x, vel.y, vel.z, r]);
        match self.config.input_kind {
            InputKind::Thrust => {
                let tau = generalized_thrust(self.description, cmds);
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
        input.iter().all(|v| v.is_finite()).then_some((vel, truth))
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
    let (n_in, k_rows) = series.first().map_or((8, 1), |s| {
        (s.data.inputs_per_sample, s.data.rows_per_target)
    });
    let (mut train, mut val) = (
        Dataset::windowed(n_in, k_rows),
        Dataset::windowed(n_in, k_rows),
    );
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

    /// Noise-free telemetry of a smooth manoeuvre, 0-30 s: IMU 50 Hz, DVL 7 Hz, rotor
    /// commands 10 Hz, truth 100 Hz.
    fn smooth_series() -> SeriesBuilder {
        let vel = |t: f64| {
            Vector3::new(
                0.5 + 0.3 * (0.4 * t).sin(),
                0.2 * (0.3 * t).cos(),
                0.05 * t.sin(),
            )
        };
        let r = |t: f64| 0.1 * (0.5 * t).sin();
        let mut b = SeriesBuilder::default();
        for i in 0..1500 {
            let t_s = i as f64 / 50.0;
            b.imu.push(ImuSample {
                t_s,
                accel: Vector3::new(0.0, 0.0, -9.81),
                gyro: Vector3::new(0.0, 0.0, r(t_s)),
                ned_from_body: None,
            });
        }
        for i in 0..210 {
            let t = i as f64 / 7.0;
            b.dvl.push((t, vel(t)));
        }
        for i in 0..300 {
            b.rotor.push((i as f64 / 10.0, vec![0.0; 8]));
        }
        for i in 0..3000 {
            let t = i as f64 / 100.0;
            let v = vel(t);
            b.truth.push((t, [v.x, v.y, v.z, r(t)]));
        }
        b
    }

    #[test]
    fn window_targets_are_the_mean_acceleration_over_their_rows() {
        let desc = VehicleDescription::builtin_or_file("rexrov").unwrap();
        let config = FeatureConfig {
            target: TargetSource::DvlWindow,
            ..FeatureConfig::default()
        };
        assert_eq!(config.rows_per_target(), 10);
        let data = smooth_series().build(&desc, &config);
        assert_eq!(data.rows_per_target, 10);
        // 1 s windows one after the other over the 29.4 s the sensors overlap.
        assert!((27..=29).contains(&data.len()), "{} windows", data.len());
        assert_eq!(data.rows(), 10 * data.len());
        for i in 0..data.len() {
            let rows = data.rows_of(i);
            for k in 0..OUTPUTS {
                // The truth column is each row's own acceleration; the window target must
                // be their mean (midpoint rule), up to the DVL's linear interpolation.
                let mean = data.truth[rows.clone()].iter().map(|t| t[k]).sum::<f64>() / 10.0;
                assert!(
                    (data.targets[i][k] - mean).abs() < 1e-3,
                    "window {i} DOF {k}: target {} vs mean truth {mean}",
                    data.targets[i][k]
                );
            }
            // Consecutive rows are one grid cell apart, so their surge inputs differ.
            assert_ne!(data.input(rows.start)[0], data.input(rows.start + 1)[0]);
        }
        // The per-sample targets of the same series: one row each, near the truth too.
        let per_sample = smooth_series().build(&desc, &FeatureConfig::default());
        assert_eq!(per_sample.rows_per_target, 1);
        assert!(per_sample.len() > 280);
        let truth_target = smooth_series().build(
            &desc,
            &FeatureConfig {
                target: TargetSource::Truth,
                ..FeatureConfig::default()
            },
        );
        assert_eq!(truth_target.len(), per_sample.len());
        assert_eq!(truth_target.targets, truth_target.truth);
    }

    #[test]
    fn target_names_round_trip() {
        for t in TargetSource::ALL {
            assert_eq!(t.name().parse::<TargetSource>().unwrap(), t);
        }
        assert!("imu-window".parse::<TargetSource>().is_err());
    }

    #[test]
    fn slope_of_a_line() {
        let pts = [(0.0, 1.0), (0.1, 1.3), (0.2, 1.6), (0.3, 1.9)];
        assert!((slope(pts.iter().copied()) - 3.0).abs() < 1e-12);
        assert!(slope([(0.0, 1.0)].iter().copied()).is_nan());
    }
}
