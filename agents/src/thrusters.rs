//! Thrusters: allocation, saturation, rotor dynamics and the thrust they produce.
//!
//! The chain from a controller's wish to the force on the hull:
//!
//! 1. **Allocation.** A desired generalized force `tau = [X, Y, Z, K, M, N]` (body frame, N and
//!    N m about the body origin) is split into per-thruster thrusts `f = B^+ tau`, where `B` is
//!    the 6 x N allocation matrix of the vehicle description (column i = force and moment of
//!    one newton from thruster i) and `B^+` its Moore-Penrose pseudo-inverse, computed once.
//!    For a fully actuated vehicle `B f = tau` exactly, with the smallest `|f|_2`.
//! 2. **Saturation.** If any `|f_i|` exceeds the thrust limit, the whole vector is scaled by
//!    `limit / max |f_i|`: every thrust is within the limit and `B f = s tau` with `s < 1`, so
//!    the direction of `tau` is kept and only its magnitude is lost. [`Allocation`] reports it.
//! 3. **Rotor command.** Each thrust becomes a rotor command by the inverse Basic model
//!    `x = sign(f) sqrt(|f| / gain)`: the set point of the rotor.
//! 4. **Rotor dynamics.** The actual command follows the set point to first order with time
//!    constant `T`, discretised exactly: `x_{k+1} = x_set + (x_k - x_set) exp(-dt / T)`.
//!    These rotor commands are the only thing a real vehicle reports about its thrusters.
//! 5. **Thrust.** Basic model `f_i = gain x_i |x_i|`, and `tau = B f` acts on the hull.

use nalgebra::{DMatrix, Matrix6xX, Vector6};
use shoal_protocol::ThrusterSet;

/// Result of allocating a desired generalized force.
#[derive(Debug, Clone, PartialEq)]
pub struct Allocation {
    /// Thrust per unit after saturation, N.
    pub thrusts_n: Vec<f64>,
    /// True when the unsaturated solution exceeded the thrust limit and was scaled down.
    pub saturated: bool,
    /// Factor applied to the unsaturated solution (1 when not saturated, in (0, 1) otherwise):
    /// the achieved generalized force is `scale * tau`.
    pub scale: f64,
}

/// Maps a desired generalized force to thrusts by the pseudo-inverse of the allocation matrix.
#[derive(Debug, Clone)]
pub struct ThrusterAllocator {
    allocation: Matrix6xX<f64>,
    /// N x 6, row-major access pattern is fine at N <= 16.
    pseudo_inverse: DMatrix<f64>,
    max_thrust_n: f64,
}

impl ThrusterAllocator {
    /// Builds the allocation matrix of `set` and its pseudo-inverse (singular values below
    /// `1e-10` of the largest are treated as zero, so an under-actuated vehicle gets the
    /// least-squares allocation).
    pub fn new(set: &ThrusterSet) -> Self {
        let allocation = set.allocation_matrix();
        let n = allocation.ncols();
        let dynamic = DMatrix::from_column_slice(6, n, allocation.as_slice());
        let svd = dynamic.svd(true, true);
        let sigma_max = svd.singular_values.max();
        let pseudo_inverse = svd
            .pseudo_inverse(1e-10 * sigma_max.max(f64::MIN_POSITIVE))
            .unwrap_or_else(|_| DMatrix::zeros(n, 6));
        Self {
            allocation,
            pseudo_inverse,
            max_thrust_n: set.max_thrust_n,
        }
    }

    /// Number of thrusters.
    pub fn len(&self) -> usize {
        self.allocation.ncols()
    }

    /// Always false for an allocator built from a validated description.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The 6 x N allocation matrix `B`.
    pub fn allocation_matrix(&self) -> &Matrix6xX<f64> {
        &self.allocation
    }

    /// The N x 6 pseudo-inverse `B^+`.
    pub fn pseudo_inverse(&self) -> &DMatrix<f64> {
        &self.pseudo_inverse
    }

    /// Thrust limit per unit, N.
    pub fn max_thrust_n(&self) -> f64 {
        self.max_thrust_n
    }

