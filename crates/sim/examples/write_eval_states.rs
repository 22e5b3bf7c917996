//! Rewrites `crates/sim/assets/eval_states.json`, the committed evaluation initial states, from
//! the generator. Run deliberately (`cargo run -p wbwam-sim --example write_eval_states`) when the
//! evaluation states are meant to change; a test fails while file and generator disagree.

use std::path::Path;
use std::process::ExitCode;

use wbwam_sim::task::{InitState, TaskKind};

fn main() -> ExitCode {
    let all: Vec<InitState> = TaskKind::ALL.into_iter().flat_map(InitState::draw_evaluation).collect();
    let path = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/assets/eval_states.json"));
    let text = match serde_json::to_string_pretty(&all) {
        Ok(t) => t + "\n",
        Err(e) => {
            eprintln!("cannot serialize the states: {e}");
            return ExitCode::FAILURE;
        }
    };
    match wbwam_atomic::write(path, text.as_bytes()) {
        Ok(()) => {
            println!("wrote {} ({} states)", path.display(), all.len());
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("cannot write {}: {e}", path.display());
            ExitCode::FAILURE
        }
    }
}
