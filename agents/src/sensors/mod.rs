//! Sensor models of the simulated vehicle: seeded, realistic, noise and bias on by default.
//!
//! [`SensorSuiteSim`] turns the simulator's [`TruthSample`]s into the telemetry a real
//! RexROV would publish, following the figures of a [`SensorSuite`] (see its docs for every
//! key and default):
//!
//! | sensor | default rate | model |
//! |---|---|---|
//! | IMU | 50 Hz | specific force and angular rate; white noise `density * sqrt(rate)`, turn-on bias, first-order Gauss-Markov bias (ADIS16448 figures) |
//! | DVL | 7 Hz | body velocity over ground + 0.015 m/s white noise; bottom lock lost in scheduled outages, at random, or out of range of a modelled seabed |
//! | pressure | 10 Hz | `101325 Pa + rho g z` + 3 kPa white noise; depth derived from that pressure (sigma 0.30 m) |
//! | heading | 10 Hz | true yaw + 0.02 rad white noise, wrapped to (-pi, pi] |
//! | acoustic fix | every 10 s | sigma 0.5 m + 0.5 % of slant range per axis; arrives `range / 1500 m/s + 1 s` late; 2 % unflagged outliers of 5-20 m |
//! | GPS | 1 Hz | only while shallower than 0.5 m; 2.5 m horizontal, 5 m vertical sigma |
//! | thrusters | 10 Hz | the rotor commands, exactly; `thrust_n` empty |
//!
//! # Gravity and the accelerometer
//!
//! An accelerometer measures specific force, not acceleration: `f = a - g`, expressed in the
//! body frame. With NED gravity `g_ned = (0, 0, +g)` and `R = ned_from_body`,
//! `f = accel_body - R^T g_ned`, where `accel_body` is [`TruthSample::accel_body_mps2`] (the
//! inertial acceleration of the body origin, gravity not included). A level vehicle at rest
//! therefore reads `(0, 0, -9.81)` (the sensor is pushed up by its support, which in SNAME is
//! -z); pitched nose-up by `theta` at rest it reads `(g sin theta, 0, -g cos theta)`. The gravity
//! magnitude is [`ImuConfig::gravity_mps2`] (keep it equal to the simulator's). The IMU sits at
//! the body origin (no lever arm) and does not sense Earth rotation.
//!
//! # Timing
//!
//! Call [`SensorSuiteSim::sample`] at the simulator rate (100 Hz or faster is best) with
//! non-decreasing stamps. Each sensor fires on its own grid `t_k = round(k / rate)`
//! nanoseconds, anchored at time zero and computed from `k`, so rates are exact and never
//! drift (a 7 Hz DVL gives 420 samples in 60 s). A grid instant that falls between two
//! simulator steps is sampled from truth linearly interpolated to that instant (attitude by
//! normalised quaternion interpolation), so the stamp and the data always agree. The first
//! call positions every grid on its first instant at or after that call's stamp.
//!
//! Every message is stamped with its measurement time. Delays only affect
//! [`TimedTelemetry::arrival_ns`] (acoustic fixes arrive about a second late); the caller
//! holds each message until its arrival time, for instance in an [`ArrivalQueue`]. Each sensor
//! numbers its own messages `0, 1, 2, ...`.
//!
//! # Bottom-lock loss
//!
//! A real DVL keeps pinging when it loses the bottom, so during an outage the DVL still
//! publishes at its rate, with `bottom_lock = false`, a zero velocity and its usual sigma. The
//! estimator must skip those messages, and can count them.
//!
//! # Randomness
//!
//! Every noise source has its own stream from [`crate::stream_rng`] (`sensors/imu/accel`,
//! `sensors/imu/gyro`, `sensors/imu/orientation`, `sensors/dvl`, `sensors/pressure`,
//! `sensors/heading`, `sensors/acoustic`, `sensors/gps`), and each sample draws a fixed number
//! of values whatever happens to it (lock lost, outlier, GPS under water). The same seed
//! therefore gives the same bytes, and changing one sensor (its rate, an outage) never changes
//! another sensor's samples.
//!
//! [`SensorPreset`] gives the sensor side of the standard scenarios (`nominal`,
//! `dvl-outage`, `surface-gps`).

