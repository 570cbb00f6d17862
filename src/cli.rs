//! Command line: `serve` (the main job) and `plan` (one cloud file, no server).

use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand, ValueEnum};
use tracing_subscriber::EnvFilter;

use multigrasp_geometry::gripper::GripperGeometry;
use multigrasp_geometry::io::read_point_cloud;

use crate::config::{Config, PlannerKind};
use crate::frame::{Frame, GripperSet, PlanOptions, SwitchingPolicy};
use crate::plan::{EventSink, Pick, PlanOutcome};
use crate::planner::{BatchItem, ModelBackend, PlannerInfo, build_planner};
use crate::{export, metrics, server};

#[cfg(feature = "tools")]
mod tools;

pub use crate::model_bench::ModelBenchArgs;
#[cfg(feature = "tools")]
pub use tools::{DemoArgs, PredictArgs, SelectorArgs, ToolCommand};

#[derive(Parser, Debug)]
#[command(name = "multigrasp", version, about = "Grasp planning for a dual-gripper (parallel + vacuum) robot cell")]
pub struct Cli {
    /// Log filter, e.g. `info` or `multigrasp=debug`.
    #[arg(long, global = true, env = "RUST_LOG", default_value = "info")]
    pub log: String,
    /// Log lines as text (coloured only on a terminal) or as one JSON object per line, for
    /// log collectors.
    #[arg(long, global = true, value_enum, default_value_t = LogFormat::Text)]
    pub log_format: LogFormat,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Run the gRPC server (default 127.0.0.1:50051, metrics on 127.0.0.1:9464).
    Serve(ServeArgs),
    /// grpc.health.v1 Check of a running server (the configured one by default); exits 0
    /// only when it is SERVING. For container health checks and operators.
    Health(HealthArgs),
    /// Plan grasps for one point-cloud file (PLY, PCD or .npy) and print them.
    Plan(PlanArgs),
    /// Write a synthetic table-top cloud (spheres, cylinders, a box on a table 0.6 m from
    /// the camera) as binary PLY, to try `plan` and the server without a camera.
    SyntheticCloud(SyntheticArgs),
    /// The MultiGraspNet model: parameters per module and FLOPs per stage on a frame.
    #[command(subcommand)]
    Model(ModelCommand),
    /// The developer tools: the simulated dataset, prediction, evaluation, training and the
    /// simulated cell (cargo feature `tools`, on by default; the serving image leaves it out).
    #[cfg(feature = "tools")]
    #[command(flatten)]
    Tools(tools::ToolCommand),
}

/// The service configuration file of the commands that plan (serve, health, plan, predict,
/// demo). Not a global flag: `train --config` names a training configuration instead.
#[derive(Args, Debug, Default)]
pub struct ServiceConfigArg {
    /// TOML configuration file (see README: Configuration); MULTIGRASP_* variables override it.
    #[arg(long = "config", env = "MULTIGRASP_CONFIG")]
    pub path: Option<PathBuf>,
}

impl ServiceConfigArg {
    pub fn load(&self) -> Result<Config> {
        Ok(Config::load(self.path.as_deref())?)
    }
}

#[derive(Subcommand, Debug)]
pub enum ModelCommand {
    /// Parameter count per module and FLOPs per stage for a synthetic (or given) frame.
    Info(ModelInfoArgs),
    /// Gripper-selector accuracy per object on a simulated dataset's frames (the serving
    /// vote, grouped by the true objects).
    #[cfg(feature = "tools")]
    Selector(tools::SelectorArgs),
    /// The forward's time per stage and GFLOP/s (against this machine's GEMM) on a cloud
    /// file, and the served pipeline's stages on the same cloud.
    Bench(crate::model_bench::ModelBenchArgs),
}

#[derive(Args, Debug)]
pub struct ModelInfoArgs {
    /// Checkpoint; without it, an untrained network of `--width`.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Width multiplier of the untrained network (1.0 = the full SPEC §3 layer plan).
    #[arg(long, default_value_t = 1.0)]
    pub width: f32,
    /// Cloud to count FLOPs on (PLY, PCD, .npy); default a synthetic table-top frame.
    #[arg(long)]
    pub input: Option<PathBuf>,
    /// Points of the synthetic frame.
    #[arg(long, default_value_t = 20_000)]
    pub points: usize,
}

