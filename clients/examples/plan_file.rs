//! Sends one point-cloud file to a running server and prints the recommended pick.
//!
//! cargo run --release -p multigrasp-clients --example plan_file -- --input cloud.ply

use std::path::PathBuf;
use std::time::Duration;

use clap::Parser;
use multigrasp_api::v1 as pb;
use multigrasp_clients::planner::PlannerClient;
use multigrasp_geometry::io::read_point_cloud;

#[derive(Parser)]
struct Args {
    /// PLY, PCD or .npy cloud in the camera frame, metres.
    #[arg(long)]
    input: PathBuf,
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    endpoint: String,
    /// Per-call deadline, milliseconds.
    #[arg(long, default_value_t = 5000)]
    deadline_ms: u64,
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let cloud = read_point_cloud(&args.input)?;
    let mut client = PlannerClient::connect(&args.endpoint, Duration::from_millis(args.deadline_ms)).await?;
    let info = client.model_info().await?;
    println!("planner {} {} ({} parameters)", info.planner, info.version, info.parameter_count);
    let options = pb::PlanOptions { max_grasps_per_gripper: 10, ..Default::default() };
    let plan = client.plan_cloud(&args.input.display().to_string(), 0, &cloud.points, options).await?;
    println!("{} parallel, {} vacuum grasps", plan.parallel_grasps.len(), plan.vacuum_grasps.len());
    match &plan.recommended_pick {
        Some(g) => {
            let p = g.position.unwrap_or_default();
            let gripper = pb::GripperType::try_from(g.gripper).map_or("unknown", |t| t.as_str_name());
            println!("next pick: {gripper} score {:.3} at ({:+.3}, {:+.3}, {:+.3}) m, object {}", g.score, p.x, p.y, p.z, g.object_id);
        }
        None => println!("nothing to pick"),
    }
    if let Some(s) = &plan.summary {
        println!("server time {:.1} ms (queue {:.1} ms, batch of {})", s.total_ms, s.queue_ms, s.batch_size);
    }
    Ok(())
}
