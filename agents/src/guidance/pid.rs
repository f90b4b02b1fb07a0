//! PID loops and the RexROV velocity controller that turns set points into the body-frame
//! generalized force tau = [X, Y, Z, K, M, N] (N, N m) handed to thruster allocation.
//!
//! Structure: four inner velocity loops (surge u, sway v, heave w, yaw rate r), each a PID on
//! the measured body velocity plus a feed-forward of the damping expected at the set speed
//! (`D_lin * nu_ref + D_quad * |nu_ref| * nu_ref`), the net buoyancy (heave) and the
//! Coriolis/centripetal terms of a turn (sway `(m + A11) u r`, surge `-(m + A22) v r`). Outer
//! loops: depth -> heave speed (PID) and heading -> yaw rate (P). Roll and pitch moments are
//! a small rate damping only (RexROV is passively stable in roll and pitch).

use std::f64::consts::PI;

use nalgebra::Vector6;
use serde::{Deserialize, Serialize};

/// Gains and limits of one PID loop. Units follow the loop: output units per unit of error
/// (`kp`), per unit of error and second (`ki`), per unit of error rate (`kd`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PidGains {
    /// Proportional gain.
    pub kp: f64,
    /// Integral gain, per second.
    pub ki: f64,
    /// Derivative gain (acts on the measurement, not the error), seconds.
    pub kd: f64,
    /// Bound on the integral term's contribution, output units.
    pub integral_limit: f64,
    /// Bound on the total output (feed-forward included), output units.
    pub output_limit: f64,
    /// Time constant of the first-order filter on the derivative, seconds (0 = none).
    #[serde(default)]
    pub derivative_filter_s: f64,
}

impl PidGains {
    /// A PI loop with the integral limited to `integral_limit` and output to `output_limit`.
    pub const fn pi(kp: f64, ki: f64, integral_limit: f64, output_limit: f64) -> Self {
        Self {
            kp,
            ki,
            kd: 0.0,
            integral_limit,
            output_limit,
            derivative_filter_s: 0.0,
        }
    }
}

/// A PID loop with derivative on measurement and anti-windup by conditional integration
/// (the integral does not grow while the output is saturated in the error's direction) plus
/// a hard bound on the integral term.
#[derive(Debug, Clone, PartialEq)]
pub struct Pid {
    gains: PidGains,
    integral: f64,
    prev_measurement: Option<f64>,
    derivative: f64,
    output: f64,
}

impl Pid {
    /// A loop at rest (zero integral).
    pub fn new(gains: PidGains) -> Self {
        Self {
            gains,
            integral: 0.0,
            prev_measurement: None,
            derivative: 0.0,
            output: 0.0,
        }
    }

    /// The loop's gains.
    pub fn gains(&self) -> &PidGains {
        &self.gains
    }

    /// Current integral term, output units.
    pub fn integral(&self) -> f64 {
        self.integral
    }

    /// Last output, output units.
    pub fn output(&self) -> f64 {
        self.output
    }

    /// Clears the integral and derivative memory.
    pub fn reset(&mut self) {
        self.integral = 0.0;
        self.prev_measurement = None;
        self.derivative = 0.0;
        self.output = 0.0;
    }

    /// One step: error `setpoint - measurement`, plus `feedforward`, over `dt_s` seconds.
    pub fn update(&mut self, setpoint: f64, measurement: f64, feedforward: f64, dt_s: f64) -> f64 {
        self.update_with_error(setpoint - measurement, measurement, feedforward, dt_s)
    }

    /// One step with an explicit `error` (e.g. a wrapped angle); the derivative still acts on
    /// `measurement`. Non-finite inputs or `dt_s <= 0` return the previous output unchanged.
    pub fn update_with_error(
        &mut self,
        error: f64,
        measurement: f64,
        feedforward: f64,
        dt_s: f64,
    ) -> f64 {
        if !(dt_s > 0.0 && error.is_finite() && measurement.is_finite() && feedforward.is_finite())
        {
            return self.output;
        }
        let g = self.gains;
        if let Some(prev) = self.prev_measurement {
            let raw = (measurement - prev) / dt_s;
            let a = if g.derivative_filter_s > 0.0 {
                dt_s / (g.derivative_filter_s + dt_s)
            } else {
                1.0
            };
            self.derivative += a * (raw - self.derivative);
        }
        self.prev_measurement = Some(measurement);
        let p = g.kp * error;
        let d = -g.kd * self.derivative;
        let unsat = feedforward + p + self.integral + d;
        let saturated_same_way = unsat.abs() >= g.output_limit && unsat * error > 0.0;
        if !saturated_same_way {
            self.integral =
                (self.integral + g.ki * error * dt_s).clamp(-g.integral_limit, g.integral_limit);
        }
        self.output = (feedforward + p + self.integral + d).clamp(-g.output_limit, g.output_limit);
        self.output
    }
}

