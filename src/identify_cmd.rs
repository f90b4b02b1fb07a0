//! `shoal identify`: batch identification of the hydrodynamic coefficients over a logged
//! run, with the same identifier the live estimator uses (window = the whole log, nothing
//! held out, reweighting iterated). Writes a vehicle-description fragment and prints a table.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use shoal_estimator::{IdentConfig, Identifier, NoiseCorrection, status_name};
use shoal_protocol::{LogEntry, RunLog, VehicleDescription};

#[derive(Args)]
pub struct IdentifyArgs {
    /// MCAP log with the vehicle's telemetry (e.g. from `shoal sim`). (Not named `log`: that
    /// is the global `--log` filter option.)
    #[arg(value_name = "LOG")]
    input: PathBuf,

    /// Vehicle id in the log; may be omitted when the log has one vehicle.
    #[arg(long)]
    vehicle: Option<String>,

    /// Prior: a built-in description (`rexrov`, `rexrov-nominal`) or a TOML file. Its rigid
    /// body and thrusters are taken as known, its hydrodynamics as the starting point.
    #[arg(long, default_value = "rexrov-nominal")]
    prior: String,

    /// Output: the `[hydrodynamics]` fragment with standard deviations and verdicts.
    #[arg(long, default_value = "coefficients.toml")]
    out: PathBuf,

    /// Acceleration noise removed from the Huber-weighted sums (docs/identification.md,
    /// section 3): each row's variance (`unconditional`), or its expected noise power given
    /// its residual (`given-residual`: unbiased added masses when the 4-DOF model class
    /// fits the vehicle; on RexROV it unmasks a -3 % bias of Z_wdot).
    #[arg(long, value_enum, default_value_t = NoiseCorrectionArg::Unconditional)]
    noise_correction: NoiseCorrectionArg,
}

/// [`NoiseCorrection`] on the command line (the estimator crate has no clap).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum NoiseCorrectionArg {
    Unconditional,
    GivenResidual,
}

impl From<NoiseCorrectionArg> for NoiseCorrection {
    fn from(arg: NoiseCorrectionArg) -> Self {
        match arg {
            NoiseCorrectionArg::Unconditional => Self::Unconditional,
            NoiseCorrectionArg::GivenResidual => Self::GivenResidual,
        }
    }
}

pub fn run(args: &IdentifyArgs) -> Result<()> {
    crate::outputs::check_file(&args.out, "--out")?;
    let prior = VehicleDescription::builtin_or_file(&args.prior)
        .with_context(|| format!("prior {}", args.prior))?;
    let log =
        RunLog::read(&args.input).with_context(|| format!("reading {}", args.input.display()))?;
    let vehicles = log.vehicles();
    let vehicle = match (&args.vehicle, vehicles.as_slice()) {
        (Some(v), _) => v.clone(),
        (None, [one]) => one.as_str().to_string(),
        (None, []) => bail!("{} has no vehicle data", args.input.display()),
        (None, many) => bail!(
            "{} has {} vehicles ({}): choose one with --vehicle",
            args.input.display(),
            many.len(),
            many.iter()
                .map(|v| v.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let telemetry: Vec<_> = log
        .records
        .iter()
        .filter_map(|r| match &r.entry {
            LogEntry::Telemetry {
                vehicle: v,
                telemetry,
            } if v.as_str() == vehicle => Some(telemetry),
            _ => None,
        })
        .collect();
    let (Some(first), Some(last)) = (
        telemetry.iter().map(|t| t.stamp_ns()).min(),
        telemetry.iter().map(|t| t.stamp_ns()).max(),
    ) else {
        bail!(
            "no telemetry of vehicle {vehicle} in {}",
            args.input.display()
        );
    };
    let duration_s = (last - first) as f64 * 1e-9;
    let config = IdentConfig {
        noise_correction: args.noise_correction.into(),
        ..IdentConfig::offline(duration_s)
    };
    let mut ident = Identifier::new(&prior, config)?;
    for t in &telemetry {
        ident.observe(t, None);
    }
    let update = ident.refit(last);
    let stats = ident.stats();
    if update.fit_rows == 0 {
        bail!(
            "no usable rows (excluded: DVL {}, IMU {}, thrusters {}, saturation {})",
            stats.excluded_dvl,
            stats.excluded_imu,
            stats.excluded_thrusters,
            stats.excluded_saturation
        );
    }
    let source = format!(
        "{} (vehicle {vehicle}, {duration_s:.0} s)",
        args.input.display()
    );
    std::fs::write(&args.out, ident.description_fragment(&source))
        .with_context(|| format!("writing {}", args.out.display()))?;

    println!(
        "{} rows from {duration_s:.0} s of {vehicle}, {} of them at rest (excluded: DVL {}, IMU {}, thrusters {}, saturation {})",
        update.fit_rows,
        stats.rows_at_rest,
        stats.excluded_dvl,
        stats.excluded_imu,
        stats.excluded_thrusters,
        stats.excluded_saturation
    );
    println!(
        "{:<7} {:>12} {:>10} {:>12}  {:<14} verdict",
        "coef", "value", "std_dev", "prior", "unit"
    );
    for c in ident.coefficients() {
        println!(
            "{:<7} {:>12.2} {:>10.2} {:>12.2}  {:<14} {}",
            c.name,
            c.value,
            c.std_dev,
            c.nominal,
            c.unit,
            status_name(c.status)
        );
    }
    println!("wrote {}", args.out.display());
    Ok(())
}
