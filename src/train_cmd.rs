//! `shoal train`: trains the neural process model from MCAP logs (shoal-neural), or sweeps
//! the activation x optimiser grid and prints it in the shape of the thesis' Tables 8 and 9.

use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use anyhow::{Context, Result, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use shoal_neural::{
    Activation, Architecture, DOF_NAMES, Dataset, FeatureConfig, InputKind, Network, NetworkSpec,
    NeuralError, OUTPUTS, OptimizerConfig, OptimizerKind, TargetSource, TrainConfig, TrainOutcome,
    mse_per_dof, read_series, split_by_time, train,
};
use shoal_protocol::VehicleDescription;

/// Arguments of `shoal train`.
#[derive(Args, Debug)]
pub struct TrainArgs {
    /// Training logs (`shoal sim --out`), e.g. runs of the `random` course.
    #[arg(required = true)]
    logs: Vec<PathBuf>,
    /// Test logs, never trained on (comma separated or repeated): MSE per DOF is reported on
    /// them and, with --sweep, fills the table.
    #[arg(long, value_delimiter = ',')]
    test: Vec<PathBuf>,
    /// Architecture: per-dof (four 1-output networks) or joint (one 4-output network). With
    /// --sweep, a comma-separated list gives one table each.
    #[arg(long, value_delimiter = ',', default_value = "per-dof")]
    arch: Vec<Architecture>,
    /// Hidden-layer activation: sigmoid, tanh, relu, leaky-relu, elu, selu, swish.
    #[arg(long, default_value = "selu")]
    activation: Activation,
    /// Optimiser: sgd, adam, rmsprop, adagrad (PyTorch's formulas and defaults).
    #[arg(long, default_value = "adagrad")]
    optimizer: OptimizerKind,
    /// Learning rate (default: PyTorch's for the optimiser; SGD 0.01).
    #[arg(long)]
    lr: Option<f64>,
    /// Hidden-layer widths, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "32,32")]
    hidden: Vec<usize>,
    /// Network inputs after (u, v, w, r): thrust (generalized X, Y, Z, N; what the EKF
    /// uses) or rotor (raw rotor commands; offline comparison only).
    #[arg(long, default_value = "thrust")]
    inputs: InputKind,
    /// Acceleration targets: dvl (smoothed DVL derivative), dvl-window (DVL velocity change
    /// over --window, matched by the mean output over the window's samples), imu (specific
    /// force, gravity removed, as the thesis) or truth (differentiated ground truth of a
    /// simulator log, for diagnosis). The IMU targets carry the accelerometer bias, which
    /// the network cannot tell from dynamics, and dvl-window networks came out worse in
    /// surge on RexROV (docs/neural.md has the measurements).
    #[arg(long, default_value = "dvl")]
    target: TargetSource,
    /// Window length of --target dvl-window, s (whole 0.1 s grid cells).
    #[arg(long, default_value_t = 1.0)]
    window: f64,
    /// Most epochs.
    #[arg(long, default_value_t = 200)]
    epochs: usize,
    /// Mini-batch size.
    #[arg(long, default_value_t = 64)]
    batch_size: usize,
    /// Early stopping: epochs without a better validation loss (0: off).
    #[arg(long, default_value_t = 20)]
    patience: usize,
    /// Fraction of each log, at its end, held out for validation.
    #[arg(long, default_value_t = 0.2)]
    val_fraction: f64,
    /// Seed of the initial weights and the batch order: same seed and data, same weights.
    /// Member m of an ensemble uses seed + m.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Networks in the model: an ensemble of this many, trained alike with seeds seed,
    /// seed + 1, ..., whose mean the filter uses (one file). 1 gives a single network at a
    /// fifth of the default's cost per filter step; ensembles came out better and less
    /// seed-dependent in the filter (docs/neural.md, "Ensembles"). Ignored by --sweep, which
    /// trains single networks as the thesis did.
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u64).range(1..=64))]
    ensemble: u64,
    /// Output model (safetensors). Not written with --sweep.
    #[arg(long, default_value = "model.safetensors")]
    out: PathBuf,
    /// Train the 7 activations x 4 optimisers grid and print the table instead.
    #[arg(long)]
    sweep: bool,
    /// Vehicle description for logs without one in their metadata (built-in name or file).
    #[arg(long, default_value = "rexrov")]
    vehicle: String,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

fn load_all(
    paths: &[PathBuf],
    features: &FeatureConfig,
    fallback: &VehicleDescription,
) -> Result<Vec<shoal_neural::VehicleSeries>> {
    let mut all = Vec::new();
    for path in paths {
        let series = read_series(path, features, Some(fallback))
            .with_context(|| format!("reading {}", path.display()))?;
        if series.is_empty() {
            bail!(
                "{}: no usable samples (needs IMU, DVL with bottom lock and thruster states{})",
                path.display(),
                if features.target == TargetSource::Truth {
                    ", and ground truth for --target truth"
                } else {
                    ""
                }
            );
        }
        all.extend(series);
    }
    Ok(all)
}

