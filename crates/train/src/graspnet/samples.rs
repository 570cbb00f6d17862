//! The labels and training samples of the layout: the object grasp labels and scene collision
//! labels in the project's layout, and [`GraspNetTrainingSet`], which samples, augments and
//! labels the frames with every target of the parallel task.

use std::collections::HashMap;
use std::num::NonZeroUsize;
use std::path::Path;
use std::sync::{Arc, Mutex, OnceLock};

use lru::LruCache;
use multigrasp_geometry::grasp::fibonacci_views;
use multigrasp_geometry::neighbors::KdTree;
use multigrasp_sim::labels::{GRIPPER_BACKGROUND, GRIPPER_PARALLEL, ObjectLabels};
use nalgebra::Vector3;
use rand::Rng;

use super::format::{Array, NpzArchive, expect_shape};
use super::layout::{GraspNetFrame, GraspNetLayout, GraspNetObject};
use crate::config::{AugmentConfig, SeedConfig};
use crate::data::{BitMask, FrameInstance, RefinerShape, TrainSample, augmentation, level_at_most, pick_points, seed_targets};
use crate::error::{Result, TrainError};

/// The project's μ level (`multigrasp_sim::labels::mu_level`, 0 for no grasp) of a GraspNet
/// friction coefficient, where ≤ 0 is GraspNet's "no grasp".
pub fn mu_level(friction: f32) -> u8 {
    if friction <= 0.0 {
        return 0;
    }
    multigrasp_sim::labels::mu_level(friction)
}

/// Reads the grasp labels of GraspNet object `object` (`grasp_label/OOO_labels.npz`, or GSNet's
/// `grasp_label_simplified/`) in the project's layout; grasps that collide with the object
/// or are wider than `max_width_m` are dropped.
pub fn read_object_labels(root: &Path, object: u32, max_width_m: f32) -> Result<ObjectLabels> {
    let name = format!("{object:03}_labels.npz");
    let full = root.join("grasp_label").join(&name);
    let simplified = root.join("grasp_label_simplified").join(&name);
    let path = if !full.exists() && simplified.exists() { simplified } else { full };
    let mut npz = NpzArchive::open(&path)?;
    let (pshape, flat) = npz.read_f32("points")?;
    if pshape.len() != 2 || pshape[1] != 3 {
        return Err(TrainError::format(&path, format!("`points` has shape {pshape:?}, expected [P, 3]")));
    }
    let (sshape, friction) = npz.read_f32("scores")?;
    let [p, v, a, d] = sshape[..] else {
        return Err(TrainError::format(&path, format!("`scores` has shape {sshape:?}, expected [P, views, angles, depths]")));
    };
    expect_shape(&path, "scores", &sshape, &[pshape[0], v, a, d])?;
    let widths: Vec<f32> = if npz.contains("width") {
        let (wshape, w) = npz.read_f32("width")?;
        expect_shape(&path, "width", &wshape, &sshape)?;
        w
    } else {
        // (angle, depth, width) per grasp: keep the widths.
        let (oshape, widths) = npz.read_f32_strided("offsets", 3, 2)?;
        expect_shape(&path, "offsets", &oshape, &[p, v, a, d, 3])?;
        widths
    };
    // The raw labels flag grasps that collide with the object itself; GSNet's simplified
    // ones leave them out.
    let self_collision = if npz.contains("collision") {
        let (cshape, c) = npz.read::<bool>("collision")?;
        expect_shape(&path, "collision", &cshape, &sshape)?;
        c
    } else {
        vec![false; friction.len()]
    };
    let (scores, widths): (Vec<u8>, Vec<f32>) = friction
        .iter()
        .zip(&widths)
        .zip(&self_collision)
        .map(|((&mu, &w), &collides)| match mu_level(mu) {
            level if level > 0 && !collides && w > 0.0 && w <= max_width_m => (level, w),
            _ => (0, 0.0),
        })
        .unzip();
    Ok(ObjectLabels {
        object_id: object,
        num_views: v as usize,
        num_angles: a as usize,
        num_depths: d as usize,
        points: flat.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
        scores,
        widths,
        vacuum_points: Vec::new(),
        vacuum_normals: Vec::new(),
        seal: Vec::new(),
    })
}

/// Reads a scene's collision labels: per object of `cls_indexes` (in that order), a flag per
/// grasp, true where the grasp is free of collision with the scene, with the array's shape.
pub fn read_collision_labels(root: &Path, scene: u32) -> Result<Vec<Array<bool>>> {
    let path = root.join("collision_label").join(format!("scene_{scene:04}")).join("collision_labels.npz");
    let mut npz = NpzArchive::open(&path)?;
    let mut out = Vec::new();
    while npz.contains(&format!("arr_{}", out.len())) {
        let (shape, collides) = npz.read::<bool>(&format!("arr_{}", out.len()))?;
        out.push((shape, collides.into_iter().map(|c| !c).collect()));
    }
    Ok(out)
}

