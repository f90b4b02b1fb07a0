//! One model's filter behind an object-safe interface ([`VehicleFilter`]), so that a
//! vehicle's filters of different state sizes sit side by side, and the conversion of a
//! filter's state to the `Estimate` message.

use std::any::Any;

use nalgebra::SVector;
use shoal_protocol::{
    Covariance6, Estimate, Header, HydroCoefficients, MsgHeader, Odometry, Point, Pose,
    PoseWithCovariance, Quaternion, Telemetry, Time, Twist, TwistWithCovariance, Vector3,
};

use crate::layout::{
    IX_CURRENT_E, IX_CURRENT_N, IX_DOWN, IX_EAST, IX_NORTH, IX_R, IX_U, IX_V, IX_W, IX_YAW,
};
use crate::{Counters, Ekf, InnovationEvent, ModelError, ProcessModel, UpdateOutcome};

/// One model's filter behind an object-safe interface, so that models with different
/// state sizes sit side by side.
pub trait VehicleFilter: Send {
    /// For the downcast to the neural filter (batched prediction).
    fn as_any_mut(&mut self) -> &mut dyn Any;
    /// Feeds one telemetry message (prediction to its stamp, then its update).
    fn apply(&mut self, msg: &Telemetry) -> UpdateOutcome;
    /// Whether the filter takes nothing from `msg` (e.g. IMU samples for a thrust-driven model).
    fn ignores(&self, msg: &Telemetry) -> bool;
    /// Whether the filter has been initialised (it has a state to estimate from).
    fn is_initialised(&self) -> bool;
    /// The measurement-clock stamp of the state, ns.
    fn stamp_ns(&self) -> u64;
    /// Update counters per measurement kind.
    fn counters(&self) -> &Counters;
    /// The current state as the `Estimate` message of `vehicle` and `model` (`has_current`:
    /// the model carries water-current states).
    fn estimate(&self, vehicle: &str, model: &str, seq: u32, has_current: bool) -> Estimate;
    /// Whether updates are recorded for [`VehicleFilter::drain_innovations`].
    fn record_innovations(&mut self, on: bool);
    /// Moves the recorded updates to `out`.
    fn drain_innovations(&mut self, out: &mut Vec<InnovationEvent>);
    /// (u, v, w, r) when initialised.
    fn body_velocity(&self) -> Option<[f64; 4]>;
    /// Hands identified coefficients to the model; false when it has none.
    fn set_hydrodynamics(&mut self, hydro: &HydroCoefficients) -> Result<bool, ModelError>;
    /// Forgets state, clock and history (a vehicle clock reset).
    fn restart(&mut self);
}

impl<M: ProcessModel<N> + 'static, const N: usize> VehicleFilter for Ekf<M, N> {
    fn as_any_mut(&mut self) -> &mut dyn Any {
        self
    }
    fn record_innovations(&mut self, on: bool) {
        self.set_record_innovations(on);
    }
    fn drain_innovations(&mut self, out: &mut Vec<InnovationEvent>) {
        out.extend(Ekf::drain_innovations(self));
    }
    fn body_velocity(&self) -> Option<[f64; 4]> {
        let x = self.state();
        Ekf::is_initialised(self).then(|| [x[IX_U], x[IX_V], x[IX_W], x[IX_R]])
    }
    fn set_hydrodynamics(&mut self, hydro: &HydroCoefficients) -> Result<bool, ModelError> {
        self.model_mut().set_hydrodynamics(hydro)
    }
    fn restart(&mut self) {
        Ekf::restart(self);
    }
    fn apply(&mut self, msg: &Telemetry) -> UpdateOutcome {
        self.apply_telemetry(msg)
    }
    fn ignores(&self, msg: &Telemetry) -> bool {
        Ekf::ignores(self, msg)
    }
    fn is_initialised(&self) -> bool {
        Ekf::is_initialised(self)
    }
    fn stamp_ns(&self) -> u64 {
        Ekf::stamp_ns(self)
    }
    fn counters(&self) -> &Counters {
        Ekf::counters(self)
    }
    fn estimate(&self, vehicle: &str, model: &str, seq: u32, has_current: bool) -> Estimate {
        estimate_from(self, vehicle, model, seq, has_current)
    }
}

