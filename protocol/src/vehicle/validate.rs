//! Physical validation of a parsed [`VehicleDescription`]. Every error names the TOML key.

use nalgebra::{Matrix3, Matrix6, SymmetricEigen};

use super::{MAX_THRUSTER_UNITS, VehicleDescription, VehicleError};

/// Relative tolerance on matrix asymmetry, as a fraction of the largest entry. Published
/// added-mass matrices carry rounding asymmetries (RexROV: 10.774 vs 10.775).
const SYMMETRY_RTOL: f64 = 1e-5;
/// Relative tolerance on negative eigenvalues of the added mass (semi-definite check).
const PSD_RTOL: f64 = 1e-9;
/// Tolerance on the length of a thruster direction.
const UNIT_TOL: f64 = 1e-6;

type Result = std::result::Result<(), VehicleError>;

fn finite(key: &str, value: f64) -> Result {
    if value.is_finite() {
        Ok(())
    } else {
        Err(VehicleError::invalid(
            key,
            format!("must be a finite number, got {value}"),
        ))
    }
}

fn positive(key: &str, value: f64) -> Result {
    finite(key, value)?;
    if value > 0.0 {
        Ok(())
    } else {
        Err(VehicleError::invalid(
            key,
            format!("must be > 0, got {value}"),
        ))
    }
}

fn finite_all(key: &str, values: &[f64]) -> Result {
    for (i, v) in values.iter().enumerate() {
        finite(&format!("{key}[{i}]"), *v)?;
    }
    Ok(())
}

fn finite_rows<const N: usize>(key: &str, rows: &[[f64; N]; N]) -> Result {
    for (i, row) in rows.iter().enumerate() {
        finite_all(&format!("{key}[{i}]"), row)?;
    }
    Ok(())
}

fn symmetric<const N: usize>(key: &str, rows: &[[f64; N]; N]) -> Result {
    let scale = rows
        .iter()
        .flatten()
        .fold(0.0_f64, |acc, v| acc.max(v.abs()));
    let tol = SYMMETRY_RTOL * scale;
    for (i, row) in rows.iter().enumerate() {
        for (j, &a) in row.iter().enumerate().skip(i + 1) {
            let b = rows[j][i];
            if (a - b).abs() > tol {
                return Err(VehicleError::invalid(
                    format!("{key}[{i}][{j}]"),
                    format!(
                        "must equal {key}[{j}][{i}] (matrix must be symmetric), got {a} vs {b}"
                    ),
                ));
            }
        }
    }
    Ok(())
}

pub(super) fn validate(d: &VehicleDescription) -> Result {
    if d.name.trim().is_empty() {
        return Err(VehicleError::invalid("name", "must not be empty"));
    }

    // Rigid body.
    let rb = &d.rigid_body;
    positive("rigid_body.mass_kg", rb.mass_kg)?;
    finite_rows("rigid_body.inertia_cg_kgm2", &rb.inertia_cg_kgm2)?;
    symmetric("rigid_body.inertia_cg_kgm2", &rb.inertia_cg_kgm2)?;
    let inertia =
        Matrix3::from_fn(|i, j| 0.5 * (rb.inertia_cg_kgm2[i][j] + rb.inertia_cg_kgm2[j][i]));
    let principal = SymmetricEigen::new(inertia).eigenvalues;
    let min = principal.min();
    if min <= 0.0 {
        return Err(VehicleError::invalid(
            "rigid_body.inertia_cg_kgm2",
            format!("must be positive definite, smallest principal moment is {min}"),
        ));
    }
    let sum = principal.sum();
    let max = principal.max();
    // A real body's principal moments satisfy I1 <= I2 + I3 (with a little slack for rounding).
    if max > (sum - max) * (1.0 + 1e-9) {
        return Err(VehicleError::invalid(
            "rigid_body.inertia_cg_kgm2",
            format!(
                "is not a physical inertia: largest principal moment {max} exceeds the sum of the other two {}",
                sum - max
            ),
        ));
    }
    finite_all("rigid_body.cg_body_m", &rb.cg_body_m)?;
    finite_all("rigid_body.cb_body_m", &rb.cb_body_m)?;
    positive("rigid_body.volume_m3", rb.volume_m3)?;
    positive("rigid_body.fluid_density_kgpm3", rb.fluid_density_kgpm3)?;
    positive("rigid_body.gravity_mps2", rb.gravity_mps2)?;

    // Hydrodynamics.
    let h = &d.hydrodynamics;
    finite_rows("hydrodynamics.added_mass", &h.added_mass)?;
    symmetric("hydrodynamics.added_mass", &h.added_mass)?;
    let added: Matrix6<f64> = h.added_mass_matrix();
    let eig = SymmetricEigen::new(added).eigenvalues;
    let scale = eig.iter().fold(0.0_f64, |acc, v| acc.max(v.abs()));
    if eig.min() < -PSD_RTOL * scale {
        return Err(VehicleError::invalid(
            "hydrodynamics.added_mass",
            format!(
                "must be positive semi-definite (added mass adds inertia), smallest eigenvalue is {}",
                eig.min()
            ),
        ));
    }
    for (name, values) in [
        ("linear_damping", &h.linear_damping),
        ("quadratic_damping", &h.quadratic_damping),
    ] {
        for (i, v) in values.iter().enumerate() {
            let key = format!("hydrodynamics.{name}[{i}]");
            finite(&key, *v)?;
            if *v > 0.0 {
                return Err(VehicleError::invalid(
                    key,
                    format!("must be <= 0 (damping opposes motion), got {v}"),
                ));
            }
        }
    }

    // Thrusters.
    let t = &d.thrusters;
    positive("thrusters.basic_gain", t.basic_gain)?;
    positive("thrusters.max_thrust_n", t.max_thrust_n)?;
    finite("thrusters.rotor_time_constant_s", t.rotor_time_constant_s)?;
    if t.rotor_time_constant_s < 0.0 {
        return Err(VehicleError::invalid(
            "thrusters.rotor_time_constant_s",
            format!("must be >= 0, got {}", t.rotor_time_constant_s),
        ));
    }
    if t.units.is_empty() || t.units.len() > MAX_THRUSTER_UNITS {
        return Err(VehicleError::invalid(
            "thrusters.units",
            format!(
                "must list 1 to {MAX_THRUSTER_UNITS} thrusters, got {}",
                t.units.len()
            ),
        ));
    }
    for (i, unit) in t.units.iter().enumerate() {
        finite_all(
            &format!("thrusters.units[{i}].position_body_m"),
            &unit.position_body_m,
        )?;
        let key = format!("thrusters.units[{i}].direction_body");
        finite_all(&key, &unit.direction_body)?;
        let norm = unit
            .direction_body
            .iter()
            .map(|c| c * c)
            .sum::<f64>()
            .sqrt();
        if (norm - 1.0).abs() > UNIT_TOL {
            return Err(VehicleError::invalid(
                key,
                format!("must be a unit vector, got length {norm}"),
            ));
        }
    }
    d.sensors.validate()
}
