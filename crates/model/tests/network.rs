//! Whole-network tests: parameter counts, the burn module against the fast path, batching,
//! checkpoints and the numpy reference import.

use burn::tensor::Device;
use multigrasp_geometry::Point;
use multigrasp_model::checkpoint::{self, StorageDtype};
use multigrasp_model::engine::parameter_count_by_module;
use multigrasp_model::fast::FastNet;
use multigrasp_model::geometry::PreparedBatch;
use multigrasp_model::mat::Mat;
use multigrasp_model::pipeline::NetStages;
use multigrasp_model::state::{ParamTensor, StateDict};
use multigrasp_model::{ComputePath, InferenceEngine, ModelError, ModelInput, MultiGraspNet, MultiGraspNetConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A table plane 0.6 m below the camera with two boxes on it, `n` points.
fn scene(n: usize, seed: u64) -> Vec<Point> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|i| {
            let (x, y): (f32, f32) = (rng.random_range(-0.15..0.15), rng.random_range(-0.15..0.15));
            match i % 3 {
                0 => [x, y, 0.6],
                1 => [0.03 + x * 0.2, -0.02 + y * 0.2, 0.55],
                _ => [-0.08 + x * 0.15, 0.05 + y * 0.1, 0.57],
            }
        })
        .collect()
}

fn small_config() -> MultiGraspNetConfig {
    let mut c = MultiGraspNetConfig::small(0.25);
    c.backbone.out_channels = 64;
    c.sampling.num_seeds = 48;
    c
}

#[test]
fn full_configuration_has_gsnet_parameter_count() {
    let cfg = MultiGraspNetConfig::default();
    let state = MultiGraspNet::random(&cfg, 1, &Device::flex()).unwrap().state_dict().unwrap();
    let total = state.num_parameters();
    // GSNet ≈ 15.35 M; this model adds one vacuum-graspness row and the 3-class selector.
    assert!((15_300_000..15_400_000).contains(&total), "{total}");
    let by = parameter_count_by_module(&state);
    let get = |k: &str| by.iter().find(|(n, _)| n == k).map(|(_, c)| *c).unwrap();
    assert_eq!(get("backbone.conv0p1s1"), 125 * 3 * 32);
    assert_eq!(get("backbone.final"), 192 * 512 + 512);
    assert_eq!(get("rotation"), 512 * 512 + 512 + 300 * 512 + 300);
    assert_eq!(get("crop"), 515 * 256 + 256 * 256 + 4 * 256);
    assert_eq!(get("swad"), 256 * 256 + 256 + 96 * 256 + 96);
    assert_eq!(by.iter().map(|(_, c)| c).sum::<usize>(), total);
    // GSNet names and MinkowskiEngine layouts.
    assert_eq!(state.get("backbone.conv0p1s1.kernel").unwrap().shape, vec![125, 3, 32]);
    assert_eq!(state.get("backbone.block2.0.downsample.0.kernel").unwrap().shape, vec![32, 64]);
    assert_eq!(state.get("backbone.convtr4p16s2.kernel").unwrap().shape, vec![8, 256, 192]);
    assert_eq!(state.get("backbone.final.bias").unwrap().shape, vec![1, 512]);
    assert_eq!(state.get("crop.mlps.layer0.conv.weight").unwrap().shape, vec![256, 515, 1, 1]);
    assert!(state.get("backbone.bn0.bn.running_var").is_some());
}

/// Randomises BN statistics so folding is exercised (fresh BN is the identity).
fn perturbed_state(cfg: &MultiGraspNetConfig, seed: u64) -> StateDict {
    let base = MultiGraspNet::random(cfg, seed, &Device::flex()).unwrap().state_dict().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed + 1);
    let mut out = StateDict::new();
    for (name, t) in base.iter() {
        let data = if name.ends_with(".bn.running_mean") || name.ends_with(".bn.bias") {
            t.data.iter().map(|_| rng.random_range(-0.2f32..0.2)).collect()
        } else if name.ends_with(".bn.running_var") || name.ends_with(".bn.weight") {
            t.data.iter().map(|_| rng.random_range(0.5f32..1.5)).collect()
        } else {
            t.data.clone()
        };
        out.insert(name.clone(), ParamTensor::new(t.shape.clone(), data).unwrap());
    }
    out
}

