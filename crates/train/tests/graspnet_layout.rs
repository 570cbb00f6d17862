//! The GraspNet-1Billion reader on a one-frame fixture in that layout (written by
//! tests/fixtures/make_graspnet_fixture.py with scipy.io.savemat and numpy, as GraspNet's
//! files are): meta, depth, label, graspness, grasp labels in both forms, collision labels,
//! the refiner targets built from them, and a two-step parallel-only training run.

use std::path::PathBuf;

use multigrasp_model::MultiGraspNetConfig;
use multigrasp_sim::io::write_npy;
use multigrasp_sim::labels::MU_LEVELS;
use multigrasp_train::config::{AugmentConfig, DataSource, SeedConfig};
use multigrasp_train::data::RefinerShape;
use multigrasp_train::graspnet::{GraspNetLayout, GraspNetTrainingSet, mu_level, read_collision_labels, read_meta, read_object_labels};
use multigrasp_train::{RunOptions, Task, TrainConfig, train};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::SeedableRng;

/// The fixture's label grid: GSNet's.
const SHAPE: RefinerShape = RefinerShape { num_views: 300, num_angles: 12, num_depths: 4 };

/// Flat index of (point, view, angle, depth).
fn grasp(p: usize, v: usize, a: usize, d: usize) -> usize {
    ((p * SHAPE.num_views + v) * SHAPE.num_angles + a) * SHAPE.num_depths + d
}

fn fixture() -> PathBuf {
    manifest_dir().join("tests/fixtures/graspnet")
}

#[test]
fn reads_meta_depth_label_and_graspness() {
    let root = fixture();
    let meta = read_meta(&root.join("scenes/scene_0000/realsense/meta/0000.mat")).unwrap();
    assert_eq!((meta.fx, meta.fy, meta.cx, meta.cy), (10.0, 12.0, 3.5, 2.5));
    assert_eq!(meta.factor_depth, 1000.0);
    let layout = realsense(root.clone());
    let f = layout.read_frame(0, 0).unwrap();
    // 8×6 pixels, one without depth.
    assert_eq!(f.points.len(), 47);
    // Pixel (u=1, v=0) is the first valid one: z 0.6, x = (1 − 3.5)·0.6/10, y = (0 − 2.5)·0.6/12.
    let p = f.points[0];
    assert!((p[2] - 0.6).abs() < 1e-6);
    assert!((p[0] - (1.0 - 3.5) * 0.6 / 10.0).abs() < 1e-6);
    assert!((p[1] - (0.0 - 2.5) * 0.6 / 12.0).abs() < 1e-6);
    // The object: 6 pixels of index 2 at 0.55 m, graspness 0.75.
    let obj: Vec<usize> = (0..f.points.len()).filter(|&i| f.object[i] == 2).collect();
    assert_eq!(obj.len(), 6);
    let g = f.graspness.as_ref().unwrap();
    assert!(obj.iter().all(|&i| (f.points[i][2] - 0.55).abs() < 1e-6 && g[i] == 0.75));
    assert_eq!(f.object.iter().filter(|&&o| o == -1).count(), 41);

    // Missing files and mismatched graspness are errors naming the file.
    let missing = GraspNetLayout { root: root.clone(), camera: "kinect".into() };
    let e = missing.read_frame(0, 0).unwrap_err().to_string();
    assert!(e.contains("kinect"), "{e}");
}

#[test]
fn reads_object_poses_from_meta() {
    let meta = read_meta(&fixture().join("scenes/scene_0000/realsense/meta/0000.mat")).unwrap();
    assert_eq!(meta.objects.len(), 2);
    assert_eq!((meta.objects[0].object, meta.objects[1].object), (2, 4));
    let want2 = Isometry3::from_parts(Translation3::new(0.01, -0.02, 0.55), UnitQuaternion::identity());
    let want4 = Isometry3::from_parts(
        Translation3::new(0.3, 0.1, 0.7),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f32::consts::FRAC_PI_2),
    );
    for (got, want) in meta.objects.iter().zip([want2, want4]) {
        assert!((got.pose.translation.vector - want.translation.vector).norm() < 1e-6);
        assert!(got.pose.rotation.angle_to(&want.rotation) < 1e-5, "{:?}", got.pose);
    }
}

#[test]
fn friction_rounds_up_to_the_project_levels() {
    let cases = [(-1.0, 0), (0.0, 0), (f32::NAN, 0), (0.1, 1), (0.2, 1), (0.3, 2), (0.5, 3), (1.0, 5), (1.2, 6), (1.3, 0)];
    for (mu, level) in cases {
        assert_eq!(mu_level(mu), level, "μ = {mu}");
        if level > 0 {
            assert!(MU_LEVELS[level as usize - 1] >= mu - 1e-4);
        }
    }
}

