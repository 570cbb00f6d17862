//! Load generator for the multigrasp planner: closed or open loop, one or more endpoints,
//! HDR latency percentiles, errors by status code, `--json` for comparisons.
//!
//! cargo run --release -p multigrasp-clients --bin multigrasp-loadgen -- \
//!     --target http://127.0.0.1:50051 --concurrency 1,4,16 --frames 200

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Parser;
use multigrasp_api::v1 as pb;
use multigrasp_clients::loadgen::{self, LoadSpec, Mode};
use multigrasp_clients::planner::{BearerToken, ClientConfig, PlannerClient, RetryPolicy, TlsOptions, cloud_request};
use multigrasp_geometry::io::read_point_cloud;
use multigrasp_geometry::synthetic::tabletop_scene;

/// Depth noise of the synthetic frame, m (a RealSense-like 0.5 mm).
const SYNTHETIC_NOISE_M: f64 = 0.0005;

#[derive(Parser, Debug)]
#[command(name = "multigrasp-loadgen", version, about = "Load generator for the multigrasp planner")]
struct Args {
    /// Planner target, repeatable: http://host:port, https://host:port or dns:///host:port.
    #[arg(long = "target", default_value = "http://127.0.0.1:50051")]
    targets: Vec<String>,
    /// Closed loop: concurrent streams; a comma list runs one measurement per value.
    #[arg(long, value_delimiter = ',', conflicts_with = "rate")]
    concurrency: Vec<usize>,
    /// Open loop: frames per second; a comma list runs one measurement per value.
    #[arg(long, value_delimiter = ',')]
    rate: Vec<f64>,
    /// Open loop: most frames outstanding at once.
    #[arg(long, default_value_t = 256)]
    max_in_flight: usize,
    /// Frames per measurement (answered or failed).
    #[arg(long)]
    frames: Option<u64>,
    /// Seconds per measurement.
    #[arg(long)]
    duration_s: Option<f64>,
    /// Unmeasured frames before each measurement; default two per endpoint.
    #[arg(long)]
    warmup: Option<u64>,
    /// Measure with the first 1, 2, … N targets in turn (replica scaling in one run).
    #[arg(long, conflicts_with = "each_target")]
    sweep_replicas: bool,
    /// Measure each target on its own in turn (e.g. two server configurations in one run).
    #[arg(long)]
    each_target: bool,
    /// Cloud to send (PLY, PCD, .npy); default a synthetic table-top frame.
    #[arg(long)]
    input: Option<PathBuf>,
    /// Points of the synthetic frame.
    #[arg(long, default_value_t = 20_000)]
    points: usize,
    /// Per-frame deadline, ms.
    #[arg(long, default_value_t = 10_000)]
    deadline_ms: u64,
    /// Tries per frame on UNAVAILABLE (1 = no retries).
    #[arg(long, default_value_t = multigrasp_clients::planner::DEFAULT_MAX_ATTEMPTS)]
    max_attempts: u32,
    /// PEM CA for TLS (also turns TLS on for dns:/// targets).
    #[arg(long)]
    tls_ca: Option<PathBuf>,
    /// PEM client certificate and key for mutual TLS.
    #[arg(long, requires = "tls_key")]
    tls_cert: Option<PathBuf>,
    #[arg(long, requires = "tls_cert")]
    tls_key: Option<PathBuf>,
    /// Name the server certificate must carry (default: the target's host).
    #[arg(long)]
    tls_domain: Option<String>,
    /// File holding a bearer token (sent as `authorization: Bearer …`).
    #[arg(long, conflicts_with = "token_env")]
    token_file: Option<PathBuf>,
    /// Environment variable holding a bearer token.
    #[arg(long)]
    token_env: Option<String>,
    /// Label of the measurements (first column, JSON `label`); with --each-target or
    /// --sweep-replicas a comma list gives one label per target set.
    #[arg(long, default_value = "")]
    label: String,
    /// Print the reports as a JSON array instead of a table.
    #[arg(long)]
    json: bool,
    /// Soak with overload for this many seconds in all (after a capacity measurement of
    /// --soak-warmup-s): open-loop and PlanStream load at each --soak-factors multiple of the
    /// measured capacity; exits 1 when a requirement breaks. Against the first --target.
    #[arg(long, conflicts_with_all = ["concurrency", "rate", "sweep_replicas", "each_target"])]
    soak: Option<f64>,
    /// Load factors of the soak, multiples of the measured capacity.
    #[arg(long, value_delimiter = ',', default_value = "2,4")]
    soak_factors: Vec<f64>,
    /// Seconds of the soak's capacity measurement (also its warm-up).
    #[arg(long, default_value_t = 10.0)]
    soak_warmup_s: f64,
    /// PID of the server on this machine: the soak then checks its resident memory.
    #[arg(long)]
    server_pid: Option<u32>,
    /// Accepted frames' p99 may reach this many times (queue + batch) / capacity; raise it
    /// when the load generator shares the server's cores.
    #[arg(long, default_value_t = loadgen::ACCEPTED_P99_MARGIN)]
    soak_p99_margin: f64,
}

