//! `wbwam robot ...`: look at robot models.

use std::path::PathBuf;

use anyhow::{bail, Result};

/// The `wbwam robot` subcommands.
#[derive(clap::Subcommand)]
pub enum RobotCmd {
    /// Print the joint table (order, axis, limits) and the body tree of a model.
    Show {
        /// An MJCF (.xml) or URDF (.urdf) file.
        model: PathBuf,
    },
}

/// Runs a `wbwam robot` subcommand.
pub fn run(cmd: RobotCmd) -> Result<()> {
    match cmd {
        RobotCmd::Show { model } => bail!("robot show {}: not built yet", model.display()),
    }
}