#[test]
fn reads_grasp_labels_in_both_forms_and_collision_labels() {
    let root = fixture();
    // Original form: `offsets` carries the width.
    let l = read_object_labels(&root, 2, 0.1).unwrap();
    assert_eq!((l.num_views, l.num_angles, l.num_depths), (300, 12, 4));
    assert_eq!(l.points.len(), 3);
    assert_eq!(l.scores.len(), 3 * 14_400);
    assert_eq!(l.scores[grasp(0, 7, 5, 1)], 2);
    assert!((l.widths[grasp(0, 7, 5, 1)] - 0.04).abs() < 1e-7);
    assert_eq!(l.scores[grasp(0, 7, 6, 1)], 0, "12 cm is wider than the gripper");
    assert_eq!(l.widths[grasp(0, 7, 6, 1)], 0.0);
    assert_eq!(l.scores[grasp(0, 7, 7, 2)], 1);
    assert_eq!(l.scores[grasp(1, 20, 0, 0)], 3);
    assert_eq!(l.scores[grasp(1, 20, 1, 0)], 0, "flagged by the file's own collision array");
    assert_eq!(l.scores[grasp(0, 8, 0, 0)], 3);
    assert_eq!(l.scores.iter().filter(|&&s| s > 0).count(), 4);
    assert!(l.vacuum_points.is_empty());
    // GSNet's simplified form (uncompressed .npz, float64 points), found under its own folder.
    let s = read_object_labels(&root, 4, 0.1).unwrap();
    assert_eq!(s.points.len(), 1);
    assert!((s.points[0][1] - 0.01).abs() < 1e-7);
    assert_eq!(s.scores[grasp(0, 3, 2, 3)], 3);
    assert!((s.widths[grasp(0, 3, 2, 3)] - 0.02).abs() < 1e-7);
    // A missing object names its file.
    let e = read_object_labels(&root, 7, 0.1).unwrap_err().to_string();
    assert!(e.contains("007_labels.npz"), "{e}");

    let c = read_collision_labels(&root, 0).unwrap();
    assert_eq!(c.len(), 2);
    assert_eq!(c[0].0, vec![3, 300, 12, 4]);
    assert_eq!(c[1].0, vec![1, 300, 12, 4]);
    assert!(!c[0].1[grasp(0, 7, 7, 2)]);
    assert_eq!(c[0].1.iter().filter(|&&free| !free).count(), 1);
    assert!(c[1].1.iter().all(|&free| free));
    let e = read_collision_labels(&root, 1).unwrap_err().to_string();
    assert!(e.contains("scene_0001"), "{e}");
}

#[test]
fn refiner_targets_come_from_the_grasp_and_collision_labels() {
    let layout = realsense(fixture());
    let set = GraspNetTrainingSet::new(layout, vec![(0, 0)], SHAPE, 0.1).unwrap();
    let augment = no_augment();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let sample = set.sample(0, 47, &augment, &SeedConfig::default(), &mut rng).unwrap();
    // The two object pixels over a label point, nothing else.
    let seeds = &sample.seeds;
    assert_eq!(seeds.len(), 2);
    let pixel = |u: f32, v: f32| [(u - 3.5) * 0.55 / 10.0, (v - 2.5) * 0.55 / 12.0, 0.55];
    for k in 0..2 {
        let p = sample.points[seeds.indices[k] as usize];
        let (view, bin, score, width) = if (p[0] - pixel(4.0, 2.0)[0]).abs() < 1e-5 {
            // μ 0.3 → level 0.4: score 1.1 − 0.4; the wide and the colliding grasps are out.
            (7, 5 * 4 + 1, 0.7, 0.04)
        } else {
            assert!((p[0] - pixel(3.0, 3.0)[0]).abs() < 1e-5, "{p:?}");
            (20, 0, 0.5, 0.03)
        };
        assert_eq!(seeds.top_view[k], view);
        // View 8's grasp ties view 7 for point 0; the first best view wins.
        let (scores, widths) = seeds.grasp_targets(k, view);
        assert!((scores[bin] - score).abs() < 1e-6, "seed {k}: {:?}", &scores[..8]);
        assert!((widths[bin] - width).abs() < 1e-7);
        assert_eq!(scores.iter().filter(|&&s| s > 0.0).count(), 1, "seed {k}");
    }

    // A model whose grid differs from the labels' is refused, naming the file.
    let layout = realsense(fixture());
    let other = RefinerShape { num_depths: 2, ..SHAPE };
    let set = GraspNetTrainingSet::new(layout, vec![(0, 0)], other, 0.1).unwrap();
    let e = set.sample(0, 47, &augment, &SeedConfig::default(), &mut rng).unwrap_err().to_string();
    assert!(e.contains("002_labels.npz") && e.contains("4 depths"), "{e}");
}

#[test]
fn trains_parallel_only_on_the_layout() {
    let out = tempfile::tempdir().unwrap();
    let mut model = MultiGraspNetConfig::small(0.25);
    model.num_points = 47;
    model.backbone.out_channels = 16;
    let cfg = TrainConfig {
        data: fixture(),
        output: out.path().to_path_buf(),
        source: DataSource::Graspnet { camera: "realsense".into(), scenes: vec![0], views: 1 },
        task: Task::Parallel,
        model,
        augment: no_augment(),
        steps: 2,
        ..TrainConfig::default()
    };
    let report = train(&cfg, &RunOptions::default()).unwrap();
    assert_eq!(report.steps, 2);
    assert!(report.weights.exists());
    // The refiner trains too: seeds from the grasp labels, a view loss.
    assert_eq!(report.last.seeds, 2);
    assert!(report.last.view > 0.0, "{:?}", report.last);
    // Multitask on GraspNet is refused: it has no vacuum labels.
    let bad = TrainConfig { task: Task::Multitask, ..cfg };
    assert!(bad.validate().is_err());
}

