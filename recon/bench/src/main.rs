//! `vantage-recon-bench`: `vantage bench mapper` without the rest of vantage, for a machine
//! with a real GPU (`scripts/gpu-mapper-bench` builds it stripped and runs it in one call).

use anyhow::{Context, Result};
use clap::Parser;
use std::path::PathBuf;
use vantage_recon_bench::mapper;

/// The 3DGS mapper's iterations/s and keyframe integration time on synthetic maps (and a
/// saved one): the CPU reference (the baseline, same run), the CPU footprint path and the GPU
/// kernels of the adapter present. Prints a table and writes JSON.
#[derive(Parser)]
#[command(version)]
struct Args {
    #[command(flatten)]
    bench: mapper::MapperArgs,
    #[arg(short, long, default_value = "bench-mapper.json")]
    output: PathBuf,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let b = args.bench.run(&[(128, 20_000), (256, 100_000)])?;
    print!("{}", mapper::table(&b));
    vantage_files::write_atomic(&args.output, &serde_json::to_vec_pretty(&b)?)
        .with_context(|| format!("writing {}", args.output.display()))?;
    println!("wrote {}", args.output.display());
    Ok(())
}
