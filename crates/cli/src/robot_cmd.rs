//! `wbwam robot ...`: look at robot models.

use std::path::PathBuf;

use anyhow::{Context, Result};
use wbwam_robot::describe::{describe, load_named};

/// The `wbwam robot` subcommands.
#[derive(clap::Subcommand)]
pub enum RobotCmd {
    /// Print the joint table (order, axis, limits) and the body tree of a model.
    Show {
        /// An MJCF (.xml, .mjcf) or URDF (.urdf) file, or a built-in model: `g1` (the G1 29-DoF MJCF
        /// GMR solves IK on), `g1-hw` (Unitree's G1 29-DoF MJCF, hardware limits) or `g1-urdf`.
        model: PathBuf,
    },
}

/// Runs a `wbwam robot` subcommand.
pub fn run(cmd: RobotCmd) -> Result<()> {
    match cmd {
        RobotCmd::Show { model } => {
            let (loaded, source) = load_named(&model).with_context(|| format!("loading robot model {}", model.display()))?;
            print!("{}", describe(&loaded, &source));
            Ok(())
        }
    }
}
