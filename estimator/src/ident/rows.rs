//! Regression rows from telemetry: a local fit per DOF every `row_period_s`, with the
//! exclusion rules (gaps, saturation) and the at-rest test.

use super::*;

impl Identifier {
    pub(super) fn half_window(&self) -> f64 {
        0.5 * self.config.derivative_window_s
    }

    pub(super) fn build_due_rows(&mut self) {
        let h = self.half_window();
        let period = self.config.row_period_s;
        // Wait a little past the window so that every stream's samples up to its end are in.
        let margin = 0.25;
        let next = *self
            .next_row_t_s
            .get_or_insert(((self.latest_t_s + h) / period).ceil() * period);
        let mut t_c = next;
        while t_c + h + margin <= self.latest_t_s {
            self.try_build_row(t_c);
            t_c += period;
        }
        self.next_row_t_s = Some(t_c);
        let keep_from = t_c - h - 1.0;
        self.imu.trim_before(keep_from);
        self.dvl.trim_before(keep_from);
        self.thrusters.trim_before(keep_from);
        self.filtered.trim_before(keep_from);
        self.trim_rows();
    }

    pub(super) fn trim_rows(&mut self) {
        let oldest = self.latest_t_s - self.config.window_s - self.config.holdout_s;
        while self.rows.front().is_some_and(|r| r.t_s < oldest) {
            self.rows.pop_front();
        }
    }

    /// A thruster report at `t`: the generalized thrust of the rotor commands in effect
    /// and whether any rotor is near its limit. Between reports the thrust is taken as
    /// linear (`Stream::mean_under`); reports slower than the controller's rate leave the
    /// thrust in between unknown (docs/identification.md, section 2).
    pub(super) fn thruster_report(&mut self, t: f64, commands: &[f64]) {
        let set = &self.desc.thrusters;
        let tau = generalized_thrust(&self.desc, commands);
        let saturated = commands
            .iter()
            .any(|&c| set.thrust_from_command(c).abs() >= self.sat_thrust_n);
        self.thrusters.push(
            t,
            [
                tau[0],
                tau[1],
                tau[2],
                tau[5],
                f64::from(u8::from(saturated)),
            ],
        );
    }

