//! Generalized thrust from rotor commands.

use nalgebra::{Vector3, Vector6};
use shoal_protocol::VehicleDescription;

/// Generalized thrust `tau = [X, Y, Z, K, M, N]` (N, N m, SNAME body frame, moments about the
/// body origin) of the rotor commands: `tau = sum_i [d_i; p_i x d_i] T(x_i)`, i.e. the
/// allocation matrix times the Basic-model thrusts `T(x) = basic_gain x |x|`, each clamped to
/// `+-max_thrust_n` (the simulator never exceeds it). Commands are paired with
/// `description.thrusters.units` in order; extra commands or units are ignored, and a
/// non-finite command counts as 0. Allocation-free.
pub fn generalized_thrust(
    description: &VehicleDescription,
    rotor_commands: &[f64],
) -> Vector6<f64> {
    let set = &description.thrusters;
    let mut tau = Vector6::zeros();
    for (unit, &command) in set.units.iter().zip(rotor_commands) {
        if !command.is_finite() {
            continue;
        }
        let thrust = set
            .thrust_from_command(command)
            .clamp(-set.max_thrust_n, set.max_thrust_n);
        let d = Vector3::from(unit.direction_body);
        let m = Vector3::from(unit.position_body_m).cross(&d);
        tau += Vector6::new(d.x, d.y, d.z, m.x, m.y, m.z) * thrust;
    }
    tau
}
