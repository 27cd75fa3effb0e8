//! `vantage view`: the Rerun viewer on a recording, or waiting for a live run.

use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct ViewArgs {
    /// `.rrd` recordings to open (`--rerun FILE` of demo, run, eval, train). Without one,
    /// the viewer waits for runs started with `--rerun-connect`.
    pub files: Vec<PathBuf>,
    /// The viewer executable (default: $VANTAGE_RERUN, else the repository's
    /// .venv/bin/rerun that scripts/install-deps makes, else `rerun` on the PATH).
    #[arg(long)]
    pub viewer: Option<PathBuf>,
}

/// The viewer to start, as `--viewer` documents.
pub fn viewer(explicit: Option<&Path>) -> PathBuf {
    explicit
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("VANTAGE_RERUN").map(PathBuf::from))
        .or_else(|| {
            let venv = vantage_sim_bridge::assets::resolve(Path::new(".venv/bin/rerun"));
            venv.is_absolute().then_some(venv)
        })
        .unwrap_or_else(|| PathBuf::from("rerun"))
}

pub fn run(args: ViewArgs) -> Result<()> {
    for f in &args.files {
        if !f.is_file() {
            bail!(
                "{} is not a file: give a recording written with `--rerun FILE.rrd`",
                f.display()
            );
        }
    }
    let exe = viewer(args.viewer.as_deref());
    // vantage's layout (scripts/rerun-blueprint writes it) for every recording it opens
    let blueprint = vantage_sim_bridge::assets::resolve(Path::new("assets/rerun/vantage.rbl"));
    let mut command = std::process::Command::new(&exe);
    command.args(&args.files);
    if blueprint.is_file() {
        command.arg(&blueprint);
    }
    let status = command
        .status()
        .with_context(|| {
            format!(
                "starting the Rerun viewer {}: run scripts/install-deps (it installs rerun-sdk {} into .venv), or give --viewer",
                exe.display(),
                RERUN_VERSION
            )
        })?;
    if !status.success() {
        bail!("the viewer {} exited with {status}", exe.display());
    }
    Ok(())
}

/// The SDK version this binary records with; the viewer must be the same version.
pub const RERUN_VERSION: &str = "0.36.3";
