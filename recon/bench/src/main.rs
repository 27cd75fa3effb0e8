//! `vantage-recon-bench`: `vantage bench mapper` without the rest of vantage, for a machine
//! with a real GPU (`scripts/gpu-mapper-bench` builds it stripped and runs it in one call).

use anyhow::{Context, Result};
use clap::Parser;
use std::path::PathBuf;
use vantage_recon::sh::ShDegree;
use vantage_recon_bench::{mapper, parse_row};

/// The 3DGS mapper's iterations/s and keyframe integration time on synthetic maps: the CPU
/// reference (the baseline, same run), the CPU footprint path and the GPU kernels of the
/// adapter present. Prints a table and writes JSON.
#[derive(Parser)]
#[command(version)]
struct Args {
    /// Rows as SIZExGAUSSIANS.
    #[arg(long, value_delimiter = ',', value_parser = parse_row,
          default_value = "128x20000,256x100000")]
    rows: Vec<(u32, usize)>,
    /// Timed iterations per row.
    #[arg(long, default_value_t = 5)]
    iterations: usize,
    /// Leave out the GPU rows.
    #[arg(long)]
    no_gpu: bool,
    /// SH degrees of the map's colour (0–3), each a set of rows.
    #[arg(long, value_delimiter = ',', default_value = "0")]
    sh_degrees: Vec<u32>,
    /// A saved map (3DGS `.ply`, e.g. `vantage bench mapper-quality --save-map`) timed as a
    /// row of its own, at `--map-size`.
    #[arg(long)]
    map: Option<PathBuf>,
    #[arg(long, default_value_t = 128)]
    map_size: u32,
    #[arg(short, long, default_value = "bench-mapper.json")]
    output: PathBuf,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let sh_degrees = args
        .sh_degrees
        .into_iter()
        .map(ShDegree::new)
        .collect::<Result<Vec<_>, _>>()
        .context("--sh-degrees")?;
    let saved = match &args.map {
        Some(path) => vec![mapper::SavedMap::read(path, args.map_size)?],
        None => Vec::new(),
    };
    let b = mapper::run(
        &args.rows,
        args.iterations,
        !args.no_gpu,
        &sh_degrees,
        &saved,
    )?;
    print!("{}", mapper::table(&b));
    vantage_files::write_atomic(&args.output, &serde_json::to_vec_pretty(&b)?)
        .with_context(|| format!("writing {}", args.output.display()))?;
    println!("wrote {}", args.output.display());
    Ok(())
}
