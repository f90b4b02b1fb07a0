//! Vehicle descriptions: the physical parameters of one vehicle, read from TOML.
//!
//! The same file format serves two readers: the simulator, which treats it as the truth, and
//! the estimator, which treats it as its belief about the vehicle (the starting point that
//! online identification then corrects). Shipped examples live in `deploy/vehicles/`:
//! `rexrov.toml` (UUV Simulator's values, the truth) and `rexrov-nominal.toml` (the rounded
//! "first configuration" model).
//!
//! # Frames and conventions
//!
//! * Body frame: SNAME, x forward, y starboard, z down, origin at the body reference point
//!   (the CG for RexROV). Every vector in the file is in this frame.
//! * World frame: NED (x north, y east, z down).
//! * Generalized velocity `nu = [u, v, w, p, q, r]` (m/s, rad/s) and generalized force
//!   `tau = [X, Y, Z, K, M, N]` (N, N m, moments about the body origin).
//! * Added mass is the positive-definite matrix `M_A` (so the inertia term is `M_RB + M_A`,
//!   not Fossen's `-X_u_dot` sign form). Damping coefficients are negative: the damping force
//!   is `tau_D,i = D_lin,i nu_i + D_quad,i |nu_i| nu_i`, which opposes motion.
//! * Thrusters store position and unit thrust direction in the body frame. Sources that use
//!   the z-up body frame of Gazebo/URDF (x forward, y left, z up) are converted by negating
//!   y and z; see `deploy/vehicles/rexrov.toml` for the worked conversion.
//!
//! # Loading
//!
//! [`VehicleDescription::from_toml_str`] and [`VehicleDescription::load`] parse (unknown keys
//! are errors, reported with the TOML crate's message naming key and line) and then run
//! [`VehicleDescription::validate`], whose errors name the offending key, for example
//! `hydrodynamics.linear_damping[2] must be <= 0 (damping opposes motion), got 5`.

mod sensors;
mod validate;

pub use sensors::*;

use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Matrix6, Matrix6xX, UnitQuaternion, Vector3, Vector6};
use serde::{Deserialize, Serialize};

/// Most thrusters a description may list: as many as a `ThrusterState` message carries.
pub const MAX_THRUSTER_UNITS: usize = crate::MAX_THRUSTERS;

/// Errors from loading or validating a vehicle description.
#[derive(Debug, thiserror::Error)]
pub enum VehicleError {
    /// The file could not be read.
    #[error("cannot read vehicle description {path}: {source}")]
    Io {
        /// The file that was being read.
        path: PathBuf,
        /// The operating-system error.
        #[source]
        source: std::io::Error,
    },
    /// TOML syntax error, wrong type, missing key or unknown key. The message is the TOML
    /// crate's, which names the key and the line.
    #[error("{origin}: {source}")]
    Parse {
        /// Where the text came from (a path, or `<string>`).
        origin: String,
        /// The TOML parser's error.
        #[source]
        source: toml::de::Error,
    },
    /// The description parsed but is physically invalid. `key` is the dotted TOML path of the
    /// offending value (with `[i]` indices), `message` says what is wrong with it.
    #[error("{key} {message}")]
    Invalid {
        /// Dotted key path, e.g. `hydrodynamics.linear_damping[2]`.
        key: String,
        /// What is wrong, e.g. `must be <= 0 (damping opposes motion), got 5`.
        message: String,
    },
    /// The description could not be written as TOML.
    #[error("cannot serialize vehicle description: {0}")]
    Serialize(#[from] toml::ser::Error),
}

impl VehicleError {
    pub(crate) fn invalid(key: impl Into<String>, message: impl Into<String>) -> Self {
        Self::Invalid {
            key: key.into(),
            message: message.into(),
        }
    }
}

/// Everything the simulator and the estimator need to know about one vehicle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleDescription {
    /// Human-readable model name, e.g. `rexrov`.
    pub name: String,
    /// Mass properties, buoyancy and the fluid it floats in.
    pub rigid_body: RigidBody,
    /// Added mass and damping: the part identification replaces at run time.
    pub hydrodynamics: HydroCoefficients,
    /// Thruster model and the list of thruster units.
    pub thrusters: ThrusterSet,
    /// Sensor noise figures.
    #[serde(default)]
    pub sensors: SensorSuite,
}

