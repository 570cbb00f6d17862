//! A pick on the simulated cell end to end: tool change, approach, suction decided by the
//! world's grasp physics, lift, drop in the bin, the table re-settled.
mod common;

use common::box_with_top_pick;
use multigrasp_clients::cell::{AttemptOutcome, CellLayout, PickCandidate, RunnerConfig, ensure_tool, execute_pick, pointing_down};
use multigrasp_clients::robot::*;
use multigrasp_clients::sim_arm::{SimArmConfig, SimCell};
use multigrasp_sim::objects::{Family, ObjectLibrary};
use multigrasp_sim::scene::{Scene, SceneConfig};
use nalgebra::{Isometry3, Point3, Translation3};

#[tokio::test]
async fn vacuum_pick_of_a_box_lands_in_the_bin() {
    // Test-only ground truth: the centre of the box's upward face, straight down.
    let (scene, top, pick) = box_with_top_pick();
    let direct = scene.execute_vacuum(
        &multigrasp_geometry::grasp::VacuumGrasp { contact: top, normal: nalgebra::Vector3::z(), score: 1.0, object_id: None },
        &Default::default(),
    );
    assert!(direct.success, "the physics accepts this grasp: {direct:?}");
    let instance = scene.objects[0].instance;
    let layout = CellLayout::default();
    // No execution noise, so the outcome is the physics' verdict on this exact grasp.
    let arm_cfg = SimArmConfig { position_noise: 0.0, rotation_noise: 0.0, ..SimArmConfig::default() };
    let cell = SimCell::new(scene, layout.clone(), arm_cfg).unwrap();
    let mut arm = cell.arm();
    assert!(ensure_tool(&mut arm, &layout, ToolId::Vacuum).await.unwrap());
    assert!(!ensure_tool(&mut arm, &layout, ToolId::Vacuum).await.unwrap());
    let outcome = execute_pick(&mut arm, &layout, &RunnerConfig::default(), &pick).await.unwrap();
    assert_eq!(outcome, AttemptOutcome::Picked);
    let audit = cell.audit().unwrap();
    assert_eq!(audit.binned, vec![instance]);
    assert!(audit.on_table.is_empty());
    assert_eq!(audit.attempts.len(), 1);
    assert!(audit.attempts[0].success);
    // The same suction in mid-air (the object gone) holds nothing.
    let again = execute_pick(&mut arm, &layout, &RunnerConfig::default(), &pick).await.unwrap();
    assert_eq!(again, AttemptOutcome::Missed);
}

/// A parallel grasp across a box's narrow side, straight down, executed by the arm at every
/// depth the planners use (1–4 cm past the grasp centre): the arm's fixed fingers must make
/// each one the grasp the evaluator accepts (the same closing line, 2.5 cm below the top: a
/// 4 cm deep grasp then has the box between the fingers up to 1.5 cm above the top, where
/// fingers as short as the shallowest grasp's would put the palm into the box).
#[tokio::test]
async fn parallel_picks_of_a_box_hold_at_every_planned_depth() {
    use multigrasp_geometry::grasp::ParallelGrasp;
    use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
    let lib = ObjectLibrary::standard().unwrap();
    let config = SceneConfig { min_objects: 1, max_objects: 1, ..SceneConfig::default() };
    let layout = CellLayout::default();
    let mut tried = 0;
    for obj_id in lib.objects.iter().filter(|o| o.family == Family::Box).map(|o| o.id) {
        let scene = Scene::generate_with(&lib, &[obj_id], &config, 4).unwrap();
        let obj = &scene.objects[0];
        let world: Vec<Point3<f32>> = obj.model.surface_points.iter().map(|&p| obj.pose * Point3::from(p)).collect();
        let top = world.iter().map(|p| p.z).fold(f32::MIN, f32::max);
        // The box's narrower horizontal axis and its extent along it.
        let axes = [obj.pose.rotation * Vector3::x(), obj.pose.rotation * Vector3::y(), obj.pose.rotation * Vector3::z()];
        let extent = |a: &Vector3<f32>| {
            world.iter().map(|p| p.coords.dot(a)).fold(f32::MIN, f32::max) - world.iter().map(|p| p.coords.dot(a)).fold(f32::MAX, f32::min)
        };
        let Some(closing) = axes.iter().filter(|a| a.z.abs() < 0.1).min_by(|a, b| extent(a).total_cmp(&extent(b))) else { continue };
        let (span, height) = (extent(closing), top);
        if span > 0.07 || height < 0.05 {
            continue;
        }
        let closing = Vector3::new(closing.x, closing.y, 0.0).normalize();
        let middle = Point3::from(world.iter().map(|p| p.coords).sum::<Vector3<f32>>() / world.len() as f32);
        let line = Point3::new(middle.x, middle.y, top - 0.025);
        let approach = -Vector3::z();
        let rotation = Matrix3::from_columns(&[approach, closing, approach.cross(&closing)]);
        tried += 1;
        for depth in [0.01f32, 0.02, 0.03, 0.04] {
            // graspnetAPI closes at centre + approach · depth / 2: keep that line fixed.
            let center = line - approach * (depth / 2.0);
            let grasp = ParallelGrasp::from_rotation(center, &Rotation3::from_matrix_unchecked(rotation), span + 0.01, depth, 1.0, None);
            let direct = scene.execute_parallel(&grasp, &Default::default());
            assert!(direct.success, "box {obj_id}, depth {depth}: the evaluator accepts this grasp: {direct:?}");
            let tip = center + approach * depth;
            let to_base = layout.base_in_world.inverse();
            let tip_base = to_base * tip.cast::<f64>();
            let rot_base = to_base.rotation * UnitQuaternion::from_matrix(&rotation.cast::<f64>());
            let pick = PickCandidate {
                tool: ToolId::Parallel,
                score: 1.0,
                tcp: Isometry3::from_parts(Translation3::from(tip_base.coords), rot_base),
                width: grasp.width as f64,
                object_id: 0,
                point: to_base * center.cast::<f64>(),
            };
            let arm_cfg = SimArmConfig { position_noise: 0.0, rotation_noise: 0.0, ..SimArmConfig::default() };
            let cell = SimCell::new(scene.clone(), layout.clone(), arm_cfg).unwrap();
            let mut arm = cell.arm();
            ensure_tool(&mut arm, &layout, ToolId::Parallel).await.unwrap();
            let outcome = execute_pick(&mut arm, &layout, &RunnerConfig::default(), &pick).await.unwrap();
            assert_eq!(outcome, AttemptOutcome::Picked, "box {obj_id}, depth {depth}: {:?}", cell.audit().unwrap().attempts);
        }
    }
    assert!(tried > 0, "the library has a box narrow and tall enough");
}