fn fmt_row(v: &[f64; OUTPUTS]) -> String {
    v.iter()
        .map(|x| format!("{x:>10.5}"))
        .collect::<Vec<_>>()
        .join(" ")
}

/// Runs `shoal train`.
pub fn run(args: &TrainArgs) -> Result<()> {
    if !(0.0..1.0).contains(&args.val_fraction) || args.val_fraction == 0.0 {
        bail!("--val-fraction must be in (0, 1)");
    }
    if !args.sweep {
        crate::outputs::check_file(&args.out, "--out")?;
    }
    let fallback = VehicleDescription::builtin_or_file(&args.vehicle)
        .with_context(|| format!("vehicle description {}", args.vehicle))?;
    if !(args.window.is_finite() && args.window > 0.0) {
        bail!("--window must be a positive number of seconds");
    }
    let features = FeatureConfig {
        input_kind: args.inputs,
        target: args.target,
        window_s: args.window,
        ..FeatureConfig::default()
    };
    let series = load_all(&args.logs, &features, &fallback)?;
    let (train_set, val_set) = split_by_time(&series, args.val_fraction);
    let mut test_set = Dataset::windowed(train_set.inputs_per_sample, train_set.rows_per_target);
    for s in load_all(&args.test, &features, &fallback)? {
        test_set.extend(&s.data);
    }
    if !args.quiet {
        println!(
            "{} training, {} validation, {} test samples ({} inputs, targets from {}{})",
            train_set.rows(),
            val_set.rows(),
            test_set.rows(),
            train_set.inputs_per_sample,
            args.target,
            if train_set.rows_per_target > 1 {
                format!(", {} samples per target", train_set.rows_per_target)
            } else {
                String::new()
            }
        );
    }
    let config_for =
        |arch: Architecture, activation: Activation, optimizer: OptimizerKind| TrainConfig {
            spec: NetworkSpec {
                architecture: arch,
                activation,
                input_kind: args.inputs,
                inputs: train_set.inputs_per_sample,
                hidden: args.hidden.clone(),
            },
            optimizer: OptimizerConfig {
                kind: optimizer,
                lr: args.lr.unwrap_or_else(|| optimizer.default_lr()),
            },
            epochs: args.epochs,
            batch_size: args.batch_size,
            patience: args.patience,
            seed: args.seed,
        };
    if args.sweep {
        return sweep(args, &train_set, &val_set, &test_set, config_for);
    }
    let [arch] = args.arch[..] else {
        bail!("--arch takes one architecture unless --sweep");
    };
    let members = args.ensemble as usize;
    let configs: Vec<TrainConfig> = (0..members as u64)
        .map(|m| TrainConfig {
            seed: args.seed.wrapping_add(m),
            ..config_for(arch, args.activation, args.optimizer)
        })
        .collect();
    let progress = bar(
        args.quiet,
        (args.epochs * members) as u64,
        if members == 1 {
            "{spinner} epoch {pos}/{len} [{bar:30}] {msg} ({eta} left)"
        } else {
            "{spinner} member-epochs {pos}/{len} [{bar:30}] {msg} ({eta} left)"
        },
    );
    let outcomes = train_members(&train_set, &val_set, &configs, &progress)?;
    progress.finish_and_clear();
    let networks: Vec<Network> = outcomes.iter().map(|o| o.network.clone()).collect();
    Network::save_ensemble(&networks, &args.out)?;
    if !args.quiet {
        for (config, outcome) in configs.iter().zip(&outcomes) {
            println!(
                "{} {} {} hidden {:?}{}: best validation loss {:.5} at epoch {} of {}{}",
                arch,
                args.activation,
                args.optimizer,
                args.hidden,
                if members > 1 {
                    format!(", seed {}", config.seed)
                } else {
                    String::new()
                },
                outcome.history[outcome.best_epoch - 1].val_loss,
                outcome.best_epoch,
                outcome.history.len(),
                if outcome.stopped_early {
                    " (stopped early)"
                } else {
                    ""
                }
            );
        }
        if members > 1 {
            println!("ensemble of {members} (the mean of the members' outputs):");
        }
        report(&networks, &val_set, &test_set, args.target);
        println!("wrote {}", args.out.display());
    }
    Ok(())
}

