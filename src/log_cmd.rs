//! `shoal log`: tools for MCAP logs (`recover`: rewrite a log whose writer did not finish).

use std::path::PathBuf;

use anyhow::{Result, bail};

/// Arguments of `shoal log`.
#[derive(clap::Args, Debug)]
pub struct LogArgs {
    #[command(subcommand)]
    command: LogCommand,
}

#[derive(clap::Subcommand, Debug)]
enum LogCommand {
    /// Rewrite a log that was not finished (the process was killed, the machine lost
    /// power) as a complete, indexed MCAP file: every message up to the first damaged or
    /// cut-off record, and every metadata record.
    Recover {
        /// The damaged or unfinished log.
        input: PathBuf,
        /// Where to write the recovered log (never the input).
        output: PathBuf,
        /// Replace `output` if it exists.
        #[arg(long)]
        force: bool,
    },
}

pub fn run(args: &LogArgs) -> Result<()> {
    match &args.command {
        LogCommand::Recover {
            input,
            output,
            force,
        } => {
            if output.exists() && !force {
                bail!(
                    "{} exists: choose another output, or pass --force to replace it",
                    output.display()
                );
            }
            let report = shoal_protocol::recover(input, output)?;
            let state = if report.was_complete {
                "complete already".to_string()
            } else {
                report.damage.unwrap_or_default()
            };
            println!(
                "{}: {} messages and {} metadata records written to {} (input: {state})",
                input.display(),
                report.messages,
                report.metadata,
                output.display()
            );
            Ok(())
        }
    }
}