    /// Thrusts for `tau_body` (N, N m), saturated gracefully (see the module docs).
    /// A non-finite `tau_body` allocates zero thrust and reports saturation.
    pub fn allocate(&self, tau_body: &Vector6<f64>) -> Allocation {
        let n = self.len();
        if !tau_body.iter().all(|v| v.is_finite()) {
            return Allocation {
                thrusts_n: vec![0.0; n],
                saturated: true,
                scale: 0.0,
            };
        }
        let mut thrusts_n: Vec<f64> = (0..n)
            .map(|i| {
                (0..6)
                    .map(|j| self.pseudo_inverse[(i, j)] * tau_body[j])
                    .sum()
            })
            .collect();
        let largest = thrusts_n.iter().fold(0.0_f64, |acc, f| acc.max(f.abs()));
        if largest > self.max_thrust_n {
            let scale = self.max_thrust_n / largest;
            for f in &mut thrusts_n {
                *f = (*f * scale).clamp(-self.max_thrust_n, self.max_thrust_n);
            }
            Allocation {
                thrusts_n,
                saturated: true,
                scale,
            }
        } else {
            Allocation {
                thrusts_n,
                saturated: false,
                scale: 1.0,
            }
        }
    }

    /// Generalized force `B f` of the thrusts `thrusts_n` (N), body frame.
    ///
    /// # Panics
    /// When `thrusts_n.len()` differs from the number of thrusters.
    pub fn generalized_force(&self, thrusts_n: &[f64]) -> Vector6<f64> {
        assert_eq!(thrusts_n.len(), self.len(), "one thrust per thruster");
        let mut tau = Vector6::zeros();
        for (i, f) in thrusts_n.iter().enumerate() {
            tau += self.allocation.column(i) * *f;
        }
        tau
    }
}

/// The thrusters of one vehicle: allocator, rotor states and the Basic thrust model.
#[derive(Debug, Clone)]
pub struct ThrusterBank {
    allocator: ThrusterAllocator,
    basic_gain: f64,
    max_command: f64,
    rotor_time_constant_s: f64,
    setpoints: Vec<f64>,
    commands: Vec<f64>,
    thrusts_n: Vec<f64>,
    cached_dt_s: f64,
    cached_decay: f64,
}

impl ThrusterBank {
    /// Thrusters of `set`, all rotors at rest.
    pub fn new(set: &ThrusterSet) -> Self {
        let n = set.len();
        Self {
            allocator: ThrusterAllocator::new(set),
            basic_gain: set.basic_gain,
            max_command: set.max_command(),
            rotor_time_constant_s: set.rotor_time_constant_s,
            setpoints: vec![0.0; n],
            commands: vec![0.0; n],
            thrusts_n: vec![0.0; n],
            cached_dt_s: f64::NAN,
            cached_decay: 0.0,
        }
    }

    /// The allocator.
    pub fn allocator(&self) -> &ThrusterAllocator {
        &self.allocator
    }

    /// Number of thrusters.
    pub fn len(&self) -> usize {
        self.commands.len()
    }

    /// Always false for a bank built from a validated description.
    pub fn is_empty(&self) -> bool {
        self.commands.is_empty()
    }

    /// Basic model: thrust (N) of rotor command `x`, `gain x |x|`.
    pub fn thrust_from_command(&self, command: f64) -> f64 {
        self.basic_gain * command * command.abs()
    }

    /// Inverse Basic model: rotor command for `thrust_n`.
    pub fn command_for_thrust(&self, thrust_n: f64) -> f64 {
        (thrust_n.abs() / self.basic_gain).sqrt().copysign(thrust_n)
    }

    /// Allocates `tau_body` (saturating gracefully) and sets the rotor set points to the
    /// commands that produce those thrusts. The rotors get there with their own dynamics.
    pub fn command_generalized_force(&mut self, tau_body: &Vector6<f64>) -> Allocation {
        let allocation = self.allocator.allocate(tau_body);
        for (setpoint, f) in self.setpoints.iter_mut().zip(&allocation.thrusts_n) {
            *setpoint = (f.abs() / self.basic_gain).sqrt().copysign(*f);
        }
        allocation
    }

    /// Sets the rotor set points directly, clamped to the command of the thrust limit.
    /// Non-finite values become 0.
    ///
    /// # Panics
    /// When `setpoints.len()` differs from the number of thrusters.
    pub fn set_rotor_setpoints(&mut self, setpoints: &[f64]) {
        assert_eq!(setpoints.len(), self.len(), "one set point per thruster");
        for (dst, src) in self.setpoints.iter_mut().zip(setpoints) {
            *dst = if src.is_finite() {
                src.clamp(-self.max_command, self.max_command)
            } else {
                0.0
            };
        }
    }

