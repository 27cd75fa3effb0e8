//! `vantage doctor` and `vantage config show`: the configuration layers `vantage run` reads,
//! and the preflight checks against them.

use anyhow::{bail, Result};
use clap::Subcommand;
use vantage_runtime::config::RunConfig;

#[derive(Subcommand)]
pub enum ConfigWhich {
    /// Every key with its value and where it came from (default, system file, --config, --set).
    Show(ConfigArgs),
}

/// The configuration layers `vantage run` reads: defaults < $VANTAGE_CONFIG or
/// /etc/vantage/config.toml < --config < --set.
#[derive(clap::Args)]
pub struct ConfigArgs {
    #[command(flatten)]
    pub layers: vantage_runtime::layered::LayerArgs,
}

impl ConfigArgs {
    pub fn load(&self) -> Result<vantage_runtime::layered::Layered<RunConfig>> {
        let system = vantage_runtime::layered::system_config()?;
        Ok(RunConfig::load(
            system.as_deref(),
            self.layers.config.as_deref(),
            &self.layers.sets,
        )?)
    }
}

pub fn doctor(args: ConfigArgs) -> Result<()> {
    let loaded = args.load();
    let checks = vantage_runtime::doctor::run(
        loaded
            .as_ref()
            .map(|l| &l.config)
            .map_err(|e| format!("{e:#}")),
    );
    print!("{}", vantage_runtime::doctor::table(&checks));
    if checks
        .iter()
        .any(|c| c.status == vantage_runtime::doctor::Status::Fail)
    {
        bail!("a check failed: fix it before `vantage run`");
    }
    println!("ready to run");
    Ok(())
}
