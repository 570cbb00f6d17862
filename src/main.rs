use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = multigrasp::cli::Cli::parse();
    match multigrasp::cli::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