/// Body-velocity set point: what the inner loops track.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct VelocitySetpoint {
    /// Surge speed u, m/s.
    pub surge_mps: f64,
    /// Sway speed v (positive to starboard), m/s.
    pub sway_mps: f64,
    /// Heave speed w (positive down), m/s.
    pub heave_mps: f64,
    /// Yaw rate r (positive clockwise seen from above), rad/s.
    pub yaw_rate_radps: f64,
}

/// Gains, limits and feed-forward coefficients of the RexROV controller. Defaults are tuned
/// for RexROV (mass 1862.87 kg, added mass 780/1222/3660 kg, Izz + N_rdot 915 kg m^2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerConfig {
    /// Surge speed loop: m/s -> X, N.
    pub surge: PidGains,
    /// Sway speed loop: m/s -> Y, N.
    pub sway: PidGains,
    /// Heave speed loop: m/s -> Z, N.
    pub heave: PidGains,
    /// Yaw rate loop: rad/s -> N, N m.
    pub yaw_rate: PidGains,
    /// Depth loop: m -> heave speed set point, m/s (its output limit is the largest commanded
    /// heave speed).
    pub depth: PidGains,
    /// Heading loop gain: yaw rate set point per radian of heading error, 1/s (used when
    /// holding a heading, e.g. after the course is finished).
    pub heading_kp_per_s: f64,
    /// Largest yaw rate set point from the heading loop, rad/s.
    pub max_yaw_rate_radps: f64,
    /// Linear damping magnitudes for the feed-forward, (u, v, w, r): N s/m, N s/m, N s/m,
    /// N m s/rad. RexROV: 74.82, 69.48, 728.4, 105.
    pub linear_damping: [f64; 4],
    /// Quadratic damping magnitudes for the feed-forward, (u, v, w, r): N s^2/m^2 (N m s^2/rad^2
    /// for r). RexROV: 748.22, 992.53, 1821.01, 523.27.
    pub quadratic_damping: [f64; 4],
    /// Mass in the sway Coriolis feed-forward `Y += k * u * r`, kg (RexROV m + A11).
    pub sway_coriolis_mass_kg: f64,
    /// Mass in the surge Coriolis feed-forward `X -= k * v * r`, kg (RexROV m + A22).
    pub surge_coriolis_mass_kg: f64,
    /// Net buoyancy B - W, N (positive: the vehicle floats up); added to Z to hold depth.
    pub net_buoyancy_n: f64,
    /// Roll and pitch rate damping: K = -c p, M = -c q, N m s/rad.
    pub roll_pitch_damping_nms: f64,
    /// Roll and pitch stiffness added to the vehicle's own hydrostatic restoring moment
    /// (RexROV: B * 0.3 m = 5.6 kN m/rad): K = -k roll, M = -k pitch, N m/rad (0 = passive).
    pub roll_pitch_stiffness_nm_per_rad: f64,
    /// Bounds on |tau| per axis [X, Y, Z, K, M, N], N and N m.
    pub tau_limit: [f64; 6],
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            surge: PidGains::pi(2000.0, 400.0, 600.0, 1500.0),
            sway: PidGains::pi(2000.0, 400.0, 600.0, 1500.0),
            heave: PidGains::pi(3000.0, 600.0, 800.0, 3000.0),
            yaw_rate: PidGains::pi(1500.0, 300.0, 300.0, 2000.0),
            depth: PidGains {
                kp: 0.25,
                ki: 0.01,
                kd: 0.0,
                integral_limit: 0.05,
                output_limit: 0.3,
                derivative_filter_s: 0.0,
            },
            heading_kp_per_s: 0.5,
            max_yaw_rate_radps: 0.3,
            linear_damping: [74.82, 69.48, 728.4, 105.0],
            quadratic_damping: [748.22, 992.53, 1821.01, 523.27],
            sway_coriolis_mass_kg: 1862.87 + 779.79,
            surge_coriolis_mass_kg: 1862.87 + 1222.0,
            net_buoyancy_n: 263.5,
            roll_pitch_damping_nms: 200.0,
            roll_pitch_stiffness_nm_per_rad: 0.0,
            tau_limit: [1500.0, 1500.0, 3000.0, 1000.0, 1000.0, 2000.0],
        }
    }
}