fn rel_close(a: &Mat, b: &Mat, tol: f32) -> f32 {
    let scale = b.data.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1.0);
    let d = a.max_abs_diff(b) / scale;
    assert!(d <= tol, "relative difference {d}");
    d
}

#[test]
fn burn_module_and_fast_path_agree_stage_by_stage() {
    let cfg = small_config();
    let state = perturbed_state(&cfg, 3);
    let device = Device::flex();
    let model = MultiGraspNet::from_state(&cfg, &state, &device).unwrap();
    let fast = FastNet::from_state(&cfg, &state).unwrap();
    let burn = multigrasp_model::model::BurnStages { model: &model, device };
    let pts: Vec<[f32; 3]> = scene(3000, 5);
    let batch = PreparedBatch::new(&[&pts], cfg.voxel_size_m).unwrap();
    let fb = fast.backbone(&batch).unwrap();
    let bb = burn.backbone(&batch).unwrap();
    rel_close(&fb, &bb, 1e-4);
    // The benchmarks' per-stage timing runs the same network and names the FLOP stages.
    let (profiled, stages) = fast.backbone_forward_profiled(&batch.geometry);
    assert_eq!(profiled.data, fb.data);
    assert_eq!(
        stages.iter().map(|(n, _)| n.clone()).collect::<Vec<_>>(),
        fast.backbone_macs(&batch.geometry).into_iter().map(|(n, _)| n).collect::<Vec<_>>()
    );
    let (fg, fs) = fast.point_heads(&fb).unwrap();
    let (bg, bs) = burn.point_heads(&fb).unwrap();
    rel_close(&fg, &bg, 1e-4);
    rel_close(&fs, &bs, 1e-4);
    let seeds = fb.gather_rows(&(0..40).collect::<Vec<u32>>());
    let (fv, fr) = fast.approach(&seeds).unwrap();
    let (bv, br) = burn.approach(&seeds).unwrap();
    rel_close(&fv, &bv, 1e-4);
    rel_close(&fr, &br, 1e-4);
    let ns = cfg.parallel.cylinder.num_samples;
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let groups = multigrasp_model::pipeline::Groups {
        seed_features: seeds.clone(),
        members: (0..40 * ns).map(|_| rng.random_range(0..40u32)).collect(),
        local_xyz: (0..40 * ns).map(|_| [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), 0.3]).collect(),
    };
    rel_close(&fast.crop_swad(&groups).unwrap(), &burn.crop_swad(&groups).unwrap(), 1e-4);
}

