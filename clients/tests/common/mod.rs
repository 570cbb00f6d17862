//! Shared fixtures of the client crate's integration tests.
#![allow(dead_code)]

use multigrasp_clients::cell::{CellLayout, PickCandidate, pointing_down};
use multigrasp_clients::robot::ToolId;
use multigrasp_sim::objects::{Family, ObjectLibrary};
use multigrasp_sim::scene::{Scene, SceneConfig};
use nalgebra::{Isometry3, Point3, Translation3};

/// One sealing box resting on the table, the centre of its upward face (world frame; test-only
/// ground truth) and the straight-down cup pick there in the default layout's base frame.
pub fn box_with_top_pick() -> (Scene, Point3<f32>, PickCandidate) {
    let lib = ObjectLibrary::standard().unwrap();
    let boxes: Vec<u32> = lib.objects.iter().filter(|o| o.family == Family::Box && o.material.porosity == 0.0).map(|o| o.id).collect();
    let config = SceneConfig { min_objects: 1, max_objects: 1, ..SceneConfig::default() };
    let scene = Scene::generate_with(&lib, &boxes[..1], &config, 4).unwrap();
    let obj = &scene.objects[0];
    let up: Vec<Point3<f32>> = obj
        .model
        .surface_points
        .iter()
        .zip(&obj.model.surface_normals)
        .filter(|(_, n)| (obj.pose.rotation * *n).z > 0.98)
        .map(|(&p, _)| obj.pose * Point3::from(p))
        .collect();
    assert!(up.len() > 10, "the box rests on a face");
    let top = Point3::from(up.iter().map(|p| p.coords).sum::<nalgebra::Vector3<f32>>() / up.len() as f32);
    let top_base = CellLayout::default().base_in_world.inverse() * top.cast::<f64>();
    let pick = PickCandidate {
        tool: ToolId::Vacuum,
        score: 1.0,
        tcp: Isometry3::from_parts(Translation3::from(top_base.coords), pointing_down()),
        width: 0.0,
        object_id: 0,
        point: top_base,
    };
    (scene, top, pick)
}
