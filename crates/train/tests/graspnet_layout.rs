//! The GraspNet-1Billion reader on a one-frame fixture in that layout (written by
//! tests/fixtures/make_graspnet_fixture.py with scipy.io.savemat, as GraspNet's meta files are),
//! and a two-step parallel-only training run on it.

use std::path::PathBuf;

use multigrasp_model::MultiGraspNetConfig;
use multigrasp_train::config::{AugmentConfig, DataSource};
use multigrasp_train::graspnet::{GraspNetLayout, read_meta};
use multigrasp_train::{RunOptions, Task, TrainConfig, train};

fn fixture() -> PathBuf {
    manifest_dir().join("tests/fixtures/graspnet")
}

#[test]
fn reads_meta_depth_label_and_graspness() {
    let root = fixture();
    let meta = read_meta(&root.join("scenes/scene_0000/realsense/meta/0000.mat")).unwrap();
    assert_eq!((meta.fx, meta.fy, meta.cx, meta.cy), (10.0, 12.0, 3.5, 2.5));
    assert_eq!(meta.factor_depth, 1000.0);
    let layout = GraspNetLayout {
        root: root.clone(),
        camera: "realsense".into(),
    };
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
    assert!(obj.iter().all(|&i| (f.points[i][2] - 0.55).abs() < 1e-6 && f.graspness[i] == 0.75));
    assert_eq!(f.object.iter().filter(|&&o| o == -1).count(), 41);

    // Missing files and mismatched graspness are errors naming the file.
    let missing = GraspNetLayout {
        root: root.clone(),
        camera: "kinect".into(),
    };
    let e = missing.read_frame(0, 0).unwrap_err().to_string();
    assert!(e.contains("kinect"), "{e}");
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
        source: DataSource::Graspnet {
            camera: "realsense".into(),
            scenes: vec![0],
            views: 1,
        },
        task: Task::Parallel,
        model,
        augment: AugmentConfig {
            flip_probability: 0.0,
            max_rotation_deg: 0.0,
        },
        steps: 2,
        ..TrainConfig::default()
    };
    let report = train(&cfg, &RunOptions::default()).unwrap();
    assert_eq!(report.steps, 2);
    assert!(report.weights.exists());
    // Multitask on GraspNet is refused: it has no vacuum labels.
    let bad = TrainConfig {
        task: Task::Multitask,
        ..cfg
    };
    assert!(bad.validate().is_err());
}

/// The package directory at run time (`cargo test` sets it): a test binary reused from
/// another checkout through a shared target directory must not read that checkout's files.
fn manifest_dir() -> std::path::PathBuf {
    std::env::var_os("CARGO_MANIFEST_DIR").map_or_else(|| env!("CARGO_MANIFEST_DIR").into(), Into::into)
}