/// Scenes whose collision labels stay decoded (≈ 1.8 kB per label point of each object).
const COLLISION_CACHE_SCENES: usize = 16;

/// A label grasp counts towards point graspness when force-closed at this friction
/// (GSNet's `generate_graspness.py`, and the simulated dataset's `graspness_mu`).
pub const POINT_GRASPNESS_MU: f32 = 0.8;

/// A scene's collision labels, per object of `cls_indexes`, and the point graspness they
/// give (computed on first use: only frames without a graspness file need it).
struct SceneLabels {
    collision_free: Vec<Arc<BitMask>>,
    point_graspness: OnceLock<Vec<Vec<f32>>>,
}

/// Per label point: the fraction of its grasps that are good (μ ≤ [`POINT_GRASPNESS_MU`])
/// and collision-free.
fn point_graspness(labels: &ObjectLabels, collision_free: &BitMask) -> Vec<f32> {
    let per_point = labels.num_views * labels.num_angles * labels.num_depths;
    let good = level_at_most(POINT_GRASPNESS_MU);
    (0..labels.points.len())
        .map(|p| {
            let range = p * per_point..(p + 1) * per_point;
            let n = range
                .filter(|&i| {
                    let s = labels.scores[i];
                    s > 0 && s <= good && collision_free.get(i)
                })
                .count();
            n as f32 / per_point.max(1) as f32
        })
        .collect()
}

/// The frames of a GraspNet-1Billion run with every target of SPEC §4's parallel task: the
/// per-point heads from the graspness files (or from the labels where there are none), the refiner's per-seed targets from the object
/// grasp labels and the scene collision labels (GSNet's `process_grasp_labels`, the same
/// code path as the simulated dataset's). Object labels are kept once read (≈ 72 kB per
/// label point); collision labels for the last [`COLLISION_CACHE_SCENES`] scenes.
pub struct GraspNetTrainingSet {
    layout: GraspNetLayout,
    frames: Vec<(u32, u32)>,
    shape: RefinerShape,
    max_width_m: f32,
    templates: Arc<Vec<Vector3<f32>>>,
    labels: Mutex<HashMap<u32, Arc<ObjectLabels>>>,
    scenes: Mutex<LruCache<u32, Arc<SceneLabels>>>,
}

impl GraspNetTrainingSet {
    /// `frames` are (scene, view) pairs; `shape` and `max_width_m` are the model's parallel
    /// refiner's, which every label file must match.
    pub fn new(layout: GraspNetLayout, frames: Vec<(u32, u32)>, shape: RefinerShape, max_width_m: f32) -> Result<Self> {
        if frames.is_empty() {
            return Err(TrainError::NoData(format!("no GraspNet frames selected under {}", layout.root.display())));
        }
        let cache = NonZeroUsize::new(COLLISION_CACHE_SCENES).unwrap_or(NonZeroUsize::MIN);
        Ok(Self {
            templates: Arc::new(fibonacci_views(shape.num_views)),
            layout,
            frames,
            shape,
            max_width_m,
            labels: Mutex::new(HashMap::new()),
            scenes: Mutex::new(LruCache::new(cache)),
        })
    }

    pub fn frames(&self) -> &[(u32, u32)] {
        &self.frames
    }

    fn labels_of(&self, object: u32) -> Result<Arc<ObjectLabels>> {
        let poisoned = || TrainError::NoData("label cache poisoned".into());
        if let Some(l) = self.labels.lock().map_err(|_| poisoned())?.get(&object) {
            return Ok(l.clone());
        }
        let l = read_object_labels(&self.layout.root, object, self.max_width_m)?;
        let s = self.shape;
        if (l.num_views, l.num_angles, l.num_depths) != (s.num_views, s.num_angles, s.num_depths) {
            return Err(TrainError::format(
                &self.layout.root.join("grasp_label").join(format!("{object:03}_labels.npz")),
                format!(
                    "labels of {} views × {} angles × {} depths; the model has {} × {} × {}",
                    l.num_views, l.num_angles, l.num_depths, s.num_views, s.num_angles, s.num_depths
                ),
            ));
        }
        let l = Arc::new(l);
        self.labels.lock().map_err(|_| poisoned())?.insert(object, l.clone());
        Ok(l)
    }