/// Wraps an angle to (-pi, pi], radians.
pub fn wrap_angle_rad(a: f64) -> f64 {
    let w = (a + PI).rem_euclid(2.0 * PI) - PI;
    if w <= -PI { w + 2.0 * PI } else { w }
}

/// Measured state the inner loops need: body velocities in SNAME body axes and attitude.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct BodyRates {
    /// (u, v, w), m/s.
    pub velocity_mps: [f64; 3],
    /// (p, q, r), rad/s.
    pub angular_rate_radps: [f64; 3],
    /// (roll, pitch), radians.
    pub roll_pitch_rad: [f64; 2],
}

/// The RexROV controller: velocity loops with feed-forward, depth and heading outer loops.
#[derive(Debug, Clone)]
pub struct Controller {
    config: ControllerConfig,
    surge: Pid,
    sway: Pid,
    heave: Pid,
    yaw_rate: Pid,
    depth: Pid,
}

impl Controller {
    /// A controller at rest.
    pub fn new(config: ControllerConfig) -> Self {
        Self {
            surge: Pid::new(config.surge),
            sway: Pid::new(config.sway),
            heave: Pid::new(config.heave),
            yaw_rate: Pid::new(config.yaw_rate),
            depth: Pid::new(config.depth),
            config,
        }
    }

    /// The controller's configuration.
    pub fn config(&self) -> &ControllerConfig {
        &self.config
    }

    /// Clears every loop's integral and derivative memory.
    pub fn reset(&mut self) {
        for pid in [
            &mut self.surge,
            &mut self.sway,
            &mut self.heave,
            &mut self.yaw_rate,
            &mut self.depth,
        ] {
            pid.reset();
        }
    }

    /// Depth loop: heave speed set point (m/s, positive down) to reach `depth_ref_m` from
    /// `depth_m` (metres, positive down).
    pub fn depth_to_heave(&mut self, depth_ref_m: f64, depth_m: f64, dt_s: f64) -> f64 {
        self.depth.update(depth_ref_m, depth_m, 0.0, dt_s)
    }

    /// Heading loop: yaw rate set point (rad/s) to turn from `yaw_rad` to `heading_ref_rad`
    /// the short way round.
    pub fn heading_to_yaw_rate(&self, heading_ref_rad: f64, yaw_rad: f64) -> f64 {
        let e = wrap_angle_rad(heading_ref_rad - yaw_rad);
        let m = self.config.max_yaw_rate_radps;
        (self.config.heading_kp_per_s * e).clamp(-m, m)
    }

    /// Damping feed-forward for DOF `i` (0 = u, 1 = v, 2 = w, 3 = r) at speed `x`.
    fn damping_ff(&self, i: usize, x: f64) -> f64 {
        self.config.linear_damping[i] * x + self.config.quadratic_damping[i] * x.abs() * x
    }