mod dvl;
mod fix;
mod heading;
mod imu;
mod presets;
mod pressure;
mod schedule;
mod thrusters;

use std::collections::BTreeMap;

use nalgebra::Vector3;
use rand_distr::{Distribution, StandardNormal};
use shoal_protocol::{SensorSuite, Telemetry, VehicleError};

#[cfg(doc)]
use shoal_protocol::ImuConfig;

use crate::{SimRng, TruthSample, stream_rng};

pub use presets::{SensorPreset, UnknownSensorPreset};

use dvl::DvlSim;
use fix::{AcousticSim, GpsSim};
use heading::HeadingSim;
use imu::ImuSim;
use pressure::PressureSim;
use schedule::{Schedule, interpolate};
use thrusters::ThrusterStateSim;

/// A telemetry message and the simulated time at which it reaches the receiver.
#[derive(Debug, Clone, PartialEq)]
pub struct TimedTelemetry {
    /// When the message becomes available to the receiver, simulated ns. Equal to the
    /// measurement stamp except for delayed sensors (acoustic fixes, GPS latency).
    pub arrival_ns: u64,
    /// The message; its header stamp is the measurement time.
    pub msg: Telemetry,
}

impl TimedTelemetry {
    /// A message that arrives at its own stamp.
    fn now(msg: Telemetry) -> Self {
        Self {
            arrival_ns: msg.stamp_ns(),
            msg,
        }
    }

    /// Measurement time of the message, ns.
    pub fn stamp_ns(&self) -> u64 {
        self.msg.stamp_ns()
    }
}

/// A model that turns truth at its sample time into (at most) one message.
trait SensorModel: std::fmt::Debug {
    /// `truth.stamp_ns` is the measurement time (a grid instant of the sensor).
    fn measure(&mut self, truth: &TruthSample, rotor_commands: &[f64]) -> Option<TimedTelemetry>;
}

#[derive(Debug)]
struct Channel<S> {
    schedule: Schedule,
    sensor: S,
}

impl<S: SensorModel> Channel<S> {
    fn new(enabled: bool, schedule: Schedule, sensor: S) -> Option<Self> {
        enabled.then_some(Self { schedule, sensor })
    }
}

/// What one call of [`SensorSuiteSim::sample`] sees: the previous and current truth and the
/// rotor commands in effect before and at the current step.
struct Step<'a> {
    prev: Option<&'a TruthSample>,
    prev_commands: &'a [f64],
    truth: &'a TruthSample,
    commands: &'a [f64],
}

impl Step<'_> {
    fn run<S: SensorModel>(&self, channel: &mut Option<Channel<S>>, out: &mut Vec<TimedTelemetry>) {
        let Some(ch) = channel else { return };
        while let Some(t) = ch.schedule.pop_due(self.truth.stamp_ns) {
            let message = match self.prev {
                // Between two simulator steps: interpolated truth, and the commands that
                // were applied over that interval (those of the previous step).
                Some(prev) if t < self.truth.stamp_ns => ch
                    .sensor
                    .measure(&interpolate(prev, self.truth, t), self.prev_commands),
                _ => {
                    let mut at = self.truth.clone();
                    at.stamp_ns = t;
                    ch.sensor.measure(&at, self.commands)
                }
            };
            out.extend(message);
        }
    }
}

