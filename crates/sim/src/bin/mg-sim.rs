//! Standalone front end of the simulated world (the main `multigrasp` binary mounts the same
//! commands): `mg-sim dataset generate|info`, `mg-sim evaluate`.
use clap::Parser;
use multigrasp_sim::cli::{DatasetCommand, EvaluateArgs, run_dataset, run_evaluate};

#[derive(Parser)]
#[command(
    name = "mg-sim",
    about = "multigrasp simulated world: dataset generation and AP evaluation"
)]
enum Command {
    /// Synthetic GraspNet-like dataset.
    #[command(subcommand)]
    Dataset(DatasetCommand),
    /// AP of predictions (or of the ground truth) on the test splits, Table I layout.
    Evaluate(EvaluateArgs),
}

fn main() -> anyhow::Result<()> {
    match Command::parse() {
        Command::Dataset(cmd) => run_dataset(cmd),
        Command::Evaluate(args) => run_evaluate(args),
    }
}
