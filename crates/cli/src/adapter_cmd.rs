//! `wbwam adapter ...`: the per-robot adapter G_e.

use anyhow::{bail, Result};

/// The `wbwam adapter` subcommands.
#[derive(clap::Subcommand)]
pub enum AdapterCmd {
    /// Train G_e on retargeted pairs.
    Train,
}

/// Runs a `wbwam adapter` subcommand.
pub fn run(cmd: AdapterCmd) -> Result<()> {
    match cmd {
        AdapterCmd::Train => bail!("adapter train: not built yet"),
    }
}