/// The runner's drawing of the jaws is the simulated arm's gripper: the box physics checks
/// against the table (fingertips back to the palm's rear face, both fingers, the height).
#[test]
fn layout_jaws_are_the_simulated_grippers() {
    let jaws = CellLayout::default().parallel_jaws;
    let arm = SimArmConfig::default();
    let g = &arm.gripper;
    let close = |a: f64, b: f32| (a - b as f64).abs() < 1e-6;
    assert!(close(jaws.length, arm.finger_depth + g.depth_base + g.finger_width), "{jaws:?}");
    assert!(close(jaws.finger_width, g.finger_width));
    assert!(close(jaws.height, g.height));
}

/// Straight down with the fingertips 1 mm above the table: raised to the clearance; 2 cm
/// into the table: beyond the largest raise, left as planned; well above: unchanged.
#[test]
fn table_clearance_raises_grazing_grasps_only() {
    use multigrasp_clients::cell::clear_of_table;
    let layout = CellLayout::default();
    let jaws = layout.parallel_jaws;
    let table = layout.table_top_z();
    assert!(table.abs() < 1e-12, "the table top is the base's z = 0 in the default cell");
    let down = |tip_z: f64| Isometry3::from_parts(Translation3::new(0.5, 0.0, tip_z), pointing_down());
    // Pointing down, the fingertips (the TCP's x = 0) are the lowest points: the jaws'
    // height and opening lie in the horizontal plane, so the lowest z is the TCP's.
    assert!((jaws.lowest_z(&down(0.05), 0.04) - 0.05).abs() < 1e-9);
    let raised = clear_of_table(&down(0.001), &jaws, 0.04, table, 0.004);
    assert!((raised.translation.z - 0.004).abs() < 1e-9, "{raised:?}");
    assert!((jaws.lowest_z(&raised, 0.04) - 0.004).abs() < 1e-9);
    assert_eq!(raised.rotation, down(0.001).rotation);
    assert_eq!(clear_of_table(&down(-0.02), &jaws, 0.04, table, 0.004), down(-0.02));
    assert_eq!(clear_of_table(&down(0.05), &jaws, 0.04, table, 0.004), down(0.05));
    // A horizontal approach: the jaws' lower edge is half the height below the TCP.
    let side = Isometry3::from_parts(Translation3::new(0.5, 0.0, 0.011), nalgebra::UnitQuaternion::identity());
    let r = clear_of_table(&side, &jaws, 0.04, table, 0.004);
    assert!((jaws.lowest_z(&r, 0.04) - 0.004).abs() < 1e-9 && (r.translation.z - 0.014).abs() < 1e-9, "{r:?}");
}
