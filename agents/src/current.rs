//! Water current: a constant mean plus a first-order Gauss-Markov deviation per NED axis.
//!
//! Each axis deviation `x` follows `dx/dt = -x / tau + w(t)`, sampled exactly at the step:
//! `x_{k+1} = phi x_k + sigma sqrt(1 - phi^2) n_k` with `phi = exp(-dt / tau)` and
//! `n_k ~ N(0, 1)`, so `sigma` is the stationary standard deviation whatever the step size,
//! and `tau` the correlation time. The deviation starts at a draw from that stationary
//! distribution. Draws come from [`crate::stream_rng`] (stream `"current"`), so a run seed
//! fixes the current, and other noise sources are unaffected by it.
//!
//! The current is irrotational and uniform in space: the simulator subtracts it, rotated into
//! the body frame, from the body velocity to get the water-relative velocity `nu_r` on which
//! damping and added-mass Coriolis act.

use nalgebra::Vector3;
use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::{SimRng, stream_rng};

/// Parameters of the water current, per NED axis (north, east, down).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CurrentConfig {
    /// Constant part, NED, m/s.
    pub mean_ned_mps: [f64; 3],
    /// Stationary standard deviation of the Gauss-Markov part, m/s (0 = none).
    pub sigma_mps: [f64; 3],
    /// Correlation time of the Gauss-Markov part, s (> 0; infinity = a random constant).
    pub time_constant_s: [f64; 3],
}

impl Default for CurrentConfig {
    /// Still water (zero mean, no variation), 300 s correlation time.
    fn default() -> Self {
        Self {
            mean_ned_mps: [0.0; 3],
            sigma_mps: [0.0; 3],
            time_constant_s: [300.0; 3],
        }
    }
}

/// An invalid [`CurrentConfig`] value; the message names the field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("current.{field}[{axis}] {message}")]
pub struct CurrentConfigError {
    /// Field name, e.g. `sigma_mps`.
    pub field: &'static str,
    /// Axis index (0 north, 1 east, 2 down).
    pub axis: usize,
    /// What is wrong with it.
    pub message: String,
}

impl CurrentConfig {
    /// A constant current with no random part.
    pub fn constant(mean_ned_mps: Vector3<f64>) -> Self {
        Self {
            mean_ned_mps: mean_ned_mps.into(),
            ..Self::default()
        }
    }

    /// Checks: finite mean, finite `sigma >= 0`, `time constant > 0` (may be infinite).
    pub fn validate(&self) -> Result<(), CurrentConfigError> {
        let err = |field, axis, message: String| CurrentConfigError {
            field,
            axis,
            message,
        };
        for axis in 0..3 {
            let mean = self.mean_ned_mps[axis];
            if !mean.is_finite() {
                return Err(err(
                    "mean_ned_mps",
                    axis,
                    format!("must be finite, got {mean}"),
                ));
            }
            let sigma = self.sigma_mps[axis];
            if !(sigma.is_finite() && sigma >= 0.0) {
                return Err(err("sigma_mps", axis, format!("must be >= 0, got {sigma}")));
            }
            let tau = self.time_constant_s[axis];
            if tau.is_nan() || tau <= 0.0 {
                return Err(err(
                    "time_constant_s",
                    axis,
                    format!("must be > 0, got {tau}"),
                ));
            }
        }
        Ok(())
    }
}

/// The evolving water current of one vehicle's surroundings.
#[derive(Debug, Clone)]
pub struct WaterCurrent {
    config: CurrentConfig,
    deviation_ned_mps: Vector3<f64>,
    random: bool,
    rng: SimRng,
    cached_dt_s: f64,
    phi: Vector3<f64>,
    drive: Vector3<f64>,
}

impl WaterCurrent {
    /// A current driven by `rng`. The deviation starts at a stationary draw.
    ///
    /// # Errors
    /// When `config` fails [`CurrentConfig::validate`].
    pub fn new(config: CurrentConfig, mut rng: SimRng) -> Result<Self, CurrentConfigError> {
        config.validate()?;
        let random = config.sigma_mps.iter().any(|s| *s > 0.0);
        let mut deviation_ned_mps = Vector3::zeros();
        if random {
            for axis in 0..3 {
                let n: f64 = rng.sample(StandardNormal);
                deviation_ned_mps[axis] = config.sigma_mps[axis] * n;
            }
        }
        Ok(Self {
            config,
            deviation_ned_mps,
            random,
            rng,
            cached_dt_s: f64::NAN,
            phi: Vector3::zeros(),
            drive: Vector3::zeros(),
        })
    }

    /// A current seeded from the run seed and vehicle index (stream `"current"`).
    ///
    /// # Errors
    /// When `config` fails [`CurrentConfig::validate`].
    pub fn seeded(
        config: CurrentConfig,
        seed: u64,
        vehicle_index: u32,
    ) -> Result<Self, CurrentConfigError> {
        Self::new(config, stream_rng(seed, vehicle_index, "current"))
    }

