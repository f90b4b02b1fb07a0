//! What the identifier reports: coefficients with their verdicts, the set in force, the
//! description fragment and the `Coefficients` message.

use super::*;

/// `identified`, `not-excited` or `constrained`.
pub fn status_name(status: CoefficientStatus) -> &'static str {
    match status {
        CoefficientStatus::Identified => "identified",
        CoefficientStatus::NotExcited => "not-excited",
        CoefficientStatus::Constrained => "constrained",
    }
}

impl Identifier {
    /// Every coefficient: latest estimate, standard deviation, verdict, value in force and
    /// nominal, in [`PARAM_NAMES`] order.
    pub fn coefficients(&self) -> [CoefficientEstimate; N_PARAMS] {
        std::array::from_fn(|j| CoefficientEstimate {
            name: PARAM_NAMES[j],
            unit: PARAM_UNITS[j],
            value: self.fit.theta[j],
            std_dev: self.fit.std_dev[j],
            status: self.fit.status[j],
            in_force: self.in_force[j],
            nominal: self.nominal[j],
            excitation_ratio: self.fit.excitation[j],
        })
    }

    /// The coefficients in force (what the last adoption handed over, nominal before).
    pub fn hydrodynamics_in_force(&self) -> HydroCoefficients {
        hydro_with(&self.base_hydro, &self.in_force)
    }

    /// The latest estimate as hydrodynamic coefficients (held ones at their held value),
    /// whether or not it was adopted: what the offline command writes.
    pub fn hydrodynamics_estimate(&self) -> HydroCoefficients {
        hydro_with(&self.base_hydro, &self.fit.theta)
    }

    /// Singular values of the latest refit's data factor in prior units (columns scaled
    /// by the prior sigmas, rows by the residual sigmas), descending: 1 means the data
    /// knows that direction as well as the prior.
    pub fn singular_values(&self) -> &[f64] {
        self.fit.singular_values.get_or_init(|| {
            self.fit
                .factor
                .as_ref()
                .map(solve::singular_values)
                .unwrap_or_default()
        })
    }

    /// The gyro z bias currently removed from the yaw rate, rad/s.
    pub fn gyro_bias_radps(&self) -> f64 {
        self.gyro_bias.estimate_radps()
    }

    /// Residual sigma per DOF (X, Y, Z in N, N in N m) of the latest refit.
    pub fn residual_sigma(&self) -> [f64; 4] {
        self.sigma
    }

    /// The window's regression samples with their stamps (ns), oldest first, the gyro bias
    /// removed as at the next refit: for diagnostics and for comparing acceleration sources.
    pub fn window_samples(&self) -> impl Iterator<Item = (u64, Sample)> + '_ {
        let bias = self.gyro_bias.estimate_radps();
        let t0 = self.t0_ns.unwrap_or(0) as f64;
        self.rows.iter().map(move |row| {
            let mut s = row.sample;
            if row.r_from_gyro {
                s.nu[3] -= bias;
            }
            ((t0 + row.t_s * 1e9).round().max(0.0) as u64, s)
        })
    }

    /// A vehicle-description fragment with the latest estimate: a `[hydrodynamics]` table
    /// that parses as [`HydroCoefficients`] (the description's off-diagonal added mass and
    /// roll/pitch entries kept), preceded by comments giving every coefficient's value,
    /// standard deviation and verdict, and the heave bias (which has no place in the
    /// table). `source` names where the data came from.
    pub fn description_fragment(&self, source: &str) -> String {
        #[derive(Serialize)]
        struct Fragment {
            hydrodynamics: HydroCoefficients,
        }
        let mut out = format!(
            "# Hydrodynamic coefficients identified by shoal from {source} ({} rows).\n",
            self.last_fit_rows
        );
        for line in [
            "# Paste the [hydrodynamics] table into the vehicle description.",
            "# Verdicts: identified = from the data; not-excited = the data does not pin it",
            "# down, held at the prior; constrained = the fit hit its sign bound.",
            "#",
        ] {
            out.push_str(line);
            out.push('\n');
        }
        out.push_str(&format!(
            "# {:<7} {:>14} {:>12}  {:<14} {:<12}\n",
            "name", "value", "std_dev", "unit", "verdict"
        ));
        for c in self.coefficients() {
            out.push_str(&format!(
                "# {:<7} {:>14.4} {:>12.4}  {:<14} {}\n",
                c.name,
                c.value,
                c.std_dev,
                c.unit,
                status_name(c.status)
            ));
        }
        out.push_str(&format!(
            "#\n# Z_0 is the constant heave force W - B, N (the description's rigid body gives {:.1}).\n",
            self.nominal[IX_HEAVE_BIAS]
        ));
        out.push_str(
            "# It is not part of [hydrodynamics]: if it differs, correct rigid_body.mass_kg or\n",
        );
        out.push_str("# volume_m3 (ballast).\n\n");
        let frag = Fragment {
            hydrodynamics: self.hydrodynamics_estimate(),
        };
        // Serialising plain arrays of finite numbers cannot fail.
        out.push_str(&toml::to_string(&frag).unwrap_or_default());
        out
    }

    /// Rows in the window (fit and held-out).
    pub fn window_rows(&self) -> usize {
        self.rows.len()
    }

    /// Counters.
    pub fn stats(&self) -> IdentStats {
        self.stats
    }

    /// The `shoal_msgs/Coefficients` message of the latest refit: values, standard
    /// deviations and verdicts per coefficient ([`PARAM_NAMES`] order), the number of fitted
    /// rows, and whether that refit adopted a new set. The sequence number is the refit count.
    pub fn report(&self, stamp_ns: u64) -> Coefficients {
        let c = self.coefficients();
        Coefficients {
            header: MsgHeader::new(stamp_ns, self.stats.refits as u32),
            names: c.iter().map(|e| e.name.to_string()).collect(),
            values: c.iter().map(|e| e.value).collect(),
            std_devs: c.iter().map(|e| e.std_dev).collect(),
            status: c.iter().map(|e| e.status.to_wire()).collect(),
            window_rows: u32::try_from(self.last_fit_rows).unwrap_or(u32::MAX),
            adopted: self.last_adopted,
        }
    }
}