/// All the sensors of one simulated vehicle, driven by the simulator's truth.
///
/// ```
/// use nalgebra::Vector3;
/// use shoal_agents::{SensorSuiteSim, TruthSample};
/// use shoal_protocol::{SensorSuite, Telemetry};
///
/// let mut sensors = SensorSuiteSim::new(&SensorSuite::default(), 42, 0).unwrap();
/// let mut out = Vec::new();
/// let mut truth = TruthSample::at_rest(Vector3::new(0.0, 0.0, 20.0), 0.0);
/// for step in 0..100 {
///     truth.stamp_ns = step * 10_000_000; // 100 Hz
///     sensors.sample(&truth, &[0.0; 8], &mut out);
/// }
/// let imu = out.iter().filter(|m| matches!(m.msg, Telemetry::Imu(_))).count();
/// assert_eq!(imu, 50); // 1 s at 50 Hz
/// ```
#[derive(Debug)]
pub struct SensorSuiteSim {
    config: SensorSuite,
    imu: Option<Channel<ImuSim>>,
    dvl: Option<Channel<DvlSim>>,
    pressure: Option<Channel<PressureSim>>,
    heading: Option<Channel<HeadingSim>>,
    acoustic: Option<Channel<AcousticSim>>,
    gps: Option<Channel<GpsSim>>,
    thrusters: Option<Channel<ThrusterStateSim>>,
    prev: Option<TruthSample>,
    prev_commands: Vec<f64>,
}

impl SensorSuiteSim {
    /// Builds the sensors of vehicle `vehicle_index` of a run seeded with `seed`. Turn-on
    /// biases are drawn here. Fails if the suite does not pass [`SensorSuite::validate`].
    pub fn new(suite: &SensorSuite, seed: u64, vehicle_index: u32) -> Result<Self, VehicleError> {
        suite.validate()?;
        let rng = |name: &str| stream_rng(seed, vehicle_index, name);
        let s = suite;
        Ok(Self {
            config: suite.clone(),
            imu: Channel::new(
                s.imu.enabled,
                Schedule::from_rate_hz(s.imu.rate_hz),
                ImuSim::new(&s.imu, seed, vehicle_index),
            ),
            dvl: Channel::new(
                s.dvl.enabled,
                Schedule::from_rate_hz(s.dvl.rate_hz),
                DvlSim::new(&s.dvl, rng("sensors/dvl")),
            ),
            pressure: Channel::new(
                s.pressure.enabled,
                Schedule::from_rate_hz(s.pressure.rate_hz),
                PressureSim::new(&s.pressure, rng("sensors/pressure")),
            ),
            heading: Channel::new(
                s.heading.enabled,
                Schedule::from_rate_hz(s.heading.rate_hz),
                HeadingSim::new(&s.heading, rng("sensors/heading")),
            ),
            acoustic: Channel::new(
                s.acoustic.enabled,
                Schedule::from_period_s(s.acoustic.period_s),
                AcousticSim::new(&s.acoustic, rng("sensors/acoustic")),
            ),
            gps: Channel::new(
                s.gps.enabled,
                Schedule::from_rate_hz(s.gps.rate_hz),
                GpsSim::new(&s.gps, rng("sensors/gps")),
            ),
            thrusters: Channel::new(
                s.thrusters.enabled,
                Schedule::from_rate_hz(s.thrusters.rate_hz),
                ThrusterStateSim::default(),
            ),
            prev: None,
            prev_commands: Vec::new(),
        })
    }

    /// The configuration the sensors were built from.
    pub fn config(&self) -> &SensorSuite {
        &self.config
    }

    /// Runs every sensor whose grid instants fall in `(previous stamp, truth.stamp_ns]` (on the
    /// first call: exactly at `truth.stamp_ns`) and appends their messages to `out`, in
    /// measurement-time order (ties in the order IMU, DVL, pressure, heading, acoustic, GPS,
    /// thrusters). `rotor_commands` are the commands applied from this step on; a thruster
    /// report between two steps carries the previous step's commands. A call whose stamp is
    /// older than the previous one is ignored.
    pub fn sample(
        &mut self,
        truth: &TruthSample,
        rotor_commands: &[f64],
        out: &mut Vec<TimedTelemetry>,
    ) {
        if let Some(prev) = &self.prev {
            if truth.stamp_ns < prev.stamp_ns {
                return;
            }
        } else {
            let t0 = truth.stamp_ns;
            self.for_each_schedule(|s| s.start(t0));
        }
        let start = out.len();
        let step = Step {
            prev: self.prev.as_ref(),
            prev_commands: &self.prev_commands,
            truth,
            commands: rotor_commands,
        };
        step.run(&mut self.imu, out);
        step.run(&mut self.dvl, out);
        step.run(&mut self.pressure, out);
        step.run(&mut self.heading, out);
        step.run(&mut self.acoustic, out);
        step.run(&mut self.gps, out);
        step.run(&mut self.thrusters, out);
        out[start..].sort_by_key(TimedTelemetry::stamp_ns);
        self.prev = Some(truth.clone());
        self.prev_commands.clear();
        self.prev_commands.extend_from_slice(rotor_commands);
    }