fn client_config(args: &Args, targets: &[String]) -> Result<ClientConfig> {
    let mut c = ClientConfig::new(targets.iter().cloned()).with_deadline(Duration::from_millis(args.deadline_ms));
    c.retry = RetryPolicy { max_attempts: args.max_attempts, ..RetryPolicy::default() };
    // Closed loop keeps one frame in flight per stream; open loop uses unary calls.
    c.stream_window = 1;
    if args.tls_ca.is_some() || args.tls_cert.is_some() || args.tls_domain.is_some() {
        c.tls = Some(TlsOptions {
            ca: args.tls_ca.clone(),
            client_cert: args.tls_cert.clone(),
            client_key: args.tls_key.clone(),
            domain: args.tls_domain.clone(),
        });
    }
    c.token = match (&args.token_file, &args.token_env) {
        (Some(p), _) => Some(BearerToken::from_file(p)?),
        (None, Some(var)) => Some(BearerToken::new(std::env::var(var).with_context(|| format!("reading ${var}"))?)?),
        (None, None) => None,
    };
    Ok(c)
}

/// `--soak`: the whole soak against the first target, a table or JSON, exit 1 on a violation.
async fn soak(args: &Args, request: pb::PlanRequest, points: usize, total_s: f64) -> Result<()> {
    let positive = |s: f64| s.is_finite() && s > 0.0;
    if !positive(total_s) || !positive(args.soak_warmup_s) {
        bail!("--soak and --soak-warmup-s must be > 0 seconds");
    }
    let target = args.targets.first().context("--soak needs a --target")?;
    let mut config = client_config(args, std::slice::from_ref(target))?;
    config.stream_window = loadgen::SOAK_STREAM_WINDOW;
    let client = PlannerClient::with_config(config).await?;
    // Two phases (open loop, streams) per factor share the total.
    let phases = 2 * args.soak_factors.len().max(1);
    let spec = loadgen::SoakSpec {
        warmup: Duration::from_secs_f64(args.soak_warmup_s),
        phase: Duration::from_secs_f64(total_s / phases as f64),
        factors: args.soak_factors.clone(),
        request,
        points,
        server_pid: args.server_pid,
        accepted_p99_margin: args.soak_p99_margin,
    };
    let report = loadgen::soak(&client, &spec).await?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", loadgen::soak_table(&report));
    }
    if !report.violations.is_empty() {
        std::process::exit(1);
    }
    Ok(())
}

#[tokio::main]
async fn main() -> Result<()> {
    let args = Args::parse();
    tracing_subscriber::fmt().with_env_filter(tracing_subscriber::EnvFilter::from_default_env()).with_writer(std::io::stderr).init();
    if args.soak.is_none() && args.frames.is_none() && args.duration_s.is_none() {
        bail!("give --frames, --duration-s or both (or --soak)");
    }
    let points = match &args.input {
        Some(p) => read_point_cloud(p).with_context(|| format!("reading {}", p.display()))?.points,
        None => tabletop_scene(args.points, SYNTHETIC_NOISE_M, 0)?.points,
    };
    let request = cloud_request("loadgen", 0, &points, pb::PlanOptions::default());
    if let Some(total_s) = args.soak {
        return soak(&args, request, points.len(), total_s).await;
    }
    let modes: Vec<Mode> = if !args.rate.is_empty() {
        args.rate.iter().map(|&rate_hz| Mode::Open { rate_hz, max_in_flight: args.max_in_flight }).collect()
    } else if !args.concurrency.is_empty() {
        args.concurrency.iter().map(|&concurrency| Mode::Closed { concurrency }).collect()
    } else {
        vec![Mode::Closed { concurrency: 1 }]
    };
    let target_sets: Vec<Vec<String>> = if args.sweep_replicas {
        (1..=args.targets.len()).map(|k| args.targets[..k].to_vec()).collect()
    } else if args.each_target {
        args.targets.iter().map(|t| vec![t.clone()]).collect()
    } else {
        vec![args.targets.clone()]
    };
    let labels: Vec<&str> = args.label.split(',').collect();
    if labels.len() > 1 && labels.len() != target_sets.len() {
        bail!("--label has {} entries for {} target sets", labels.len(), target_sets.len());
    }
    let mut reports = Vec::new();
    for (set, targets) in target_sets.iter().enumerate() {
        let client = PlannerClient::with_config(client_config(&args, targets)?).await?;
        let endpoints = client.endpoints().len() as u64;
        for &mode in &modes {
            let label = match labels.as_slice() {
                [""] => format!("{endpoints} endpoint(s)"),
                [one] => one.to_string(),
                many => many[set].to_string(),
            };
            let spec = LoadSpec {
                mode,
                frames: args.frames,
                duration: args.duration_s.map(Duration::from_secs_f64),
                warmup_frames: args.warmup.unwrap_or(2 * endpoints),
                request: request.clone(),
                label,
                points: points.len(),
            };
            let report = loadgen::run(&client, &spec).await?;
            if !args.json {
                eprintln!("{}", loadgen::table(std::slice::from_ref(&report)).lines().last().unwrap_or_default());
            }
            reports.push(report);
        }
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&reports)?);
    } else {
        print!("{}", loadgen::table(&reports));
    }
    Ok(())
}