    fn scene_labels(&self, scene: u32, objects: &[GraspNetObject]) -> Result<Arc<SceneLabels>> {
        let poisoned = || TrainError::NoData("collision cache poisoned".into());
        if let Some(c) = self.scenes.lock().map_err(|_| poisoned())?.get(&scene) {
            return Ok(c.clone());
        }
        let path = self.layout.root.join("collision_label").join(format!("scene_{scene:04}")).join("collision_labels.npz");
        let arrays = read_collision_labels(&self.layout.root, scene)?;
        if arrays.len() != objects.len() {
            return Err(TrainError::format(&path, format!("{} arrays for the meta file's {} objects", arrays.len(), objects.len())));
        }
        let mut collision_free = Vec::with_capacity(arrays.len());
        for (o, (_, free)) in objects.iter().zip(&arrays) {
            let grasps = self.labels_of(o.object)?.scores.len();
            if free.len() != grasps {
                return Err(TrainError::format(
                    &path,
                    format!("object {:03}: {} collision flags for its {grasps} label grasps", o.object, free.len()),
                ));
            }
            collision_free.push(Arc::new(BitMask::from_bools(free)));
        }
        let c = Arc::new(SceneLabels { collision_free, point_graspness: OnceLock::new() });
        self.scenes.lock().map_err(|_| poisoned())?.put(scene, c.clone());
        Ok(c)
    }

    /// The frame's objects with their labels and collision masks.
    fn instances(&self, scene: &SceneLabels, objects: &[GraspNetObject]) -> Result<Vec<FrameInstance>> {
        objects
            .iter()
            .zip(&scene.collision_free)
            .map(|(o, free)| {
                Ok(FrameInstance { object_id: o.object, pose: o.pose, labels: self.labels_of(o.object)?, collision_free: free.clone() })
            })
            .collect()
    }

    /// Point graspness of every point of `frame` from the labels: its object's nearest label
    /// point's, min-max normalised over the object points; 0 on the background.
    fn graspness_from_labels(&self, frame: &GraspNetFrame, scene: &SceneLabels, instances: &[FrameInstance]) -> Result<Vec<f32>> {
        let per_point = match scene.point_graspness.get() {
            Some(g) => g,
            None => {
                let g = instances.iter().map(|inst| point_graspness(&inst.labels, &inst.collision_free)).collect();
                scene.point_graspness.get_or_init(|| g)
            }
        };
        let mut out = vec![0.0f32; frame.points.len()];
        for (k, inst) in instances.iter().enumerate() {
            let pts = &inst.labels.points;
            if pts.is_empty() {
                continue;
            }
            let tree = KdTree::new(pts)?;
            for (i, p) in frame.points.iter().enumerate() {
                if frame.object[i] != inst.object_id as i32 {
                    continue;
                }
                let q = inst.pose.inverse_transform_point(&nalgebra::Point3::from(*p));
                if let Some(n) = tree.knn(&[q.x, q.y, q.z], 1)?.first() {
                    out[i] = per_point[k][n.index as usize];
                }
            }
        }
        let on_object: Vec<bool> = frame.object.iter().map(|&o| o >= 0).collect();
        let (lo, hi) = out.iter().zip(&on_object).filter(|(_, m)| **m).fold((f32::MAX, f32::MIN), |(l, h), (&v, _)| (l.min(v), h.max(v)));
        if lo <= hi {
            let span = (hi - lo).max(1e-8);
            for (v, &m) in out.iter_mut().zip(&on_object) {
                *v = if m { (*v - lo) / span } else { 0.0 };
            }
        }
        Ok(out)
    }

    /// Samples `num_points` points of frame `index`, augments them and builds every target
    /// of the parallel task.
    pub fn sample(
        &self,
        index: usize,
        num_points: usize,
        augment: &AugmentConfig,
        seeds: &SeedConfig,
        rng: &mut impl Rng,
    ) -> Result<TrainSample> {
        let &(scene, view) = self.frames.get(index).ok_or_else(|| TrainError::NoData(format!("frame {index} out of range")))?;
        let frame = self.layout.read_frame(scene, view)?;
        let n = frame.points.len();
        if n == 0 {
            return Err(TrainError::NoData(format!("scene {scene} view {view} has no valid depth")));
        }
        let scene_labels = self.scene_labels(scene, &frame.objects)?;
        let instances = self.instances(&scene_labels, &frame.objects)?;
        let graspness = match &frame.graspness {
            Some(g) => g.clone(),
            None => self.graspness_from_labels(&frame, &scene_labels, &instances)?,
        };
        let picked = pick_points(n, num_points, rng);
        let aug = augmentation(augment, rng);
        let mut s = TrainSample::default();
        for &i in &picked {
            let p = aug * Vector3::from(frame.points[i]);
            let object = frame.object[i] >= 0;
            s.points.push([p.x, p.y, p.z]);
            s.objectness.push(u8::from(object));
            s.parallel_graspness.push(graspness[i]);
            s.vacuum_graspness.push(0.0);
            s.gripper.push(if object { GRIPPER_PARALLEL } else { GRIPPER_BACKGROUND });
        }
        let object_of: Vec<i32> = picked.iter().map(|&i| frame.object[i]).collect();
        s.seeds = seed_targets(&s, &object_of, &instances, &aug, &self.templates, self.shape, seeds)?;
        Ok(s)
    }
}