    /// The IMU's current total biases `(accelerometer m/s^2, gyro rad/s)`, turn-on plus
    /// drifting part, body frame; `None` without an IMU. Ground truth for bias estimation.
    pub fn imu_biases(&self) -> Option<(Vector3<f64>, Vector3<f64>)> {
        self.imu.as_ref().map(|ch| ch.sensor.biases())
    }

    fn for_each_schedule(&mut self, mut f: impl FnMut(&mut Schedule)) {
        fn apply<S>(c: &mut Option<Channel<S>>, f: &mut impl FnMut(&mut Schedule)) {
            if let Some(c) = c {
                f(&mut c.schedule);
            }
        }
        apply(&mut self.imu, &mut f);
        apply(&mut self.dvl, &mut f);
        apply(&mut self.pressure, &mut f);
        apply(&mut self.heading, &mut f);
        apply(&mut self.acoustic, &mut f);
        apply(&mut self.gps, &mut f);
        apply(&mut self.thrusters, &mut f);
    }
}

/// Holds delayed telemetry until its arrival time; releases it in arrival order (ties in
/// the order pushed), deterministically.
#[derive(Debug, Default, Clone)]
pub struct ArrivalQueue {
    pending: BTreeMap<(u64, u64), TimedTelemetry>,
    pushed: u64,
}

impl ArrivalQueue {
    /// An empty queue.
    pub fn new() -> Self {
        Self::default()
    }

    /// Queues one message.
    pub fn push(&mut self, message: TimedTelemetry) {
        self.pending
            .insert((message.arrival_ns, self.pushed), message);
        self.pushed += 1;
    }

    /// Removes and returns the earliest message that has arrived by `now_ns`.
    pub fn pop_due(&mut self, now_ns: u64) -> Option<TimedTelemetry> {
        let (&(arrival, _), _) = self.pending.first_key_value()?;
        if arrival <= now_ns {
            self.pending.pop_first().map(|(_, m)| m)
        } else {
            None
        }
    }

    /// Arrival time of the next message, ns.
    pub fn next_arrival_ns(&self) -> Option<u64> {
        self.pending.keys().next().map(|&(arrival, _)| arrival)
    }

    /// Number of messages still in flight.
    pub fn len(&self) -> usize {
        self.pending.len()
    }

    /// True when nothing is in flight.
    pub fn is_empty(&self) -> bool {
        self.pending.is_empty()
    }
}

impl Extend<TimedTelemetry> for ArrivalQueue {
    fn extend<I: IntoIterator<Item = TimedTelemetry>>(&mut self, iter: I) {
        for m in iter {
            self.push(m);
        }
    }
}

fn normal(rng: &mut SimRng) -> f64 {
    StandardNormal.sample(rng)
}

fn normal3(rng: &mut SimRng) -> Vector3<f64> {
    let x = normal(rng);
    let y = normal(rng);
    let z = normal(rng);
    Vector3::new(x, y, z)
}

fn to_msg_vector(v: &Vector3<f64>) -> shoal_protocol::Vector3 {
    shoal_protocol::Vector3 {
        x: v.x,
        y: v.y,
        z: v.z,
    }
}

/// Seconds to nanoseconds, rounded (inputs are validated finite and non-negative).
fn s_to_ns(s: f64) -> u64 {
    (s * 1.0e9).round() as u64
}

/// Wraps to (-pi, pi].
fn wrap_pi(a: f64) -> f64 {
    use std::f64::consts::PI;
    let w = (a + PI).rem_euclid(2.0 * PI) - PI;
    if w <= -PI { w + 2.0 * PI } else { w }
}

#[cfg(test)]
mod tests;
