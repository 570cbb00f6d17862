//! The trainer without the server binary: `cargo run -p multigrasp-train --example train --
//! --config configs/train/default.toml` (same flags as `multigrasp train`).

use clap::Parser;

#[derive(Parser)]
struct Cli {
    #[command(flatten)]
    args: multigrasp_train::cli::TrainArgs,
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let cli = Cli::parse();
    multigrasp_train::cli::run_train(&cli.args)?;
    Ok(())
}
