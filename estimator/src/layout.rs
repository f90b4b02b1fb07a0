//! Where each quantity sits in a model's state vector (SI units, radians).
//!
//! Every model starts with the same [`BASE_STATES`] states, then carries its own:
//!
//! | index | base (all models) | `KinematicBiasModel` | `InsModel` | `DynamicModel` | `DynamicCurrentModel` | `DynamicGmModel` |
//! |---|---|---|---|---|---|---|
//! | 0-2 | north, east, down (m) | | | | | |
//! | 3 | yaw (rad) | | | | | |
//! | 4-7 | u, v, w (m/s, body), r (rad/s) | | | | | |
//! | 8 | | gyro z bias | gyro z bias | gyro z bias | gyro z bias | gyro z bias |
//! | 9-11 | | accelerometer biases x, y, z | accelerometer biases x, y, z | 9: trim pitch | 9-10: current north, east; 11: trim pitch | 9-12: acceleration errors u, v, w, r |
//! | 12 | | trim pitch | roll | | | |
//! | 13-15 | | | gyro x, y biases; pitch | | | 13: trim pitch |
//!
//! `KinematicModel` has the base states only. The neural model's own states are in
//! `shoal-neural`.

pub use crate::model::{
    BASE_STATES, IX_DOWN, IX_EAST, IX_GYRO_BIAS_Z, IX_NORTH, IX_R, IX_U, IX_V, IX_W, IX_YAW,
};
pub use crate::models::{
    IX_ACCEL_ERROR, IX_BIAS_X, IX_BIAS_Y, IX_BIAS_Z, IX_CURRENT_E, IX_CURRENT_N, IX_GYRO_BIAS_X,
    IX_GYRO_BIAS_Y, IX_PITCH_DYNAMIC, IX_PITCH_DYNAMIC_CURRENT, IX_PITCH_DYNAMIC_GM, IX_PITCH_INS,
    IX_PITCH_KINEMATIC, IX_ROLL_INS,
};
