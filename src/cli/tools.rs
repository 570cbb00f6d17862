//! The developer commands, behind the cargo feature `tools` (on by default): they link the
//! simulator (rapier3d), the trainer and the client crate, which the serving binary
//! (`--no-default-features`) leaves out.

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use std::path::PathBuf;

use super::ServiceConfigArg;
use crate::config::PlannerKind;
use crate::planner::build_planner;
use crate::server;

#[derive(Subcommand, Debug)]
pub enum ToolCommand {
    /// The simulated dual-gripper dataset: generate, inspect.
    #[command(subcommand)]
    Dataset(multigrasp_sim::cli::DatasetCommand),
    /// Object libraries: import a user's own meshes, list a library.
    #[command(subcommand)]
    Objects(multigrasp_sim::cli::ObjectsCommand),
    /// Run the configured planner over a dataset's test scenes and write its predictions.
    Predict(PredictArgs),
    /// AP of predictions (or of the ground truth) in the paper's Table I layout.
    Evaluate(multigrasp_sim::cli::EvaluateArgs),
    /// Train MultiGraspNet on a simulated dataset (SPEC §4; `configs/train/`).
    Train(multigrasp_train::cli::TrainArgs),
    /// Start the server in-process and run the simulated cell's clear-the-table protocol
    /// against it; prints the Table III summary.
    Demo(DemoArgs),
}

#[derive(Args, Debug)]
pub struct DemoArgs {
    #[command(flatten)]
    pub config: ServiceConfigArg,
    /// Planner to serve (overrides planner.kind).
    #[arg(long, value_enum)]
    pub planner: Option<PlannerKind>,
    #[command(flatten)]
    pub cell: multigrasp_clients::cell::CellArgs,
}

#[derive(Args, Debug)]
pub struct SelectorArgs {
    #[command(flatten)]
    pub config: ServiceConfigArg,
    /// Checkpoint (default: planner.multigraspnet.weights, else the embedded default model).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    #[arg(long, default_value = "data/sim")]
    pub data: PathBuf,
    #[arg(long, value_enum, default_value_t = multigrasp_sim::cli::SplitArg::Test)]
    pub split: multigrasp_sim::cli::SplitArg,
    #[arg(long, value_enum, default_value_t = multigrasp_sim::camera::CameraKind::Realsense640x360)]
    pub camera: multigrasp_sim::camera::CameraKind,
    /// What the selector is scored against: the object's labelled class, or the
    /// visible-seal rule (vacuum where a cup grasp seals on the object in the frame).
    #[arg(long, value_enum, default_value_t = multigrasp_train::config::SelectorTarget::ObjectClass)]
    pub target: multigrasp_train::config::SelectorTarget,
    /// Also write the reports as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

#[derive(Args, Debug)]
pub struct PredictArgs {
    #[command(flatten)]
    pub config: ServiceConfigArg,
    #[arg(long, default_value = "data/sim")]
    pub data: PathBuf,
    /// Prediction directory to write (read by `evaluate --predictions`).
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, value_enum, default_value_t = multigrasp_sim::cli::SplitArg::Test)]
    pub split: multigrasp_sim::cli::SplitArg,
    #[arg(long, value_enum, default_value_t = multigrasp_sim::camera::CameraKind::Realsense640x360)]
    pub camera: multigrasp_sim::camera::CameraKind,
    /// Planner (overrides planner.kind); ignored with `--server`.
    #[arg(long, value_enum)]
    pub planner: Option<PlannerKind>,
    /// Stream the frames through running servers instead of planning in-process (repeatable:
    /// http://host:port, https://host:port or dns:///host:port; balanced, with failover).
    #[arg(long = "server", conflicts_with = "planner")]
    pub servers: Vec<String>,
    /// Per-frame deadline when streaming to a server, ms.
    #[arg(long, default_value_t = 60_000)]
    pub deadline_ms: u64,
    /// With `--server`: PEM CA of the server certificate (turns TLS on).
    #[arg(long, requires = "servers")]
    pub server_ca: Option<PathBuf>,
    /// With `--server`: name the server certificate must carry (default: the target's host).
    #[arg(long, requires = "servers")]
    pub server_domain: Option<String>,
    /// With `--server`: file holding a bearer token.
    #[arg(long, requires = "servers")]
    pub token_file: Option<PathBuf>,
}

