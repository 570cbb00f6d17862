//! A pick on the simulated cell end to end: tool change, approach, suction decided by the
//! world's grasp physics, lift, drop in the bin, the table re-settled.
use multigrasp_clients::cell::candidates::PickCandidate;
use multigrasp_clients::cell::layout::{CellLayout, pointing_down};
use multigrasp_clients::cell::runner::{AttemptOutcome, RunnerConfig, ensure_tool, execute_pick};
use multigrasp_clients::robot::*;
use multigrasp_clients::sim_arm::{SimArmConfig, SimCell};
use multigrasp_sim::objects::{Family, ObjectLibrary};
use multigrasp_sim::scene::{Scene, SceneConfig};
use nalgebra::{Isometry3, Point3, Translation3};

#[tokio::test]
async fn vacuum_pick_of_a_box_lands_in_the_bin() {
    let lib = ObjectLibrary::standard().unwrap();
    let boxes: Vec<u32> = lib.objects.iter().filter(|o| o.family == Family::Box && o.material.porosity == 0.0).map(|o| o.id).collect();
    let config = SceneConfig { min_objects: 1, max_objects: 1, ..SceneConfig::default() };
    let scene = Scene::generate_with(&lib, &boxes[..1], &config, 4).unwrap();
    let obj = &scene.objects[0];
    // Test-only ground truth: the centre of the box's upward face, straight down.
    let up: Vec<Point3<f32>> = obj
        .model
        .surface_points
        .iter()
        .zip(&obj.model.surface_normals)
        .filter(|(_, n)| (obj.pose.rotation * *n).z > 0.98)
        .map(|(p, _)| obj.pose * p)
        .collect();
    assert!(up.len() > 10, "the box rests on a face");
    let top = Point3::from(up.iter().map(|p| p.coords).sum::<nalgebra::Vector3<f32>>() / up.len() as f32);
    let direct = scene.execute_vacuum(&multigrasp_sim::grasp::VacuumGrasp { point: top, normal: nalgebra::Vector3::z(), score: 1.0 }, &Default::default());
    assert!(direct.success, "the physics accepts this grasp: {direct:?}");
    let instance = obj.instance;
    let layout = CellLayout::default();
    let top_base = layout.base_in_world.inverse() * top.cast::<f64>();
    let pick = PickCandidate {
        tool: ToolId::Vacuum,
        score: 1.0,
        tcp: Isometry3::from_parts(Translation3::from(top_base.coords), pointing_down()),
        width: 0.0,
        object_id: 0,
        point: top_base,
    };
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