/// Mass properties of the rigid body and the hydrostatic data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigidBody {
    /// Dry mass, kg.
    pub mass_kg: f64,
    /// Inertia tensor about the centre of gravity, body axes, kg m^2, row-major. Off-diagonal
    /// entries are the tensor's elements (URDF `ixy` convention), not the "products of inertia"
    /// with a minus sign.
    pub inertia_cg_kgm2: [[f64; 3]; 3],
    /// Centre of gravity in the body frame, m.
    pub cg_body_m: [f64; 3],
    /// Centre of buoyancy in the body frame, m (z negative = above the origin).
    pub cb_body_m: [f64; 3],
    /// Displaced volume, m^3.
    pub volume_m3: f64,
    /// Density of the surrounding water, kg/m^3 (sea water about 1028).
    pub fluid_density_kgpm3: f64,
    /// Gravitational acceleration, m/s^2.
    pub gravity_mps2: f64,
}

/// Hydrodynamic coefficients in the SNAME body frame. Kept as its own type because online
/// identification replaces it while the rest of the description stays fixed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HydroCoefficients {
    /// Added-mass matrix `M_A`, 6x6 row-major, positive (semi-)definite: kg in the linear block,
    /// kg m in the coupling blocks, kg m^2 in the angular block.
    pub added_mass: [[f64; 6]; 6],
    /// Linear damping diagonal `X_u, Y_v, Z_w, K_p, M_q, N_r` (N s/m, N m s/rad), all <= 0.
    pub linear_damping: [f64; 6],
    /// Quadratic damping diagonal `X_u|u|, ... , N_r|r|` (N s^2/m^2, N m s^2/rad^2), all <= 0.
    pub quadratic_damping: [f64; 6],
}

/// Thruster model (UUV Simulator's "Basic" conversion and first-order rotor) and units.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ThrusterSet {
    /// Gain of the Basic model `thrust_n = basic_gain * x * |x|`, N per (rotor command)^2.
    pub basic_gain: f64,
    /// Largest thrust magnitude one unit can produce, N (both directions).
    pub max_thrust_n: f64,
    /// Time constant of the first-order rotor dynamics on the command, s (0 = instantaneous).
    pub rotor_time_constant_s: f64,
    /// The thruster units, in the order their commands are reported.
    pub units: Vec<ThrusterUnit>,
}

/// One thruster: where it is and which way positive thrust pushes the vehicle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ThrusterUnit {
    /// Point where the thrust acts, body frame, m.
    pub position_body_m: [f64; 3],
    /// Unit vector of the force that positive thrust applies to the vehicle, body frame.
    pub direction_body: [f64; 3],
}

fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// The vehicle descriptions shipped in `deploy/vehicles/`, compiled in so that the CLI
/// works from any directory: (name, TOML text).
pub const BUILTIN_VEHICLES: &[(&str, &str)] = &[
    (
        "rexrov",
        include_str!("../../../deploy/vehicles/rexrov.toml"),
    ),
    (
        "rexrov-nominal",
        include_str!("../../../deploy/vehicles/rexrov-nominal.toml"),
    ),
];

impl VehicleDescription {
    /// A shipped description by name (`rexrov`, `rexrov-nominal`), else a file path.
    pub fn builtin_or_file(name_or_path: &str) -> Result<Self, VehicleError> {
        match BUILTIN_VEHICLES
            .iter()
            .find(|(name, _)| *name == name_or_path)
        {
            Some((name, text)) => Self::from_toml_str(text).map_err(|e| match e {
                VehicleError::Parse { source, .. } => VehicleError::Parse {
                    origin: format!("built-in {name}"),
                    source,
                },
                other => other,
            }),
            None => Self::load(name_or_path),
        }
    }

    /// Parses and validates a description from TOML text.
    pub fn from_toml_str(text: &str) -> Result<Self, VehicleError> {
        Self::parse(text, "<string>")
    }

