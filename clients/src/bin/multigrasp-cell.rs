//! The simulated robot cell against a running planner server: the paper's clear-the-table
//! protocol with every switching policy, reported in the Table III layout.
//!
//! multigrasp serve &   # then
//! cargo run --release -p multigrasp-clients --bin multigrasp-cell -- --endpoint http://127.0.0.1:50051

use clap::Parser;
use multigrasp_clients::cell::{CellArgs, run};

#[derive(Parser)]
#[command(name = "multigrasp-cell", about = "Clear-the-table runs of the simulated dual-gripper cell against a planner")]
struct Args {
    /// Planner server.
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    endpoint: String,
    #[command(flatten)]
    cell: CellArgs,
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    run(&args.endpoint, &args.cell).await?;
    Ok(())
}