#[test]
fn graspness_comes_from_the_labels_without_a_graspness_file() {
    let root = tempfile::tempdir().unwrap();
    copy_tree(&fixture(), root.path(), &|p| p.file_name().is_some_and(|n| n == "graspness"));
    let layout = realsense(root.path().to_path_buf());
    assert!(layout.read_frame(0, 0).unwrap().graspness.is_none());
    let set = GraspNetTrainingSet::new(layout, vec![(0, 0)], SHAPE, 0.1).unwrap();
    let augment = no_augment();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let s = set.sample(0, 47, &augment, &SeedConfig::default(), &mut rng).unwrap();
    // Point 0 has two good collision-free grasps, point 1 one: after min-max over the
    // object's six pixels, those nearest point 0 (u = 4, 5) score 1 and those nearest point 1
    // (u = 3) score 0; the background 0.
    let mut by_u: Vec<(f32, f32)> = Vec::new();
    for (p, (&g, &o)) in s.points.iter().zip(s.parallel_graspness.iter().zip(&s.objectness)) {
        if o == 1 {
            by_u.push((p[0] / 0.55 * 10.0 + 3.5, g));
        } else {
            assert_eq!(g, 0.0);
        }
    }
    assert_eq!(by_u.len(), 6);
    for (u, g) in by_u {
        let want = if u < 3.5 { 0.0 } else { 1.0 };
        assert!((g - want).abs() < 1e-6, "u = {u}: {g}");
    }
    // Seeds need graspness: only pixels near point 0 qualify, and only (4, 2) is near enough.
    assert_eq!(s.seeds.len(), 1);
}

#[test]
fn camera_poses_crop_the_frame_to_the_workspace_box() {
    let root = tempfile::tempdir().unwrap();
    copy_tree(&fixture(), root.path(), &|_| false);
    let scene = root.path().join("scenes/scene_0000/realsense");
    // Table frame: z up, 0.7 m below the camera; the one view's pose is a small shift.
    let align = [1.0f32, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.7, 0.0, 0.0, 0.0, 1.0];
    let pose = [1.0f32, 0.0, 0.0, 0.01, 0.0, 1.0, 0.0, 0.02, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0];
    write_npy(&scene.join("cam0_wrt_table.npy"), &[4, 4], &align).unwrap();
    write_npy(&scene.join("camera_poses.npy"), &[1, 4, 4], &pose).unwrap();
    let layout = realsense(root.path().to_path_buf());
    // The table 5 cm behind the object is outside its box + 2 cm: only the 6 object pixels
    // stay, with their values from the full-frame graspness file.
    let f = layout.read_frame(0, 0).unwrap();
    assert_eq!(f.points.len(), 6);
    assert!(f.object.iter().all(|&o| o == 2));
    assert_eq!(f.graspness.as_deref(), Some(&[0.75f32; 6][..]));
    // A graspness file of the cropped cloud (GSNet's `remove_outlier`) is read as it is.
    let g = root.path().join("graspness/scene_0000/realsense/0000.npy");
    write_npy(&g, &[6], &[0.5f32; 6]).unwrap();
    assert_eq!(layout.read_frame(0, 0).unwrap().graspness.as_deref(), Some(&[0.5f32; 6][..]));
    // Any other length names both counts.
    write_npy(&g, &[5], &[0.5f32; 5]).unwrap();
    let e = layout.read_frame(0, 0).unwrap_err().to_string();
    assert!(e.contains("(47)") && e.contains("(6)"), "{e}");
    // A view the poses do not have is an error.
    assert!(layout.camera_to_table(0, 1).is_err());
}

fn realsense(root: PathBuf) -> GraspNetLayout {
    GraspNetLayout { root, camera: "realsense".into() }
}

fn no_augment() -> AugmentConfig {
    AugmentConfig { flip_probability: 0.0, max_rotation_deg: 0.0 }
}

/// Copies `from` into `to`, leaving out what `skip` names.
fn copy_tree(from: &std::path::Path, to: &std::path::Path, skip: &dyn Fn(&std::path::Path) -> bool) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let p = e.unwrap().path();
        if skip(&p) {
            continue;
        }
        let dest = to.join(p.file_name().unwrap());
        if p.is_dir() {
            copy_tree(&p, &dest, skip);
        } else {
            std::fs::copy(&p, &dest).unwrap();
        }
    }
}

/// The package directory at run time (`cargo test` sets it): a test binary reused from
/// another checkout through a shared target directory must not read that checkout's files.
fn manifest_dir() -> std::path::PathBuf {
    std::env::var_os("CARGO_MANIFEST_DIR").map_or_else(|| env!("CARGO_MANIFEST_DIR").into(), Into::into)
}
