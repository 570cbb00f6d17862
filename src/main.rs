use std::process::ExitCode;

use clap::Parser;

// Why jemalloc: see Cargo.toml (resident memory under sustained overload).
#[cfg(all(unix, not(target_env = "musl")))]
#[global_allocator]
static ALLOCATOR: tikv_jemallocator::Jemalloc = tikv_jemallocator::Jemalloc;

/// jemalloc's options, read once at start (`_RJEM_MALLOC_CONF` still overrides them).
/// `thp:always`: a zeroed allocation (`vec![0.0; n]`, burn's `zeros`) that reuses freed
/// pages is cleared with `memset`; by default jemalloc hands such pages back with
/// `madvise(MADV_DONTNEED)` and takes them again through page faults, with a TLB shootdown
/// on every core, which made a training step twice as long (`multigrasp train` at the
/// default configuration on 2 cores: 443-499 ms a step against 232 ms).
#[cfg(all(unix, not(target_env = "musl")))]
#[unsafe(export_name = "_rjem_malloc_conf")]
static MALLOC_CONF: &u8 = &b"thp:always\0"[0]; // a `const char *` to jemalloc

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