    /// Current rotor set points.
    pub fn rotor_setpoints(&self) -> &[f64] {
        &self.setpoints
    }

    /// Current rotor commands: what a real vehicle reports.
    pub fn rotor_commands(&self) -> &[f64] {
        &self.commands
    }

    /// Overwrites the rotor states (e.g. to start a run with the rotors spinning).
    ///
    /// # Panics
    /// When `commands.len()` differs from the number of thrusters.
    pub fn set_rotor_commands(&mut self, commands: &[f64]) {
        assert_eq!(commands.len(), self.len(), "one command per thruster");
        for (dst, src) in self.commands.iter_mut().zip(commands) {
            *dst = if src.is_finite() {
                src.clamp(-self.max_command, self.max_command)
            } else {
                0.0
            };
        }
        self.update_thrusts();
    }

    /// Advances the rotors by `dt_s` seconds: exact first-order response to the set points.
    pub fn step(&mut self, dt_s: f64) {
        if dt_s <= 0.0 {
            return;
        }
        if dt_s != self.cached_dt_s {
            self.cached_dt_s = dt_s;
            self.cached_decay = if self.rotor_time_constant_s > 0.0 {
                (-dt_s / self.rotor_time_constant_s).exp()
            } else {
                0.0
            };
        }
        let decay = self.cached_decay;
        for (command, setpoint) in self.commands.iter_mut().zip(&self.setpoints) {
            *command = setpoint + (*command - setpoint) * decay;
        }
        self.update_thrusts();
    }

    fn update_thrusts(&mut self) {
        for (thrust, x) in self.thrusts_n.iter_mut().zip(&self.commands) {
            *thrust = self.basic_gain * x * x.abs();
        }
    }

    /// Thrust per unit from the current rotor commands, N.
    pub fn thrusts_n(&self) -> &[f64] {
        &self.thrusts_n
    }

