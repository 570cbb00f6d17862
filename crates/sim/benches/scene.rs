//! One labelled scene, end to end: settle, render, scene labels, frame labels.
//! Object-level labels are precomputed once per library object (as GraspNet ships them in
//! the dataset); their cost is measured separately.
use criterion::{Criterion, criterion_group, criterion_main};
use multigrasp_sim::camera::{CameraKind, CameraNoiseModel, CameraPlacement, render};
use multigrasp_sim::labels::{LabelConfig, ObjectLabels, compute_frame_labels, compute_object_labels, compute_scene_labels};
use multigrasp_sim::objects::ObjectLibrary;
use multigrasp_sim::scene::{Scene, SceneConfig, SceneSplit};
use rand::SeedableRng;
use std::collections::HashMap;
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let lib = ObjectLibrary::standard().expect("library");
    let cfg = LabelConfig::default();
    let scene_cfg = SceneConfig::default();
    let probe = Scene::generate(&lib, SceneSplit::Train, &scene_cfg, 1).expect("scene");
    let t = std::time::Instant::now();
    // Only the probe scene's objects: the benchmark scene is always the same seed.
    let labels: HashMap<u32, ObjectLabels> = probe.objects.iter().map(|o| (o.model.id, compute_object_labels(&o.model, &cfg))).collect();
    eprintln!(
        "object labels for the scene's {} objects: {:.1} s ({} label points)",
        probe.objects.len(),
        t.elapsed().as_secs_f64(),
        labels.values().map(|l| l.points.len()).sum::<usize>()
    );
    let get = |id: u32| labels.get(&id);
    let mut g = c.benchmark_group("sim");
    g.sample_size(10);
    g.bench_function("settle_scene", |b| b.iter(|| black_box(Scene::generate(&lib, SceneSplit::Train, &scene_cfg, 1).expect("scene"))));
    let pose = CameraPlacement::default().sample(&mut rand_chacha::ChaCha8Rng::seed_from_u64(1));
    for cam in [CameraKind::Realsense640x360, CameraKind::Realsense1280x720] {
        g.bench_function(format!("render_{}", cam.name()), |b| {
            b.iter(|| black_box(render(&probe, cam, &pose, &CameraNoiseModel::default(), 3)))
        });
    }
    g.bench_function("scene_labels", |b| b.iter(|| black_box(compute_scene_labels(&probe, &get, &cfg))));
    let sl = compute_scene_labels(&probe, &get, &cfg);
    let frame = render(&probe, CameraKind::Realsense640x360, &pose, &CameraNoiseModel::default(), 3);
    g.bench_function("frame_labels_640x360", |b| b.iter(|| black_box(compute_frame_labels(&probe, &sl, &get, &frame, &cfg))));
    g.bench_function("labelled_scene_total_640x360", |b| {
        b.iter(|| {
            let s = Scene::generate(&lib, SceneSplit::Train, &scene_cfg, 1).expect("scene");
            let sl = compute_scene_labels(&s, &get, &cfg);
            let f = render(&s, CameraKind::Realsense640x360, &pose, &CameraNoiseModel::default(), 3);
            black_box(compute_frame_labels(&s, &sl, &get, &f, &cfg))
        })
    });
    g.finish();
    let one = &lib.objects[0];
    let mut g = c.benchmark_group("object");
    g.sample_size(10);
    g.bench_function(format!("object_labels_{}", one.name), |b| b.iter(|| black_box(compute_object_labels(one, &cfg))));
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