    /// Reads, parses and validates a description file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, VehicleError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| VehicleError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(&text, &path.display().to_string())
    }

    fn parse(text: &str, origin: &str) -> Result<Self, VehicleError> {
        let description: Self = toml::from_str(text).map_err(|source| VehicleError::Parse {
            origin: origin.to_string(),
            source,
        })?;
        description.validate()?;
        Ok(description)
    }

    /// Writes the description as TOML (without comments).
    pub fn to_toml_string(&self) -> Result<String, VehicleError> {
        Ok(toml::to_string(self)?)
    }

    /// Checks the physics: positive mass, symmetric positive-definite inertia that satisfies
    /// the triangle inequality, symmetric positive semi-definite added mass, damping <= 0,
    /// 1 to [`MAX_THRUSTER_UNITS`] thrusters with unit directions, and finite numbers everywhere.
    /// The error names the first offending key.
    pub fn validate(&self) -> Result<(), VehicleError> {
        validate::validate(self)
    }

    /// Rigid-body mass matrix about the body origin (Fossen 2011 eq. 3.44):
    /// `[[m I, -m S(r_g)], [m S(r_g), I_o]]` with `I_o = I_g - m S(r_g)^2`.
    pub fn mass_matrix_rigid_body(&self) -> Matrix6<f64> {
        self.rigid_body.mass_matrix()
    }

    /// Symmetric part of the added-mass matrix `M_A` (see [`HydroCoefficients::added_mass_matrix`]).
    pub fn added_mass(&self) -> Matrix6<f64> {
        self.hydrodynamics.added_mass_matrix()
    }

    /// Total inertia `M_RB + M_A`.
    pub fn mass_matrix(&self) -> Matrix6<f64> {
        self.mass_matrix_rigid_body() + self.added_mass()
    }

    /// Thruster allocation matrix, 6 x N: column i is the generalized force
    /// `[direction; position x direction]` of one newton of thrust from thruster i.
    pub fn allocation_matrix(&self) -> Matrix6xX<f64> {
        self.thrusters.allocation_matrix()
    }

    /// Weight `W = m g`, N.
    pub fn weight_n(&self) -> f64 {
        self.rigid_body.weight_n()
    }

    /// Buoyancy `B = rho g V`, N.
    pub fn buoyancy_n(&self) -> f64 {
        self.rigid_body.buoyancy_n()
    }

    /// Net buoyancy `B - W`, N: positive means the vehicle floats up.
    pub fn net_buoyancy_n(&self) -> f64 {
        self.rigid_body.net_buoyancy_n()
    }

    /// Restoring term `g(eta)` of the equations of motion at attitude `ned_from_body`.
    /// See [`RigidBody::restoring_force`].
    pub fn restoring_force(&self, ned_from_body: &UnitQuaternion<f64>) -> Vector6<f64> {
        self.rigid_body.restoring_force(ned_from_body)
    }
}

impl RigidBody {
    /// Centre of gravity as a vector, body frame, m.
    pub fn cg(&self) -> Vector3<f64> {
        Vector3::from(self.cg_body_m)
    }

    /// Centre of buoyancy as a vector, body frame, m.
    pub fn cb(&self) -> Vector3<f64> {
        Vector3::from(self.cb_body_m)
    }

    /// Inertia tensor about the CG, kg m^2.
    pub fn inertia_cg(&self) -> Matrix3<f64> {
        Matrix3::from_fn(|i, j| self.inertia_cg_kgm2[i][j])
    }

    /// Inertia tensor about the body origin (parallel-axis theorem), kg m^2.
    pub fn inertia_origin(&self) -> Matrix3<f64> {
        let s = skew(&self.cg());
        self.inertia_cg() - self.mass_kg * s * s
    }