    /// Generalized force on the hull from the current rotor commands, body frame (N, N m).
    pub fn generalized_force(&self) -> Vector6<f64> {
        self.allocator.generalized_force(&self.thrusts_n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use shoal_protocol::VehicleDescription;

    fn rexrov() -> VehicleDescription {
        VehicleDescription::load(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../deploy/vehicles/rexrov.toml"
        ))
        .unwrap()
    }

    fn max_abs_diff(a: &Vector6<f64>, b: &Vector6<f64>) -> f64 {
        (a - b).amax()
    }

    proptest! {
        /// Any tau = B f with f inside the box of side limit/sqrt(N) is reproduced: the
        /// minimum-norm solution then has |f'|_inf <= |f'|_2 <= |f|_2 <= limit.
        #[test]
        fn allocation_reproduces_feasible_tau(f in proptest::collection::vec(-1.0..1.0_f64, 8)) {
            let d = rexrov();
            let alloc = ThrusterAllocator::new(&d.thrusters);
            let bound = d.thrusters.max_thrust_n / (8.0_f64).sqrt();
            let f: Vec<f64> = f.iter().map(|x| x * bound).collect();
            let tau = alloc.generalized_force(&f);
            let a = alloc.allocate(&tau);
            prop_assert!(!a.saturated);
            prop_assert_eq!(a.scale, 1.0);
            let achieved = alloc.generalized_force(&a.thrusts_n);
            prop_assert!(max_abs_diff(&achieved, &tau) < 1e-9, "error {}", max_abs_diff(&achieved, &tau));
        }

        /// Over the full thrust box, the allocation either reproduces tau or saturates with the
        /// direction of tau kept and every thrust within the limit.
        #[test]
        fn allocation_is_exact_or_gracefully_saturated(
            f in proptest::collection::vec(-1.0..1.0_f64, 8),
            gain in 0.1..20.0_f64,
        ) {
            let d = rexrov();
            let alloc = ThrusterAllocator::new(&d.thrusters);
            let f: Vec<f64> = f.iter().map(|x| x * d.thrusters.max_thrust_n * gain).collect();
            let tau = alloc.generalized_force(&f);
            let a = alloc.allocate(&tau);
            prop_assert!(a.thrusts_n.iter().all(|t| t.abs() <= d.thrusters.max_thrust_n));
            let achieved = alloc.generalized_force(&a.thrusts_n);
            prop_assert!(max_abs_diff(&achieved, &(tau * a.scale)) < 1e-9 * (1.0 + gain));
            if !a.saturated {
                prop_assert!(max_abs_diff(&achieved, &tau) < 1e-9 * (1.0 + gain));
            } else {
                prop_assert!(a.scale > 0.0 && a.scale < 1.0);
            }
        }
    }

    #[test]
    fn infeasible_tau_saturates_keeping_the_direction() {
        let d = rexrov();
        let alloc = ThrusterAllocator::new(&d.thrusters);
        let tau = Vector6::new(30_000.0, -5_000.0, 8_000.0, 500.0, -900.0, 2_000.0);
        let a = alloc.allocate(&tau);
        assert!(a.saturated);
        assert!(a.scale > 0.0 && a.scale < 1.0);
        let largest = a.thrusts_n.iter().fold(0.0_f64, |m, t| m.max(t.abs()));
        assert!(
            (largest - 2000.0).abs() < 1e-9,
            "the binding thruster is at the limit"
        );
        let achieved = alloc.generalized_force(&a.thrusts_n);
        let cos = achieved.dot(&tau) / (achieved.norm() * tau.norm());
        assert!((cos - 1.0).abs() < 1e-12, "direction kept: cos {cos}");
        assert!((achieved - tau * a.scale).amax() < 1e-9);
    }

    #[test]
    fn pure_surge_is_symmetric_port_and_starboard() {
        let d = rexrov();
        let alloc = ThrusterAllocator::new(&d.thrusters);
        let tau = Vector6::new(1000.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        let a = alloc.allocate(&tau);
        assert!(!a.saturated);
        assert!((alloc.generalized_force(&a.thrusts_n) - tau).amax() < 1e-9);
        let f = &a.thrusts_n;
        // Mirror pairs (y -> -y) share the load equally.
        for (port, starboard) in [(0, 1), (2, 3), (4, 5), (6, 7)] {
            assert!((f[port] - f[starboard]).abs() < 1e-9, "{f:?}");
        }
        // Rear horizontal units push forward, front ones pull (they point backwards).
        assert!(f[4] > 200.0 && f[6] < -200.0, "{f:?}");
    }

    #[test]
    fn rotor_step_response_reaches_63_percent_at_one_time_constant() {
        let d = rexrov();
        let mut bank = ThrusterBank::new(&d.thrusters);
        bank.set_rotor_setpoints(&[1000.0; 8]);
        let dt = 0.01;
        for _ in 0..5 {
            bank.step(dt); // 5 * 0.01 s = T = 0.05 s
        }
        let expected = 1000.0 * (1.0 - (-1.0_f64).exp());
        for c in bank.rotor_commands() {
            assert!((c - expected).abs() < 1e-9, "{c} vs {expected}");
        }
        assert!((expected - 632.12).abs() < 0.01);
        // Exact discretisation: the step size does not matter.
        let mut fine = ThrusterBank::new(&d.thrusters);
        fine.set_rotor_setpoints(&[1000.0; 8]);
        for _ in 0..50 {
            fine.step(0.001);
        }
        assert!((fine.rotor_commands()[0] - expected).abs() < 1e-9);
        // Thrust follows the Basic model of the command.
        assert!((bank.thrusts_n()[3] - 0.00031 * expected * expected).abs() < 1e-9);
    }

    #[test]
    fn commanded_force_is_delivered_once_the_rotors_settle() {
        let d = rexrov();
        let mut bank = ThrusterBank::new(&d.thrusters);
        let tau = Vector6::new(800.0, -300.0, 400.0, 50.0, -80.0, 120.0);
        let a = bank.command_generalized_force(&tau);
        assert!(!a.saturated);
        assert_eq!(bank.generalized_force(), Vector6::zeros());
        for _ in 0..200 {
            bank.step(0.01); // 2 s = 40 time constants
        }
        assert!((bank.generalized_force() - tau).amax() < 1e-9);
        for (c, f) in bank.rotor_commands().iter().zip(&a.thrusts_n) {
            assert!((bank.thrust_from_command(*c) - f).abs() < 1e-9);
        }
    }

    #[test]
    fn set_points_are_clamped_to_the_thrust_limit() {
        let d = rexrov();
        let mut bank = ThrusterBank::new(&d.thrusters);
        bank.set_rotor_setpoints(&[1e6, -1e6, f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0]);
        let max = d.thrusters.max_command();
        assert_eq!(&bank.rotor_setpoints()[..3], &[max, -max, 0.0]);
        bank.set_rotor_commands(&[max; 8]);
        assert!((bank.thrusts_n()[0] - 2000.0).abs() < 1e-9);
    }
}