    /// Inner loops: body-frame tau [X, Y, Z, K, M, N] (N, N m) to track `sp` given the
    /// measured body velocities, over a step of `dt_s` seconds.
    pub fn velocity_tau(
        &mut self,
        sp: &VelocitySetpoint,
        meas: &BodyRates,
        dt_s: f64,
    ) -> Vector6<f64> {
        let c = &self.config;
        let [u, v, w] = meas.velocity_mps;
        let [p, q, r] = meas.angular_rate_radps;
        let ff_x = self.damping_ff(0, sp.surge_mps) - c.surge_coriolis_mass_kg * v * r;
        let ff_y = self.damping_ff(1, sp.sway_mps) + c.sway_coriolis_mass_kg * u * r;
        let ff_z = self.damping_ff(2, sp.heave_mps) + c.net_buoyancy_n;
        let ff_n = self.damping_ff(3, sp.yaw_rate_radps);
        let k_rp = c.roll_pitch_damping_nms;
        let k_att = c.roll_pitch_stiffness_nm_per_rad;
        let [roll, pitch] = meas.roll_pitch_rad;
        let lim = c.tau_limit;
        let tau = Vector6::new(
            self.surge.update(sp.surge_mps, u, ff_x, dt_s),
            self.sway.update(sp.sway_mps, v, ff_y, dt_s),
            self.heave.update(sp.heave_mps, w, ff_z, dt_s),
            -k_rp * p - k_att * roll,
            -k_rp * q - k_att * pitch,
            self.yaw_rate.update(sp.yaw_rate_radps, r, ff_n, dt_s),
        );
        Vector6::from_fn(|i, _| {
            if tau[i].is_finite() {
                tau[i].clamp(-lim[i], lim[i])
            } else {
                0.0
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// First-order plant m x' = f - d x, integrated with explicit Euler.
    fn simulate(pid: &mut Pid, m: f64, d: f64, setpoint: f64, t_end: f64) -> Vec<(f64, f64)> {
        let dt = 0.02;
        let mut x = 0.0;
        let mut out = Vec::new();
        let mut t = 0.0;
        while t < t_end {
            let f = pid.update(setpoint, x, 0.0, dt);
            x += dt * (f - d * x) / m;
            t += dt;
            out.push((t, x));
        }
        out
    }

    #[test]
    fn pi_step_reaches_setpoint_without_steady_error() {
        // Surge of RexROV linearised at 0.5 m/s: m = 2643 kg, d = 75 + 2 * 748 * 0.5.
        let g = ControllerConfig::default().surge;
        let mut pid = Pid::new(g);
        let trace = simulate(&mut pid, 2642.66, 823.0, 0.5, 60.0);
        let at = |t: f64| trace.iter().find(|(tt, _)| *tt >= t).unwrap().1;
        // P alone would settle at kp/(kp + d) = 71 % of the step; the integral removes the rest.
        assert!(at(5.0) > 0.4, "{}", at(5.0));
        assert!((at(60.0) - 0.5).abs() < 0.005, "{}", at(60.0));
        let peak = trace.iter().map(|p| p.1).fold(0.0, f64::max);
        assert!(peak < 0.5 * 1.10, "overshoot: peak {peak}");
        // Steady state: the integral carries the damping force d * 0.5.
        assert!(
            (pid.integral() - 823.0 * 0.5).abs() < 5.0,
            "{}",
            pid.integral()
        );
    }

    #[test]
    fn proportional_only_step_and_output_limit() {
        let mut pid = Pid::new(PidGains::pi(10.0, 0.0, 0.0, 4.0));
        assert_eq!(pid.update(0.3, 0.0, 0.0, 0.1), 3.0);
        assert_eq!(pid.update(1.0, 0.0, 0.0, 0.1), 4.0);
        assert_eq!(pid.update(-1.0, 0.0, 0.5, 0.1), -4.0);
        assert_eq!(pid.update(0.0, 0.0, 0.5, 0.1), 0.5); // feed-forward passes through
        // Bad dt or NaN: previous output, no state change.
        assert_eq!(pid.update(1.0, 0.0, 0.0, 0.0), 0.5);
        assert_eq!(pid.update(f64::NAN, 0.0, 0.0, 0.1), 0.5);
    }

    #[test]
    fn anti_windup_stops_integration_while_saturated() {
        let mut pid = Pid::new(PidGains::pi(1.0, 1.0, 100.0, 2.0));
        // Error 5 saturates the output (P alone is 5 > 2): no integration at all.
        for _ in 0..100 {
            assert_eq!(pid.update(5.0, 0.0, 0.0, 0.1), 2.0);
        }
        assert_eq!(pid.integral(), 0.0);
        // Below saturation the integral grows 1 * 1.0 * 0.1 per step...
        pid.update(1.0, 0.0, 0.0, 0.1);
        assert!((pid.integral() - 0.1).abs() < 1e-12);
        // ... and is clamped by integral_limit.
        let mut pid = Pid::new(PidGains::pi(0.0, 1.0, 0.25, 10.0));
        for _ in 0..100 {
            pid.update(1.0, 0.0, 0.0, 0.1);
        }
        assert_eq!(pid.integral(), 0.25);
        // Once the error reverses it unwinds immediately.
        pid.update(-1.0, 0.0, 0.0, 0.1);
        assert!((pid.integral() - 0.15).abs() < 1e-12);
    }

    #[test]
    fn derivative_acts_on_measurement_not_setpoint() {
        let gains = PidGains {
            kp: 0.0,
            ki: 0.0,
            kd: 2.0,
            integral_limit: 0.0,
            output_limit: 100.0,
            derivative_filter_s: 0.0,
        };
        let mut pid = Pid::new(gains);
        assert_eq!(pid.update(0.0, 1.0, 0.0, 0.1), 0.0);
        // A set point step gives no derivative kick.
        assert_eq!(pid.update(10.0, 1.0, 0.0, 0.1), 0.0);
        // The measurement rising at 2 units/s gives -kd * 2 = -4.
        assert!((pid.update(10.0, 1.2, 0.0, 0.1) + 4.0).abs() < 1e-9);
        // With a 0.1 s filter and 0.1 s steps, half of the new rate comes through.
        let mut pid = Pid::new(PidGains {
            derivative_filter_s: 0.1,
            ..gains
        });
        pid.update(0.0, 0.0, 0.0, 0.1);
        assert!((pid.update(0.0, 0.2, 0.0, 0.1) + 2.0).abs() < 1e-9);
    }

    #[test]
    fn controller_feedforward_and_heading_loop() {
        let cfg = ControllerConfig::default();
        let mut c = Controller::new(cfg.clone());
        let sp = VelocitySetpoint {
            surge_mps: 0.8,
            sway_mps: 0.0,
            heave_mps: 0.0,
            yaw_rate_radps: 0.1,
        };
        // Vehicle already at the set point: output is pure feed-forward (first step, P = 0
        // and the integral is only ki * 0 * dt).
        let meas = BodyRates {
            velocity_mps: [0.8, 0.0, 0.0],
            angular_rate_radps: [0.05, -0.02, 0.1],
            roll_pitch_rad: [0.1, -0.1],
        };
        let tau = c.velocity_tau(&sp, &meas, 0.05);
        assert!((tau[0] - (74.82 * 0.8 + 748.22 * 0.64)).abs() < 1e-9);
        assert!((tau[1] - (1862.87 + 779.79) * 0.8 * 0.1).abs() < 1e-9);
        assert!((tau[2] - 263.5).abs() < 1e-9);
        assert!((tau[3] + 200.0 * 0.05).abs() < 1e-12);
        assert!((tau[4] - 200.0 * 0.02).abs() < 1e-12);
        assert!((tau[5] - (105.0 * 0.1 + 523.27 * 0.01)).abs() < 1e-9);
        // Heading: shortest way round, limited.
        assert!((c.heading_to_yaw_rate(0.2, 0.0) - 0.1).abs() < 1e-12);
        // From 3 rad to -3 rad is +0.283 rad the short way (clockwise), and back.
        let short = 2.0 * PI - 6.0;
        assert!((c.heading_to_yaw_rate(-3.0, 3.0) - 0.5 * short).abs() < 1e-12);
        assert!((c.heading_to_yaw_rate(3.0, -3.0) + 0.5 * short).abs() < 1e-12);
        assert!((c.heading_to_yaw_rate(2.0, -0.5) - 0.3).abs() < 1e-12);
        // Depth: 2 m too shallow -> descend (positive w), limited to 0.3 m/s.
        let w = c.depth_to_heave(22.0, 20.0, 0.05);
        assert!((w - 0.3).abs() < 1e-12);
        assert!((wrap_angle_rad(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_angle_rad(-PI) - PI).abs() < 1e-12);
        assert!((wrap_angle_rad(-0.5) + 0.5).abs() < 1e-12);
    }

    #[test]
    fn config_rejects_unknown_fields_and_fills_defaults() {
        let c: ControllerConfig = toml::from_str("heading_kp_per_s = 0.7").unwrap();
        assert_eq!(c.heading_kp_per_s, 0.7);
        assert_eq!(c.surge, ControllerConfig::default().surge);
        let e = toml::from_str::<ControllerConfig>("heading_kp = 0.7").unwrap_err();
        assert!(e.to_string().contains("unknown field `heading_kp`"), "{e}");
        let e = toml::from_str::<ControllerConfig>("[surge]\nkp = 1.0\nki = 0.0\nintegral_limit = 1.0\noutput_limit = 1.0\nkd = 0.0\nfoo = 1").unwrap_err();
        assert!(e.to_string().contains("foo"), "{e}");
    }
}
