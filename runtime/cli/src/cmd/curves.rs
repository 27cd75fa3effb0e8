//! `vantage curves`: the learning curves of training runs overlaid in one PNG; of one run,
//! its six panels as training draws them (`curves.png`), redrawn from its log.

use anyhow::Result;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct CurvesArgs {
    /// Run folders (each with its log.jsonl). Repeatable; one run gets the six panels that
    /// training writes to its curves.png.
    #[arg(long = "run", required = true)]
    pub runs: Vec<PathBuf>,
    #[arg(short, long, default_value = "curves.png")]
    pub output: PathBuf,
}

pub fn run(args: CurvesArgs) -> Result<()> {
    use vantage_lab::train::log;
    match args.runs.as_slice() {
        [one] => log::plot_curves(&args.output, &log::read_run(one)?)?,
        runs => log::compare_runs(&args.output, runs)?,
    }
    println!("written to {}", args.output.display());
    Ok(())
}
