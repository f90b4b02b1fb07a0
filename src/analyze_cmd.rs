//! `shoal analyze`: metrics, tables and plots from an MCAP log (the work is in
//! `shoal-analysis`; this prints the table and says where the report went).

use std::path::PathBuf;

use anyhow::{Context, Result};
use shoal_analysis::{ReportOptions, analyze_file, summary_table, write_report};

/// Arguments of `shoal analyze`.
#[derive(clap::Args, Debug)]
pub struct AnalyzeArgs {
    /// The MCAP log (from `shoal sim`, the estimator, `shoal demo` or `shoal replay`).
    // Not named `log`: that is the global `--log` filter option.
    #[arg(value_name = "LOG")]
    input: PathBuf,

    /// Report directory (created): metrics.json, metrics.csv, errors.csv,
    /// innovations.csv and plots/<fleet>/<vehicle>_*.{png,svg}.
    #[arg(long, default_value = "report")]
    out: PathBuf,

    /// Metrics and CSV only, no plots.
    #[arg(long)]
    no_plots: bool,

    /// No table on the console (warnings still go to stderr).
    #[arg(long)]
    quiet: bool,
}

pub fn run(args: &AnalyzeArgs) -> Result<()> {
    let analysis =
        analyze_file(&args.input).with_context(|| format!("analysing {}", args.input.display()))?;
    if let Some(why) = &analysis.metrics.input.truncated {
        // On stderr as well, so that a script that only keeps metrics.json still hears it.
        tracing::warn!(
            "{} is truncated ({why}); analysed {} messages up to the last complete chunk",
            args.input.display(),
            analysis.metrics.input.records
        );
    }
    let files = write_report(
        &analysis,
        &args.out,
        ReportOptions {
            plots: !args.no_plots,
        },
    )
    .context("writing the report")?;
    if !args.quiet {
        print!("{}", summary_table(&analysis.metrics));
        println!(
            "wrote {} files to {} (metrics.json, CSV{})",
            files.files.len(),
            args.out.display(),
            if args.no_plots { "" } else { ", plots/" }
        );
    }
    Ok(())
}