pub fn run(command: ToolCommand) -> Result<()> {
    match command {
        ToolCommand::Demo(args) => demo(args.config.load()?, args),
        ToolCommand::Dataset(cmd) => multigrasp_sim::cli::run_dataset(cmd),
        ToolCommand::Objects(cmd) => multigrasp_sim::cli::run_objects(cmd),
        ToolCommand::Evaluate(args) => multigrasp_sim::cli::run_evaluate(args),
        ToolCommand::Train(args) => multigrasp_train::cli::run_train(&args).context("training"),
        ToolCommand::Predict(args) if !args.servers.is_empty() => predict_via_server(args),
        ToolCommand::Predict(args) => {
            let mut config = args.config.load()?;
            if let Some(p) = args.planner {
                config.planner.kind = p;
            }
            let mut planner = build_planner(&config).context("loading the planner")?;
            let started = std::time::Instant::now();
            let n = crate::predict::predict_dataset(
                planner.as_mut(),
                &args.data,
                &args.split.splits(),
                args.camera,
                &args.out,
                config.limits.min_points as usize,
            )?;
            println!(
                "{n} frames planned by {} in {:.1} s; predictions in {}",
                planner.info().name,
                started.elapsed().as_secs_f64(),
                args.out.display()
            );
            Ok(())
        }
    }
}

fn predict_via_server(args: PredictArgs) -> Result<()> {
    use multigrasp_clients::planner::{BearerToken, ClientConfig, PlannerClient, TlsOptions};
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    runtime.block_on(async move {
        let mut config = ClientConfig::new(args.servers.iter().cloned()).with_deadline(std::time::Duration::from_millis(args.deadline_ms));
        if args.server_ca.is_some() || args.server_domain.is_some() {
            config.tls = Some(TlsOptions { ca: args.server_ca.clone(), domain: args.server_domain.clone(), ..TlsOptions::default() });
        }
        config.token = args.token_file.as_deref().map(BearerToken::from_file).transpose()?;
        let client = PlannerClient::with_config(config).await?;
        let started = std::time::Instant::now();
        let n = crate::predict::predict_dataset_via_server(&client, &args.data, &args.split.splits(), args.camera, &args.out).await?;
        println!(
            "{n} frames planned by {} in {:.1} s; predictions in {}",
            args.servers.join(", "),
            started.elapsed().as_secs_f64(),
            args.out.display()
        );
        Ok(())
    })
}

fn demo(mut config: crate::config::Config, args: DemoArgs) -> Result<()> {
    if let Some(p) = args.planner {
        config.planner.kind = p;
    }
    // A free loopback port: the demo must not collide with a running `serve`.
    config.server.listen = std::net::SocketAddr::from(([127, 0, 0, 1], 0));
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    runtime.block_on(async move {
        let planner = build_planner(&config).context("loading the planner")?;
        let handle = server::start(&config, planner).await?;
        let endpoint = format!("http://{}", handle.addr);
        let result = multigrasp_clients::cell::run(&endpoint, &args.cell).await;
        handle.shutdown().await?;
        result.map(|_| ())
    })
}

pub fn model_selector(args: SelectorArgs) -> Result<()> {
    let mut config = args.config.load()?.planner.multigraspnet;
    if args.weights.is_some() {
        config.weights = args.weights.clone();
    }
    let engine = crate::planner::load_engine(&config).context("loading the model")?;
    let reports =
        crate::selector_eval::evaluate_selector(&engine, &args.data, &args.split.splits(), args.camera, config.sample_seed, args.target)?;
    print!("{}", crate::selector_eval::table(&reports));
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_string_pretty(&reports)?).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