#[test]
fn engine_outputs_are_consistent_and_batching_matches_single_frames() {
    let cfg = small_config();
    let state = perturbed_state(&cfg, 4);
    let origin = multigrasp_model::WeightsOrigin::RandomInit { seed: 4 };
    let engine = InferenceEngine::new(cfg.clone(), state.clone(), origin.clone(), ComputePath::Fast).unwrap();
    let a = scene(2500, 1);
    let b = scene(1800, 2);
    let both = engine.infer_batch(&[ModelInput { points: &a }, ModelInput { points: &b }]).unwrap();
    let one_a = engine.infer_batch(&[ModelInput { points: &a }]).unwrap();
    let one_b = engine.infer_batch(&[ModelInput { points: &b }]).unwrap();
    assert_eq!(both.len(), 2);
    // Random weights still pass the 0.1 threshold somewhere, so both refiners run.
    assert!(!both[0].parallel.is_empty() && !both[0].vacuum.is_empty(), "{} {}", both[0].parallel.len(), both[0].vacuum.len());
    assert!(both[0].parallel.len() <= cfg.sampling.num_seeds);
    for (batched, single, n) in [(&both[0], &one_a[0], a.len()), (&both[1], &one_b[0], b.len())] {
        assert_eq!(batched.objectness.len(), n);
        assert_eq!(batched.selector.len(), n);
        for (x, y) in batched.objectness.iter().zip(&single.objectness) {
            assert!((x - y).abs() < 1e-4);
        }
        assert_eq!(batched.parallel_seeds, single.parallel_seeds);
        assert_eq!(batched.vacuum_seeds, single.vacuum_seeds);
        assert_eq!(batched.parallel.len(), batched.parallel_seeds.len());
        for (g, s) in batched.parallel.iter().zip(&single.parallel) {
            assert!((g.score - s.score).abs() < 1e-3 && (g.width - s.width).abs() < 1e-4);
        }
        for p in &batched.parallel {
            assert!((0.0..=cfg.parallel.max_width_m).contains(&p.width));
            assert!((p.approach.norm() - 1.0).abs() < 1e-4);
        }
        for v in &batched.vacuum {
            assert!((v.normal.norm() - 1.0).abs() < 1e-4);
            // Oriented towards the camera at the origin.
            assert!(v.normal.dot(&v.contact.coords) < 0.0);
        }
        for s in &batched.selector {
            assert!((s.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        }
    }
    // The joint schedule (one forward over the batched sparse tensor) gives the same result.
    let joint = InferenceEngine::new(cfg.clone(), state.clone(), origin.clone(), ComputePath::Fast)
        .unwrap()
        .with_schedule(multigrasp_model::BatchSchedule::Joint);
    let jb = joint.infer_batch(&[ModelInput { points: &a }, ModelInput { points: &b }]).unwrap();
    for (j, f) in jb.iter().zip(&both) {
        assert_eq!(j.parallel_seeds, f.parallel_seeds);
        assert_eq!(j.vacuum_seeds, f.vacuum_seeds);
        for (x, y) in j.vacuum_graspness.iter().zip(&f.vacuum_graspness) {
            assert!((x - y).abs() < 1e-4);
        }
    }
    // The burn path through the whole pipeline gives the same seeds on the same frame.
    let burn = InferenceEngine::new(cfg, state, origin, ComputePath::Burn(Device::flex())).unwrap();
    let out = burn.infer_batch(&[ModelInput { points: &a }]).unwrap();
    for (x, y) in out[0].parallel_graspness.iter().zip(&one_a[0].parallel_graspness) {
        assert!((x - y).abs() < 1e-4);
    }
    assert!(matches!(engine.infer_batch(&[ModelInput { points: &[] }]), Err(ModelError::InvalidInput { frame: 0, .. })));
    let nan = [[f32::NAN, 0.0, 0.5]];
    assert!(engine.infer_batch(&[ModelInput { points: &a }, ModelInput { points: &nan }]).is_err());
    fn send_sync<T: Send + Sync>() {}
    send_sync::<InferenceEngine>();
}

#[test]
fn checkpoints_round_trip_and_detect_tampering() {
    let cfg = small_config();
    let state = perturbed_state(&cfg, 6);
    let dir = std::env::temp_dir().join(format!("mg-model-ckpt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p32 = dir.join("w32.safetensors");
    let m = checkpoint::save(&p32, &state, &cfg, StorageDtype::F32, false, "test").unwrap();
    let (back, manifest) = checkpoint::load(&p32).unwrap();
    assert_eq!(back, state);
    assert_eq!(manifest, m);
    assert_eq!(m.weights_sha256, state.sha256());
    let engine = InferenceEngine::from_checkpoint(&p32, ComputePath::Fast).unwrap();
    assert_eq!(engine.weights_sha256(), state.sha256());
    assert!(!engine.provenance().trained());

    let p16 = dir.join("w16.safetensors");
    checkpoint::save(&p16, &state, &cfg, StorageDtype::F16, true, "test").unwrap();
    let (half, _) = checkpoint::load(&p16).unwrap();
    for (name, t) in state.iter() {
        let h = half.get(name).unwrap();
        for (a, b) in t.data.iter().zip(&h.data) {
            assert!((a - b).abs() <= 1e-3 * (1.0 + a.abs()), "{name}");
        }
    }
    assert!(std::fs::metadata(&p16).unwrap().len() < std::fs::metadata(&p32).unwrap().len() * 6 / 10);

    let mut bytes = std::fs::read(&p32).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 0x40;
    std::fs::write(&p32, &bytes).unwrap();
    assert!(matches!(checkpoint::load(&p32), Err(ModelError::ChecksumMismatch { .. })));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn gsnet_import_fills_vacuum_row_and_selector() {
    let cfg = small_config();
    let mut gsnet = perturbed_state(&cfg, 7);
    let c = cfg.backbone.out_channels;
    let w = gsnet.remove("graspable.conv_graspable.weight").unwrap();
    let b = gsnet.remove("graspable.conv_graspable.bias").unwrap();
    gsnet.insert("graspable.conv_graspable.weight", ParamTensor::new(vec![3, c, 1], w.data[..3 * c].to_vec()).unwrap());
    gsnet.insert("graspable.conv_graspable.bias", ParamTensor::new(vec![3], b.data[..3].to_vec()).unwrap());
    gsnet.remove("selector.conv_selector.weight");
    gsnet.remove("selector.conv_selector.bias");
    gsnet.insert("backbone.bn0.bn.num_batches_tracked_like", ParamTensor::new(vec![1], vec![0.0]).unwrap());
    let (state, report) = checkpoint::import_gsnet(&cfg, &gsnet, 0).unwrap();
    assert_eq!(report.initialised.len(), 3);
    assert_eq!(report.ignored, vec!["backbone.bn0.bn.num_batches_tracked_like".to_string()]);
    assert_eq!(&state.get("graspable.conv_graspable.weight").unwrap().data[..3 * c], &w.data[..3 * c]);
    assert_eq!(state.get("backbone.conv0p1s1.kernel"), gsnet.get("backbone.conv0p1s1.kernel"));
    InferenceEngine::new(cfg, state, multigrasp_model::WeightsOrigin::RandomInit { seed: 0 }, ComputePath::Fast).unwrap();
}

/// The numpy reference (scripts/numpy_reference.py) of a tiny backbone + heads, imported
/// from an f16 safetensors file with GSNet names and MinkowskiEngine layout.
#[test]
fn numpy_reference_network_matches() {
    let dir = manifest_dir().join("tests/fixtures");
    let (weights, _) = checkpoint::from_safetensors(&std::fs::read(dir.join("tiny_weights.safetensors")).unwrap()).unwrap();
    let (expected, _) = checkpoint::from_safetensors(&std::fs::read(dir.join("tiny_expected.safetensors")).unwrap()).unwrap();
    let mut cfg = MultiGraspNetConfig::small(0.125);
    cfg.backbone.out_channels = 16;
    // The reference covers the backbone and point heads; the refiner comes from a seed.
    let mut state = MultiGraspNet::random(&cfg, 0, &Device::flex()).unwrap().state_dict().unwrap();
    let mut imported = 0;
    for (name, t) in weights.iter() {
        assert!(state.get(name).is_some(), "unknown name {name}");
        state.insert(name.clone(), t.clone());
        imported += 1;
    }
    assert_eq!(
        imported,
        state.names().filter(|n| n.starts_with("backbone") || n.starts_with("graspable") || n.starts_with("selector")).count()
    );
    let pts_t = expected.get("points").unwrap();
    let pts: Vec<[f32; 3]> = pts_t.data.chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
    let batch = PreparedBatch::new(&[&pts], cfg.voxel_size_m).unwrap();
    assert_eq!(batch.geometry.level_sizes, reference_level_sizes(&dir));
    let p2v = batch.voxels.point_to_voxel();
    let fast = FastNet::from_state(&cfg, &state).unwrap();
    let model = MultiGraspNet::from_state(&cfg, &state, &Device::flex()).unwrap();
    let burn = multigrasp_model::model::BurnStages { model: &model, device: Device::flex() };
    for (label, net) in [("fast", &fast as &dyn NetStagesDyn), ("burn", &burn as &dyn NetStagesDyn)] {
        let f = net.backbone_dyn(&batch);
        let per_point = f.gather_rows(p2v);
        let e = expected.get("features").unwrap();
        let exp = Mat::from_vec(pts.len(), 16, e.data.clone());
        let d = rel_close(&per_point, &exp, 1e-4);
        let (g, s) = net.heads_dyn(&per_point);
        rel_close(&g, &Mat::from_vec(pts.len(), 4, expected.get("graspable").unwrap().data.clone()), 1e-4);
        rel_close(&s, &Mat::from_vec(pts.len(), 3, expected.get("selector").unwrap().data.clone()), 1e-4);
        eprintln!("{label}: max relative difference to numpy {d:e}");
    }
}

/// Voxels per U-Net level in the numpy reference. They are stored as I64, which
/// `checkpoint::from_safetensors` (floats only) skips, so they are read here directly.
fn reference_level_sizes(fixtures: &std::path::Path) -> Vec<usize> {
    let bytes = std::fs::read(fixtures.join("tiny_expected.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let t = st.tensor("level_sizes").expect("the reference records level_sizes");
    assert_eq!(t.dtype(), safetensors::tensor::Dtype::I64);
    let levels: Vec<usize> = t.data().chunks_exact(8).map(|c| i64::from_le_bytes(c.try_into().unwrap()) as usize).collect();
    assert!(!levels.is_empty());
    levels
}

/// Object-safe shim over the two `NetStages` implementations for the loop above.
trait NetStagesDyn {
    fn backbone_dyn(&self, b: &PreparedBatch) -> Mat;
    fn heads_dyn(&self, f: &Mat) -> (Mat, Mat);
}
impl<T: NetStages> NetStagesDyn for T {
    fn backbone_dyn(&self, b: &PreparedBatch) -> Mat {
        self.backbone(b).unwrap()
    }
    fn heads_dyn(&self, f: &Mat) -> (Mat, Mat) {
        self.point_heads(f).unwrap()
    }
}

#[test]
fn degenerate_frames_do_not_fail() {
    let cfg = small_config();
    let engine = InferenceEngine::random(cfg, 2, ComputePath::Fast).unwrap();
    let one = [[0.0, 0.0, 0.5]];
    let same: Vec<Point> = (0..50).map(|_| [0.01, 0.02, 0.6]).collect();
    let line: Vec<Point> = (0..40).map(|i| [i as f32 * 0.004, 0.0, 0.6]).collect();
    let far = [[40.0, -30.0, 90.0], [-40.0, 30.0, 0.1]];
    let outs = engine
        .infer_batch(&[
            ModelInput { points: &one },
            ModelInput { points: &same },
            ModelInput { points: &line },
            ModelInput { points: &far },
        ])
        .unwrap();
    for (o, n) in outs.iter().zip([1, 50, 40, 2]) {
        assert_eq!(o.objectness.len(), n);
        assert!(o.parallel.len() <= n && o.vacuum.len() <= n);
        assert!(o.objectness.iter().all(|v| v.is_finite()));
    }
    // Coordinates beyond the voxel grid's range are rejected, not wrapped.
    let huge = [[1.0e6, 0.0, 0.0]];
    assert!(matches!(engine.infer_batch(&[ModelInput { points: &huge }]), Err(ModelError::Geometry(_))));
}

/// The package directory at run time (`cargo test` sets it): a test binary reused from
/// another checkout through a shared target directory must not read that checkout's files.
fn manifest_dir() -> std::path::PathBuf {
    std::env::var_os("CARGO_MANIFEST_DIR").map_or_else(|| env!("CARGO_MANIFEST_DIR").into(), Into::into)
}