    /// Still water.
    pub fn still() -> Self {
        Self::constant(Vector3::zeros())
    }

    /// A constant current (no random part), NED, m/s.
    ///
    /// # Panics
    /// When `mean_ned_mps` is not finite.
    pub fn constant(mean_ned_mps: Vector3<f64>) -> Self {
        Self::new(
            CurrentConfig::constant(mean_ned_mps),
            stream_rng(0, 0, "current"),
        )
        .expect("a finite constant current is valid")
    }

    /// The configuration.
    pub fn config(&self) -> &CurrentConfig {
        &self.config
    }

    /// Current over ground now, NED, m/s.
    pub fn velocity_ned_mps(&self) -> Vector3<f64> {
        Vector3::from(self.config.mean_ned_mps) + self.deviation_ned_mps
    }

    /// Advances the random part by `dt_s` seconds (exact discretisation).
    pub fn step(&mut self, dt_s: f64) {
        if !self.random || dt_s <= 0.0 {
            return;
        }
        if dt_s != self.cached_dt_s {
            self.cached_dt_s = dt_s;
            for axis in 0..3 {
                let phi = (-dt_s / self.config.time_constant_s[axis]).exp();
                self.phi[axis] = phi;
                self.drive[axis] = self.config.sigma_mps[axis] * (1.0 - phi * phi).sqrt();
            }
        }
        for axis in 0..3 {
            let n: f64 = self.rng.sample(StandardNormal);
            self.deviation_ned_mps[axis] =
                self.phi[axis] * self.deviation_ned_mps[axis] + self.drive[axis] * n;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> CurrentConfig {
        CurrentConfig {
            mean_ned_mps: [0.2, -0.1, 0.0],
            sigma_mps: [0.05, 0.05, 0.0],
            time_constant_s: [20.0, 20.0, 20.0],
        }
    }

    #[test]
    fn constant_current_is_constant() {
        let mut c = WaterCurrent::constant(Vector3::new(0.3, 0.1, 0.0));
        for _ in 0..100 {
            c.step(0.01);
        }
        assert_eq!(c.velocity_ned_mps(), Vector3::new(0.3, 0.1, 0.0));
    }

    #[test]
    fn same_seed_same_current_other_seed_differs() {
        let run = |seed| {
            let mut c = WaterCurrent::seeded(config(), seed, 3).unwrap();
            (0..500)
                .map(|_| {
                    c.step(0.1);
                    c.velocity_ned_mps()
                })
                .collect::<Vec<_>>()
        };
        assert_eq!(run(1), run(1));
        assert_ne!(run(1), run(2));
    }

    #[test]
    fn gauss_markov_has_the_configured_mean_sigma_and_correlation() {
        let mut c = WaterCurrent::seeded(config(), 42, 0).unwrap();
        let dt = 1.0;
        let n = 200_000;
        let (mut sum, mut sum_sq, mut lag) = (0.0, 0.0, 0.0);
        let mut prev = c.velocity_ned_mps().x - 0.2;
        for _ in 0..n {
            c.step(dt);
            let x = c.velocity_ned_mps().x - 0.2;
            sum += x;
            sum_sq += x * x;
            lag += x * prev;
            prev = x;
            assert_eq!(c.velocity_ned_mps().z, 0.0);
        }
        let nf = f64::from(n);
        let var = sum_sq / nf - (sum / nf).powi(2);
        assert!(
            (var.sqrt() - 0.05).abs() < 0.05 * 0.03,
            "sigma {}",
            var.sqrt()
        );
        let rho = lag / sum_sq;
        let expected = (-dt / 20.0_f64).exp();
        assert!(
            (rho - expected).abs() < 0.01,
            "lag-1 correlation {rho} vs {expected}"
        );
        assert!((sum / nf).abs() < 0.01, "mean {}", sum / nf);
    }

    #[test]
    fn invalid_config_names_the_field() {
        let mut bad = config();
        bad.sigma_mps[1] = -1.0;
        let err = WaterCurrent::seeded(bad, 0, 0).unwrap_err();
        assert_eq!(err.to_string(), "current.sigma_mps[1] must be >= 0, got -1");
        let mut bad = config();
        bad.time_constant_s[2] = 0.0;
        assert_eq!(
            WaterCurrent::seeded(bad, 0, 0).unwrap_err().field,
            "time_constant_s"
        );
    }

    #[test]
    fn config_parses_from_toml_with_defaults() {
        let c: CurrentConfig = toml::from_str("mean_ned_mps = [0.5, 0.0, 0.0]").unwrap();
        assert_eq!(c.mean_ned_mps, [0.5, 0.0, 0.0]);
        assert_eq!(c.time_constant_s, [300.0; 3]);
        assert!(toml::from_str::<CurrentConfig>("speed = 1.0").is_err());
    }
}
