//! Serves the simulated arm and camera over `multigrasp.v1.RobotController`, on a seeded
//! cluttered table, for PLC-style clients (see proto/multigrasp/v1/robot.proto).
//!
//! cargo run --release -p multigrasp-clients --bin multigrasp-arm -- --listen 127.0.0.1:50061

use std::net::SocketAddr;

use clap::Parser;
use multigrasp_clients::arm_server::serve;
use multigrasp_clients::cell::{CellLayout, SceneSet, make_scene};
use multigrasp_clients::sim_arm::{SimArmConfig, SimCell};
use multigrasp_sim::objects::{LibraryConfig, ObjectLibrary, World};
use multigrasp_sim::scene::SceneSplit;

#[derive(Parser)]
#[command(name = "multigrasp-arm", about = "The simulated dual-gripper arm as a gRPC robot controller")]
struct Args {
    #[arg(long, default_value = "127.0.0.1:50061")]
    listen: SocketAddr,
    #[arg(long, value_enum, default_value_t = SceneSplit::TestSeen)]
    split: SceneSplit,
    #[arg(long, default_value_t = 6)]
    objects: usize,
    /// Seed of the scene and of the arm's noise.
    #[arg(long, default_value_t = 1000)]
    seed: u64,
    /// Object world the scene draws from.
    #[arg(long, value_enum, default_value_t = World::Standard)]
    world: World,
    /// Imported items to add to the world (`multigrasp objects import MESHES --out DIR`).
    #[arg(long, value_name = "DIR")]
    catalogue: Option<std::path::PathBuf>,
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let library = ObjectLibrary::new(LibraryConfig::of(args.world, args.catalogue.as_deref())?)?;
    let set = SceneSet { name: "served".into(), split: args.split, scenes: 1, objects_per_scene: args.objects };
    let scene = make_scene(&library, &set, args.seed)?;
    println!("{} objects on the table", scene.objects.len());
    let cell = SimCell::new(scene, CellLayout::default(), SimArmConfig { seed: args.seed, ..SimArmConfig::default() })?;
    let server = serve(args.listen, cell.arm(), cell.camera()).await?;
    println!("serving multigrasp.v1.RobotController on {}", server.addr);
    tokio::signal::ctrl_c().await?;
    server.shutdown().await?;
    Ok(())
}