/// Pose covariance order (x, y, z, roll, pitch, yaw) and twist order (u, v, w, p, q, r) as
/// state indices; `None` = not estimated. Roll and pitch are filled in for models with the
/// states.
const POSE_IX: [Option<usize>; 6] = [
    Some(IX_NORTH),
    Some(IX_EAST),
    Some(IX_DOWN),
    None,
    None,
    Some(IX_YAW),
];
const POSE_ROLL: usize = 3;
const POSE_PITCH: usize = 4;
const TWIST_IX: [Option<usize>; 6] = [Some(IX_U), Some(IX_V), Some(IX_W), None, None, Some(IX_R)];

fn covariance6<const N: usize>(
    p: &nalgebra::SMatrix<f64, N, N>,
    ix: &[Option<usize>; 6],
) -> Covariance6 {
    let mut c = [0.0; 36];
    for (row, ri) in ix.iter().enumerate() {
        for (col, ci) in ix.iter().enumerate() {
            c[row * 6 + col] = match (ri, ci) {
                (Some(i), Some(j)) => p[(*i, *j)],
                // The documented convention for states a filter does not estimate.
                (None, None) if row == col => -1.0,
                _ => 0.0,
            };
        }
    }
    Covariance6(c)
}

fn estimate_from<M: ProcessModel<N>, const N: usize>(
    ekf: &Ekf<M, N>,
    vehicle: &str,
    model: &str,
    seq: u32,
    has_current: bool,
) -> Estimate {
    let x: &SVector<f64, N> = ekf.state();
    let p = ekf.covariance();
    let (roll_ix, pitch_ix) = (ekf.model().roll_index(), ekf.model().pitch_index());
    let mut pose_ix = POSE_IX;
    pose_ix[POSE_ROLL] = roll_ix;
    pose_ix[POSE_PITCH] = pitch_ix;
    let pitch_rad = pitch_ix.map_or(0.0, |i| x[i]);
    // Only a model with a roll state takes the three-angle form (the others keep the exact
    // bits of the two-angle one).
    let orientation = match roll_ix {
        Some(i) => Quaternion::from_euler_zyx(x[i], pitch_rad, x[IX_YAW]),
        None => Quaternion::from_yaw_pitch(x[IX_YAW], pitch_rad),
    };
    let stamp = Time::from_ns(ekf.stamp_ns());
    let (current_north_mps, current_east_mps) = if has_current {
        (x[IX_CURRENT_N], x[IX_CURRENT_E])
    } else {
        (0.0, 0.0)
    };
    Estimate {
        header: MsgHeader { stamp, seq },
        model: model.to_owned(),
        odometry: Odometry {
            header: Header {
                stamp,
                frame_id: "ned".into(),
            },
            child_frame_id: format!("{vehicle}/base_link"),
            pose: PoseWithCovariance {
                pose: Pose {
                    position: Point {
                        x: x[IX_NORTH],
                        y: x[IX_EAST],
                        z: x[IX_DOWN],
                    },
                    orientation,
                },
                covariance: covariance6(p, &pose_ix),
            },
            twist: TwistWithCovariance {
                twist: Twist {
                    linear: Vector3 {
                        x: x[IX_U],
                        y: x[IX_V],
                        z: x[IX_W],
                    },
                    angular: Vector3 {
                        x: 0.0,
                        y: 0.0,
                        z: x[IX_R],
                    },
                },
                covariance: covariance6(p, &TWIST_IX),
            },
        },
        has_current,
        current_north_mps,
        current_east_mps,
    }
}
