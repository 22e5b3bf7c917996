//! `wbwam retarget`: human motion onto a robot.

use std::path::PathBuf;

use anyhow::{bail, Result};

/// Arguments of `wbwam retarget`.
#[derive(clap::Args)]
pub struct RetargetArgs {
    /// A motion file the motion library reads, or a folder of them.
    pub input: PathBuf,
}

/// Runs `wbwam retarget`.
pub fn run(args: &RetargetArgs) -> Result<()> {
    bail!("retarget {}: not built yet", args.input.display())
}