    pub(super) fn try_build_row(&mut self, t_c: f64) {
        let h = self.half_window();
        let gap = self.config.max_sample_gap_s;
        if !self.dvl.covers(t_c, h, gap) {
            self.stats.excluded_dvl += 1;
            return;
        }
        if !self.imu.covers(t_c, h, gap) {
            self.stats.excluded_imu += 1;
            return;
        }
        if !self.thrusters.covers(t_c, h, gap) {
            self.stats.excluded_thrusters += 1;
            return;
        }
        // The rotors lag their commands by a time constant: look a little further back.
        let lag = self.desc.thrusters.rotor_time_constant_s.max(0.0) * 3.0;
        if self
            .thrusters
            .any_in(t_c - h - lag, t_c + h, |x| x[4] > 0.5)
        {
            self.stats.excluded_saturation += 1;
            return;
        }
        let (Some(dvl), Some(imu), Some(dvl_kernel), Some(imu_kernel)) = (
            self.dvl.fit(t_c, h),
            self.imu.fit(t_c, h),
            self.dvl.slope_kernel(t_c, h),
            self.imu.slope_kernel(t_c, h),
        ) else {
            self.stats.excluded_dvl += 1;
            return;
        };
        // Each DOF's values are smoothed with the kernel of its acceleration (see
        // `Stream::mean_under`): surge, sway and heave with the DVL slope's (or the IMU's
        // when the specific force is the acceleration), yaw with the gyro slope's.
        let lin_kernel = match self.config.acceleration_source {
            AccelerationSource::Dvl => &dvl_kernel,
            AccelerationSource::Imu => &imu_kernel,
        };
        let (
            Some((dvl_k, dvl_mean_f)),
            Some((imu_k, imu_mean_f)),
            Some((thr_lin, _)),
            Some((thr_yaw, _)),
        ) = (
            self.dvl.mean_under(lin_kernel),
            self.imu.mean_under(&imu_kernel),
            self.thrusters.mean_under(lin_kernel),
            self.thrusters.mean_under(&imu_kernel),
        )
        else {
            self.stats.excluded_dvl += 1;
            return;
        };
        let mut r_from_gyro = true;
        let mut nu = [dvl_k[0], dvl_k[1], dvl_k[2], imu_k[5]];
        let dvl_mean_var = self.dvl_sigma_mps.powi(2) * dvl_mean_f;
        let mut vel_var = [
            dvl_mean_var,
            dvl_mean_var,
            dvl_mean_var,
            self.gyro_sigma_radps.powi(2) * imu_mean_f,
        ];
        if self.config.velocity_source == VelocitySource::Filter
            && self.filtered.covers(t_c, h, gap)
            && let (Some((f_lin, _)), Some((f_yaw, _))) = (
                self.filtered.mean_under(lin_kernel),
                self.filtered.mean_under(&imu_kernel),
            )
        {
            nu = [f_lin[0], f_lin[1], f_lin[2], f_yaw[3]];
            r_from_gyro = false;
            // The filter reports no covariance here: no velocity-noise hold.
            vel_var = [0.0; 4];
        }
        let dvl_var = self.dvl_sigma_mps.powi(2) / dvl_kernel.stt.max(1e-9);
        let (acc_lin, lin_var) = match self.config.acceleration_source {
            AccelerationSource::Dvl => ([dvl.slope[0], dvl.slope[1], dvl.slope[2]], dvl_var),
            AccelerationSource::Imu => {
                // v_dot = f + g_body - omega x v (body frame, IMU at the body origin); the
                // IMU's own kernel is `lin_kernel` here.
                let f = Vector3::new(imu_k[0], imu_k[1], imu_k[2]);
                let w = Vector3::new(imu_k[3], imu_k[4], imu_k[5]);
                let v = Vector3::new(nu[0], nu[1], nu[2]);
                let a = f - w.cross(&v);
                // Its noise (white accelerometer noise averaged over the window) is small
                // next to its bias, which no variance correction can remove.
                ([a.x, a.y, a.z], 0.0)
            }
        };
        let gyro_var = self.gyro_sigma_radps.powi(2) / imu_kernel.stt.max(1e-9);
        let pq_bias = self.gyro_bias.roll_pitch_estimate_radps();
        let sample = Sample {
            nu,
            acc: [acc_lin[0], acc_lin[1], acc_lin[2], imu.slope[5]],
            tau: [thr_lin[0], thr_lin[1], thr_lin[2], thr_yaw[3]],
            pq: [imu_k[3] - pq_bias[0], imu_k[4] - pq_bias[1]],
            pq_dot: [imu.slope[3], imu.slope[4]],
            trend_s: lin_kernel.std_s(),
        };
        // At rest, from the sensors whatever the sources: the DVL's kernel mean and slope,
        // the gyro's (bias removed) and its slope.
        let rest = at_rest(
            &[
                dvl_k[0],
                dvl_k[1],
                dvl_k[2],
                imu_k[5] - self.gyro_bias.estimate_radps(),
                dvl.slope[0],
                dvl.slope[1],
                dvl.slope[2],
                imu.slope[5],
            ],
            &[
                dvl_mean_var,
                dvl_mean_var,
                dvl_mean_var,
                self.gyro_sigma_radps.powi(2) * imu_mean_f,
                dvl_var,
                dvl_var,
                dvl_var,
                gyro_var,
            ],
        );
        if sample
            .nu
            .iter()
            .chain(&sample.acc)
            .chain(&sample.tau)
            .chain(&sample.pq)
            .chain(&sample.pq_dot)
            .all(|v| v.is_finite())
        {
            self.rows.push_back(Row {
                id: self.next_row_id,
                t_s: t_c,
                sample,
                acc_var: [lin_var, lin_var, lin_var, gyro_var],
                vel_var,
                r_from_gyro,
                at_rest: rest,
            });
            self.stats.rows_at_rest += u64::from(rest);
            self.stats.rows += 1;
            self.next_row_id += 1;
        }
    }
}