/// Trains one network per config, on up to as many threads as the machine has cores. Each
/// member is seeded by its own config and trained single-threaded, so the weights do not
/// depend on the number of threads or their scheduling.
fn train_members(
    train_set: &Dataset,
    val_set: &Dataset,
    configs: &[TrainConfig],
    progress: &ProgressBar,
) -> Result<Vec<TrainOutcome>> {
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(configs.len());
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Result<TrainOutcome, NeuralError>>>> =
        Mutex::new((0..configs.len()).map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..threads {
            scope.spawn(|| {
                loop {
                    let m = next.fetch_add(1, Ordering::Relaxed);
                    let Some(config) = configs.get(m) else { break };
                    let outcome = train(train_set, val_set, config, |e| {
                        progress.inc(1);
                        progress.set_message(format!(
                            "seed {} train {:.4} val {:.4}",
                            config.seed, e.train_loss, e.val_loss
                        ));
                    });
                    results.lock().expect("no panics while held")[m] = Some(outcome);
                }
            });
        }
    });
    results
        .into_inner()
        .expect("no panics while held")
        .into_iter()
        .zip(configs)
        .map(|(r, config)| {
            r.expect("every member trained")
                .with_context(|| format!("training the member with seed {}", config.seed))
        })
        .collect()
}

fn bar(quiet: bool, len: u64, template: &str) -> ProgressBar {
    if quiet {
        return ProgressBar::hidden();
    }
    ProgressBar::new(len).with_style(
        ProgressStyle::with_template(template)
            .expect("valid template")
            .progress_chars("=> "),
    )
}

/// MSE per DOF on validation and test, against the targets and against truth, of the
/// members' mean.
fn report(members: &[Network], val: &Dataset, test: &Dataset, target: TargetSource) {
    println!(
        "MSE per DOF ((m/s^2)^2, r_dot (rad/s^2)^2)   {}",
        DOF_NAMES.map(|n| format!("{n:>10}")).join(" ")
    );
    let mut rows = vec![("validation", val)];
    if !test.is_empty() {
        rows.push(("test", test));
    }
    for (name, data) in rows {
        let (vs_target, vs_truth) = mse_per_dof(members, data);
        println!(
            "{:<44} {}",
            format!("{name}, vs {target} target"),
            fmt_row(&vs_target)
        );
        if vs_truth.iter().all(|v| v.is_finite()) {
            println!(
                "{:<44} {}",
                format!("{name}, vs true acceleration"),
                fmt_row(&vs_truth)
            );
        }
    }
}

fn sweep(
    args: &TrainArgs,
    train_set: &Dataset,
    val_set: &Dataset,
    test_set: &Dataset,
    config_for: impl Fn(Architecture, Activation, OptimizerKind) -> TrainConfig,
) -> Result<()> {
    let truth = |d: &Dataset| d.truth.iter().any(|t| t.iter().all(|v| v.is_finite()));
    let (eval_set, eval_name) = if test_set.is_empty() {
        (val_set, "validation")
    } else {
        (test_set, "test")
    };
    let runs = (args.arch.len() * Activation::ALL.len() * OptimizerKind::ALL.len()) as u64;
    let progress = bar(
        args.quiet,
        runs,
        "{spinner} sweep {pos}/{len} [{bar:30}] {msg} ({eta} left)",
    );
    let mut tables = Vec::new();
    for &arch in &args.arch {
        let mut table = Vec::new();
        for activation in Activation::ALL {
            let mut row = [f64::NAN; 4];
            for (c, optimizer) in OptimizerKind::ALL.into_iter().enumerate() {
                progress.set_message(format!("{arch} {activation} {optimizer}"));
                let outcome = train(
                    train_set,
                    val_set,
                    &config_for(arch, activation, optimizer),
                    |_| (),
                )?;
                let (vs_target, vs_truth) =
                    mse_per_dof(std::slice::from_ref(&outcome.network), eval_set);
                // Mean over the four DOF, as the thesis averages its model outputs; against
                // the true acceleration when the logs have ground truth.
                let mse = if vs_truth.iter().all(|v| v.is_finite()) {
                    vs_truth
                } else {
                    vs_target
                };
                row[c] = mse.iter().sum::<f64>() / OUTPUTS as f64;
                progress.inc(1);
            }
            table.push((activation, row));
        }
        tables.push((arch, table));
    }
    progress.finish_and_clear();
    let against = if truth(eval_set) {
        "the true acceleration".to_owned()
    } else {
        format!("the {} target", args.target)
    };
    for (arch, table) in tables {
        println!(
            "\nMSE of the {} model on the {eval_name} set against {against}, mean over the 4 DOF \
             (targets from {}, hidden {:?}, at most {} epochs, seed {})",
            match arch {
                Architecture::PerDof => "1-D (per-DOF)",
                Architecture::Joint => "4-D (joint)",
            },
            args.target,
            args.hidden,
            args.epochs,
            args.seed
        );
        println!(
            "| Non-Linearity | {} |",
            OptimizerKind::ALL.map(|o| o.thesis_label()).join(" | ")
        );
        println!("|---|---|---|---|---|");
        for (activation, row) in table {
            println!(
                "| {} | {} |",
                activation.thesis_label(),
                row.map(|v| format!("{v:.6}")).join(" | ")
            );
        }
    }
    Ok(())
}
