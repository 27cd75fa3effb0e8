//! `vantage curves`: the learning curves of training runs overlaid in one PNG.

use anyhow::Result;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct CurvesArgs {
    /// Run folders (each with its log.jsonl). Repeatable.
    #[arg(long = "run", required = true)]
    pub runs: Vec<PathBuf>,
    #[arg(short, long, default_value = "curves.png")]
    pub output: PathBuf,
}

pub fn run(args: CurvesArgs) -> Result<()> {
    vantage_lab::train::log::compare_runs(&args.output, &args.runs)?;
    println!("written to {}", args.output.display());
    Ok(())
}