    /// Rigid-body mass matrix about the body origin (Fossen 2011 eq. 3.44).
    pub fn mass_matrix(&self) -> Matrix6<f64> {
        let m = self.mass_kg;
        let s = skew(&self.cg());
        let mut out = Matrix6::zeros();
        out.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(Matrix3::identity() * m));
        out.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-m * s));
        out.fixed_view_mut::<3, 3>(3, 0).copy_from(&(m * s));
        out.fixed_view_mut::<3, 3>(3, 3)
            .copy_from(&self.inertia_origin());
        out
    }

    /// Weight `W = m g`, N.
    pub fn weight_n(&self) -> f64 {
        self.mass_kg * self.gravity_mps2
    }

    /// Buoyancy `B = rho g V`, N (fully submerged).
    pub fn buoyancy_n(&self) -> f64 {
        self.fluid_density_kgpm3 * self.gravity_mps2 * self.volume_m3
    }

    /// Net buoyancy `B - W`, N: positive means the vehicle floats up.
    pub fn net_buoyancy_n(&self) -> f64 {
        self.buoyancy_n() - self.weight_n()
    }

    /// Restoring term `g(eta)` of `M nu_dot + C nu + D nu + g(eta) = tau` (Fossen 2011 eq. 4.6),
    /// fully submerged: `g = -[f_g + f_b; r_g x f_g + r_b x f_b]` with
    /// `f_g = R^T [0, 0, W]` and `f_b = -R^T [0, 0, B]`. It sits on the left-hand side, so the
    /// generalized force the water and gravity apply is `-g`. Level with `B > W`, `g[2] > 0`.
    pub fn restoring_force(&self, ned_from_body: &UnitQuaternion<f64>) -> Vector6<f64> {
        let down_body = ned_from_body.inverse_transform_vector(&Vector3::z());
        let f_g = down_body * self.weight_n();
        let f_b = -down_body * self.buoyancy_n();
        let force = f_g + f_b;
        let moment = self.cg().cross(&f_g) + self.cb().cross(&f_b);
        -Vector6::new(force.x, force.y, force.z, moment.x, moment.y, moment.z)
    }
}

impl HydroCoefficients {
    /// The added-mass matrix `M_A`, symmetrised (`(A + A^T) / 2`): published matrices carry
    /// rounding asymmetries, and the energy-conserving Coriolis form needs a symmetric one.
    /// [`VehicleDescription::validate`] rejects asymmetry beyond rounding.
    pub fn added_mass_matrix(&self) -> Matrix6<f64> {
        let a = Matrix6::from_fn(|i, j| self.added_mass[i][j]);
        (a + a.transpose()) * 0.5
    }

    /// Linear damping diagonal as a vector (<= 0).
    pub fn linear_damping_vector(&self) -> Vector6<f64> {
        Vector6::from(self.linear_damping)
    }

    /// Quadratic damping diagonal as a vector (<= 0).
    pub fn quadratic_damping_vector(&self) -> Vector6<f64> {
        Vector6::from(self.quadratic_damping)
    }

    /// Damping force the water applies at water-relative velocity `nu_r`:
    /// `D_lin nu_r + D_quad |nu_r| nu_r` (opposes motion; the equations of motion carry
    /// `D(nu_r) nu_r = -` this on the left-hand side).
    pub fn damping_force(&self, nu_r: &Vector6<f64>) -> Vector6<f64> {
        Vector6::from_fn(|i, _| {
            let x = nu_r[i];
            (self.linear_damping[i] + self.quadratic_damping[i] * x.abs()) * x
        })
    }
}

impl ThrusterSet {
    /// Number of thruster units.
    pub fn len(&self) -> usize {
        self.units.len()
    }

    /// True when the set has no units (never the case for a validated description).
    pub fn is_empty(&self) -> bool {
        self.units.is_empty()
    }

    /// Allocation matrix, 6 x N: column i is `[d_i; r_i x d_i]`, the generalized force (force
    /// and moment about the body origin) of one newton of thrust from thruster i.
    pub fn allocation_matrix(&self) -> Matrix6xX<f64> {
        let mut b = Matrix6xX::zeros(self.units.len());
        for (i, unit) in self.units.iter().enumerate() {
            let d = Vector3::from(unit.direction_body);
            let m = Vector3::from(unit.position_body_m).cross(&d);
            b.set_column(i, &Vector6::new(d.x, d.y, d.z, m.x, m.y, m.z));
        }
        b
    }

    /// Basic model: thrust, N, of rotor command `x`: `basic_gain * x * |x|` (not clamped).
    pub fn thrust_from_command(&self, command: f64) -> f64 {
        self.basic_gain * command * command.abs()
    }

    /// Inverse Basic model: rotor command that gives `thrust_n`:
    /// `sign(T) sqrt(|T| / basic_gain)`.
    pub fn command_for_thrust(&self, thrust_n: f64) -> f64 {
        (thrust_n.abs() / self.basic_gain).sqrt().copysign(thrust_n)
    }

    /// Rotor command that gives [`ThrusterSet::max_thrust_n`] (about 2540 for RexROV).
    pub fn max_command(&self) -> f64 {
        self.command_for_thrust(self.max_thrust_n)
    }
}

#[cfg(test)]
mod tests;