#[derive(Args, Debug)]
pub struct SyntheticArgs {
    #[arg(long)]
    pub output: PathBuf,
    #[arg(long, default_value_t = 20_000)]
    pub points: usize,
    /// Depth noise standard deviation, metres.
    #[arg(long, default_value_t = 0.0005)]
    pub noise: f64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

#[derive(Args, Debug)]
pub struct ServeArgs {
    #[command(flatten)]
    pub config: ServiceConfigArg,
    /// gRPC listen address (overrides server.listen).
    #[arg(long)]
    pub listen: Option<SocketAddr>,
    /// Prometheus metrics listen address (overrides server.metrics_listen).
    #[arg(long)]
    pub metrics_listen: Option<SocketAddr>,
    /// Do not serve metrics.
    #[arg(long)]
    pub no_metrics: bool,
    /// Planner to serve (overrides planner.kind).
    #[arg(long, value_enum)]
    pub planner: Option<PlannerKind>,
    /// Where the learned planner's network runs (overrides planner.multigraspnet.backend).
    #[arg(long, value_enum)]
    pub backend: Option<ModelBackend>,
}

#[derive(Args, Debug)]
pub struct HealthArgs {
    #[command(flatten)]
    pub config: ServiceConfigArg,
    /// Address to probe; default server.health_listen if set, else server.listen (a
    /// wildcard bind is probed on loopback).
    #[arg(long)]
    pub addr: Option<SocketAddr>,
    /// Service to ask about; "" asks about the whole server.
    #[arg(long, default_value = "multigrasp.v1.GraspPlanner")]
    pub service: String,
    /// Give up after this long, milliseconds.
    #[arg(long, default_value_t = 3_000)]
    pub timeout_ms: u64,
    /// CA (PEM) to trust: probe over TLS.
    #[arg(long)]
    pub ca: Option<PathBuf>,
    /// Name the server certificate must carry.
    #[arg(long, default_value = "localhost", requires = "ca")]
    pub domain: String,
    /// Client certificate (PEM) for a port with mutual TLS.
    #[arg(long, requires_all = ["ca", "key"])]
    pub cert: Option<PathBuf>,
    /// Key (PEM) of `--cert`.
    #[arg(long, requires = "cert")]
    pub key: Option<PathBuf>,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum GripperChoice {
    Both,
    Parallel,
    Vacuum,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum SwitchingChoice {
    /// The gripper-selector head's vote (planners with one: multigraspnet).
    Learned,
    Zscore,
    None,
}

impl From<SwitchingChoice> for SwitchingPolicy {
    fn from(c: SwitchingChoice) -> Self {
        match c {
            SwitchingChoice::Learned => SwitchingPolicy::Learned,
            SwitchingChoice::Zscore => SwitchingPolicy::ZScore,
            SwitchingChoice::None => SwitchingPolicy::None,
        }
    }
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum LogFormat {
    #[default]
    Text,
    Json,
}

#[derive(Args, Debug)]
pub struct PlanArgs {
    #[command(flatten)]
    pub config: ServiceConfigArg,
    /// Cloud in the camera frame, metres: .ply, .pcd or .npy (N×3 float).
    #[arg(long)]
    pub input: PathBuf,
    /// Planner (overrides planner.kind; by default the one `serve` serves).
    #[arg(long, value_enum)]
    pub planner: Option<PlannerKind>,
    #[arg(long, value_enum, default_value = "both")]
    pub grippers: GripperChoice,
    /// Grasps per gripper.
    #[arg(long, default_value_t = 10)]
    pub max_grasps: usize,
    /// Gripper choice per object; default the planner's own (learned for multigraspnet,
    /// zscore for analytic).
    #[arg(long, value_enum)]
    pub switching: Option<SwitchingChoice>,
    /// Skip the model-free collision check.
    #[arg(long)]
    pub no_collision_check: bool,
    /// Write parallel grasps as a graspnetAPI (N, 17) float32 .npy.
    #[arg(long)]
    pub graspnet_npy: Option<PathBuf>,
    /// Write vacuum grasps as a suctionnetAPI (N, 7) float32 .npy.
    #[arg(long)]
    pub suction_npy: Option<PathBuf>,
    /// Draw the plan as a PNG: the cloud from the camera, the grasps as grippers and cups
    /// coloured by score (red low, green high), object points by the switching mask (blue:
    /// parallel jaw, orange: cup; slate: support).
    #[arg(long)]
    pub render: Option<PathBuf>,
    /// Width of the --render picture, pixels.
    #[arg(long, default_value_t = 960)]
    pub render_width: u32,
    /// Write the cloud and the grippers' bodies as a coloured PLY mesh (MeshLab, Open3D).
    #[arg(long)]
    pub export_ply: Option<PathBuf>,
}

/// Colour codes only for a person at a terminal: a file, a pipe or a log collector gets
/// plain text. A non-empty `NO_COLOR` (no-color.org) turns colour off on a terminal too.
fn log_colour(is_terminal: bool, no_color: Option<&std::ffi::OsStr>) -> bool {
    is_terminal && no_color.is_none_or(|v| v.is_empty())
}

/// Logs go to stdout (tracing-subscriber's default writer), so that is the stream whose
/// terminal decides the colour.
pub fn init_tracing(filter: &str, format: LogFormat) {
    use std::io::IsTerminal;
    let filter = EnvFilter::try_new(filter).unwrap_or_else(|_| EnvFilter::new("info"));
    let colour = log_colour(std::io::stdout().is_terminal(), std::env::var_os("NO_COLOR").as_deref());
    let builder = tracing_subscriber::fmt().with_env_filter(filter).with_target(false).with_ansi(colour);
    // A second initialisation (tests) keeps the first subscriber.
    let _ = match format {
        LogFormat::Text => builder.try_init(),
        // One object per line, the event's fields at the top level beside `level`, `timestamp`
        // and the frame's span (`frame_id`, `sequence`).
        LogFormat::Json => builder.with_ansi(false).json().flatten_event(true).try_init(),
    };
}

pub fn run(cli: Cli) -> Result<()> {
    init_tracing(&cli.log, cli.log_format);
    match cli.command {
        Command::Serve(args) => {
            let mut config = args.config.load()?;
            if let Some(a) = args.listen {
                config.server.listen = a;
            }
            if let Some(a) = args.metrics_listen {
                config.server.metrics_listen = a;
            }
            if args.no_metrics {
                config.server.metrics_enabled = false;
            }
            if let Some(p) = args.planner {
                config.planner.kind = p;
            }
            if let Some(b) = args.backend {
                config.planner.multigraspnet.backend = b;
            }
            serve(config)
        }
        Command::Health(args) => health(args.config.load()?, args),
        Command::Plan(args) => plan(args.config.load()?, args),
        Command::Model(ModelCommand::Info(args)) => model_info(args),
        #[cfg(feature = "tools")]
        Command::Model(ModelCommand::Selector(args)) => tools::model_selector(args),
        Command::Model(ModelCommand::Bench(args)) => crate::model_bench::run(args),
        Command::SyntheticCloud(args) => {
            let scene = multigrasp_geometry::synthetic::tabletop_scene(args.points, args.noise, args.seed)?;
            multigrasp_geometry::io::write_ply_file(&args.output, &scene.points, Some(&scene.normals))?;
            println!("wrote {} points to {}", scene.points.len(), args.output.display());
            Ok(())
        }
        #[cfg(feature = "tools")]
        Command::Tools(command) => tools::run(command),
    }
}

fn serve(config: Config) -> Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    runtime.block_on(async move {
        if config.server.metrics_enabled {
            metrics::install(config.server.metrics_listen)
                .with_context(|| format!("metrics listener on {}", config.server.metrics_listen))?;
            tracing::info!(addr = %config.server.metrics_listen, "Prometheus metrics at /metrics");
        }
        let planner = build_planner(&config).context("loading the planner")?;
        let mut handle = server::start(&config, planner).await?;
        let trigger = handle.take_shutdown_trigger();
        tokio::spawn(async move {
            server::shutdown_signal().await;
            if let Some(t) = trigger {
                let _ = t.send(());
            }
        });
        handle.wait().await?;
        tracing::info!("stopped");
        Ok(())
    })
}

fn health(config: Config, args: HealthArgs) -> Result<()> {
    use crate::probe::{ProbeTarget, ProbeTls, check, target_from_config};
    let tls = args.ca.map(|ca| ProbeTls { ca, domain: args.domain, identity: args.cert.zip(args.key) });
    let target = match args.addr {
        Some(addr) => ProbeTarget { addr, tls },
        None => target_from_config(&config, tls)?,
    };
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    let status = runtime.block_on(check(&target, &args.service, std::time::Duration::from_millis(args.timeout_ms)))?;
    println!("{}: {}", target.addr, status.as_str_name());
    anyhow::ensure!(
        status == tonic_health::pb::health_check_response::ServingStatus::Serving,
        "`{}` is {}",
        args.service,
        status.as_str_name()
    );
    Ok(())
}

#[derive(Debug, thiserror::Error)]
pub enum PlanCommandError {
    #[error("--switching learned needs a gripper-selector head; planner '{0}' has none (use zscore or none)")]
    NoSelector(String),
    #[error("planner '{0}' returned no result for the frame")]
    NoResult(String),
}

/// One planned cloud file: which planner planned it, and what it found.
struct PlannedFile {
    planner: PlannerInfo,
    frame: Frame,
    outcome: PlanOutcome,
    /// The served planner's gripper dimensions, for the pictures.
    gripper: GripperGeometry,
}

/// Plans `args.input` with the planner `serve` would serve (`--planner` overrides
/// planner.kind), so that a file planned here matches what the server answers.
fn plan_file(mut config: Config, args: &PlanArgs) -> Result<PlannedFile> {
    if let Some(p) = args.planner {
        config.planner.kind = p;
    }
    let cloud = read_point_cloud(&args.input).with_context(|| format!("reading {}", args.input.display()))?;
    let grippers = match args.grippers {
        GripperChoice::Both => GripperSet::BOTH,
        GripperChoice::Parallel => GripperSet { parallel: true, vacuum: false },
        GripperChoice::Vacuum => GripperSet { parallel: false, vacuum: true },
    };
    let frame = Frame::from_file_cloud(
        args.input.display().to_string(),
        cloud,
        PlanOptions {
            grippers,
            max_grasps_per_gripper: args.max_grasps,
            max_grasps_per_object: None,
            switching: args.switching.map(SwitchingPolicy::from),
            min_score: 0.0,
            collision_check: !args.no_collision_check,
            // The pictures colour the planner's points by the switching mask.
            return_maps: args.render.is_some() || args.export_ply.is_some(),
            approach_limit: None,
        },
    );
    let mut planner = build_planner(&config).context("loading the planner")?;
    let info = planner.info();
    if frame.options.switching == Some(SwitchingPolicy::Learned) && !info.has_selector {
        return Err(PlanCommandError::NoSelector(info.name).into());
    }
    let outcome = planner
        .plan_batch(&[BatchItem { frame: &frame, events: &EventSink::disabled() }])
        .pop()
        .ok_or_else(|| PlanCommandError::NoResult(info.name.clone()))?
        .with_context(|| format!("planning {}", frame.frame_id))?;
    Ok(PlannedFile { planner: info, frame, outcome, gripper: config.gripper_geometry() })
}

fn plan(config: Config, args: PlanArgs) -> Result<()> {
    let PlannedFile { planner, frame, outcome, gripper } = plan_file(config, &args)?;
    println!(
        "{}: {} points, planner {}, {:.1} ms",
        frame.frame_id,
        outcome.used_points,
        planner.name,
        outcome.timings.total().as_secs_f64() * 1e3
    );
    println!("{:>4} {:>8} {:>7} {:>6} {:>24} {:>24} {:>8}", "rank", "gripper", "score", "object", "position (m)", "approach", "width");
    for (i, p) in outcome.switching.ranked_picks.iter().enumerate() {
        let (pos, approach, width) = match p {
            Pick::Parallel(g) => (g.center.coords, g.approach, format!("{:.3}", g.width)),
            Pick::Vacuum(g) => (g.contact.coords, g.approach(), "-".into()),
        };
        println!(
            "{:>4} {:>8} {:>7.3} {:>6} {:>24} {:>24} {:>8}",
            i + 1,
            p.gripper().name(),
            p.score(),
            p.object_id().map_or("-".into(), |o| o.to_string()),
            format!("{:+.3} {:+.3} {:+.3}", pos.x, pos.y, pos.z),
            format!("{:+.2} {:+.2} {:+.2}", approach.x, approach.y, approach.z),
            width
        );
    }
    for d in &outcome.switching.instances {
        println!("object {:>3}: {:>8} ({} points, confidence {:.2})", d.object_id, d.gripper.name(), d.num_points, d.confidence);
    }
    if let Some(path) = &args.graspnet_npy {
        let bytes = export::graspnet_array(&outcome.parallel)?;
        export::write(path, &bytes).with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {} parallel grasps to {}", outcome.parallel.len(), path.display());
    }
    if let Some(path) = &args.suction_npy {
        let bytes = export::suction_array(&outcome.vacuum)?;
        export::write(path, &bytes).with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {} vacuum grasps to {}", outcome.vacuum.len(), path.display());
    }
    if args.render.is_some() || args.export_ply.is_some() {
        write_pictures(&frame, &outcome, gripper, &args)?;
    }
    Ok(())
}

/// `--render` and `--export-ply`.
fn write_pictures(frame: &Frame, outcome: &PlanOutcome, gripper: GripperGeometry, args: &PlanArgs) -> Result<()> {
    use multigrasp_geometry::render::{PlanScene, picture_camera, plan_ply, render};
    let classified = outcome.maps.as_ref().map(crate::plan::GraspMaps::classified_points).unwrap_or_default();
    let scene = PlanScene { cloud: &frame.points, classified: &classified, parallel: &outcome.parallel, vacuum: &outcome.vacuum, gripper };
    if let Some(path) = &args.render {
        let camera = picture_camera(&frame.points, frame.camera, args.render_width)
            .with_context(|| format!("{}: no point in front of the camera to draw", frame.frame_id))?;
        let png = render(&scene, camera).to_png()?;
        std::fs::write(path, png).with_context(|| format!("writing {}", path.display()))?;
        println!("wrote a {}x{} picture of the plan to {}", camera.width, camera.height, path.display());
    }
    if let Some(path) = &args.export_ply {
        std::fs::write(path, plan_ply(&scene)).with_context(|| format!("writing {}", path.display()))?;
        println!("wrote the cloud and {} grippers to {}", outcome.parallel.len() + outcome.vacuum.len(), path.display());
    }
    Ok(())
}

fn model_info(args: ModelInfoArgs) -> Result<()> {
    use multigrasp_model::{ComputePath, InferenceEngine, MultiGraspNetConfig};
    let engine = match &args.weights {
        Some(path) => InferenceEngine::from_checkpoint(path, ComputePath::Fast)?,
        None => InferenceEngine::random(MultiGraspNetConfig::small(args.width), 0, ComputePath::Fast)?,
    };
    let points: Vec<[f32; 3]> = match &args.input {
        Some(path) => read_point_cloud(path)?.points,
        None => multigrasp_geometry::synthetic::tabletop_scene(args.points, 0.0005, 0)?.points,
    };
    println!("MultiGraspNet: {} parameters, weights sha256 {}", engine.parameter_count(), engine.weights_sha256());
    println!("{:<40} {:>12}", "module", "parameters");
    for (name, n) in engine.parameter_count_by_module() {
        println!("{name:<40} {n:>12}");
    }
    let (voxels, flops) = engine.flops_report(&points)?;
    let total: u64 = flops.iter().map(|(_, f)| f).sum();
    println!();
    println!("frame: {} points, {voxels} voxels at {} m", points.len(), engine.config().voxel_size_m);
    println!("{:<40} {:>12}", "stage", "GFLOP");
    for (name, f) in &flops {
        println!("{name:<40} {:>12.3}", *f as f64 / 1e9);
    }
    println!("{:<40} {:>12.3}", "total", total as f64 / 1e9);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn train_config_is_the_training_config_and_serve_config_the_service_one() {
        #[cfg(feature = "tools")]
        {
            let cli = Cli::try_parse_from(["multigrasp", "train", "--config", "configs/train/default.toml"]).unwrap();
            match cli.command {
                Command::Tools(tools::ToolCommand::Train(a)) => {
                    assert_eq!(a.config.as_deref(), Some(std::path::Path::new("configs/train/default.toml")))
                }
                other => panic!("parsed as {other:?}"),
            }
        }
        let cli = Cli::try_parse_from(["multigrasp", "serve", "--config", "mg.toml", "--no-metrics"]).unwrap();
        match cli.command {
            Command::Serve(a) => assert_eq!(a.config.path.as_deref(), Some(std::path::Path::new("mg.toml"))),
            other => panic!("parsed as {other:?}"),
        }
    }

    fn plan_args(extra: &[&str], input: &std::path::Path) -> PlanArgs {
        let input = input.display().to_string();
        let argv = ["multigrasp", "plan", "--input", input.as_str()].into_iter().chain(extra.iter().copied());
        match Cli::try_parse_from(argv).unwrap().command {
            Command::Plan(a) => a,
            other => panic!("parsed as {other:?}"),
        }
    }

    #[test]
    fn plan_uses_the_planner_serve_serves_and_honours_planner() {
        let dir = tempfile::tempdir().unwrap();
        let cloud = dir.path().join("scene.ply");
        let scene = multigrasp_geometry::synthetic::tabletop_scene(5_000, 0.0005, 3).unwrap();
        multigrasp_geometry::io::write_ply_file(&cloud, &scene.points, None).unwrap();
        // `serve` serves config.planner.kind, the learned planner by default.
        assert_eq!(Config::default().planner.kind, PlannerKind::Multigraspnet);
        let learned = plan_file(Config::default(), &plan_args(&[], &cloud)).unwrap();
        assert_eq!(learned.planner.name, "multigraspnet");
        assert_eq!(learned.outcome.switching.policy, SwitchingPolicy::Learned);

        let analytic = plan_file(Config::default(), &plan_args(&["--planner", "analytic"], &cloud)).unwrap();
        assert_eq!(analytic.planner.name, "analytic");
        assert_eq!(analytic.outcome.switching.policy, SwitchingPolicy::ZScore);
        let mut configured = Config::default();
        configured.planner.kind = PlannerKind::Analytic;
        assert_eq!(plan_file(configured, &plan_args(&["--switching", "none"], &cloud)).unwrap().planner.name, "analytic");

        let err = plan_file(Config::default(), &plan_args(&["--planner", "analytic", "--switching", "learned"], &cloud))
            .err()
            .expect("the analytic planner has no selector");
        assert!(
            matches!(err.downcast_ref::<PlanCommandError>(), Some(PlanCommandError::NoSelector(name)) if name == "analytic"),
            "{err:#}"
        );
    }

    #[test]
    fn log_colour_only_on_a_terminal_without_no_color() {
        use std::ffi::OsStr;
        assert!(log_colour(true, None));
        assert!(log_colour(true, Some(OsStr::new(""))));
        assert!(!log_colour(true, Some(OsStr::new("1"))));
        assert!(!log_colour(false, None));
    }

    #[test]
    fn log_format_is_global() {
        let cli = Cli::try_parse_from(["multigrasp", "serve", "--log-format", "json"]).unwrap();
        assert_eq!(cli.log_format, LogFormat::Json);
        assert_eq!(Cli::try_parse_from(["multigrasp", "serve"]).unwrap().log_format, LogFormat::Text);
    }
}
