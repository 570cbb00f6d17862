//! Training examples from the simulated dataset: a labelled frame sampled to the model's
//! point count, augmented, with the parallel refiner's per-seed targets (GSNet's
//! `process_grasp_labels` + `match_grasp_view_and_label`).
//!
//! Labels live in the object frame (`models/<name>/`: label points × views × angles ×
//! depths with μ levels and widths) and per scene (collision masks). A seed takes the
//! grasps of its nearest label point when that point is within `max_label_distance_m`; a camera-frame template view maps to the nearest
//! object-frame template view; and the in-plane angle bins are re-expressed in the camera
//! view's own reference frame, so the targets mean the same grasps the decoder will build.

use std::collections::HashMap;
use std::num::NonZeroUsize;
use std::sync::{Arc, Mutex};

use lru::LruCache;

use multigrasp_geometry::Point;
use multigrasp_geometry::fps::farthest_point_sampling;
use multigrasp_geometry::grasp::fibonacci_views;
use multigrasp_geometry::grasp::viewpoint_to_matrix;
use multigrasp_geometry::neighbors::KdTree;
use multigrasp_sim::camera::CameraKind;
use multigrasp_sim::dataset::{Dataset, FrameMeta};
use multigrasp_sim::labels::{GRIPPER_BACKGROUND, MU_LEVELS, ObjectLabels, visible_seal_gripper};
use multigrasp_sim::scene::SceneSplit;
use nalgebra::{Isometry3, Matrix3, Matrix4, Point3, Rotation3, UnitQuaternion, Vector3};
use rand::Rng;
use rand::seq::index::sample as sample_index;

use crate::config::{AugmentConfig, SeedConfig, SelectorTarget};
use crate::error::{Result, TrainError};

/// GSNet's score label for a force-closed grasp: `1.1 − μ` (higher for less friction needed).
pub const SCORE_OFFSET: f32 = 1.1;
/// Largest friction coefficient that still counts as a grasp for the score label
/// (graspnetAPI's range); the labels' μ = 1.2 level scores 0.
pub const MAX_SCORE_MU: f32 = 1.0;
/// Friction coefficient at or below which a grasp counts towards view graspness (SPEC §4).
pub const VIEW_GRASPNESS_MU: f32 = 0.8;

/// One frame of a dataset.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct FrameKey {
    pub scene_id: u32,
    pub camera: CameraKind,
    pub view: usize,
}

/// Shapes of the refiner targets.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RefinerShape {
    pub num_views: usize,
    pub num_angles: usize,
    pub num_depths: usize,
}

impl RefinerShape {
    pub fn bins(&self) -> usize {
        self.num_angles * self.num_depths
    }
}

/// Per-seed targets of the parallel refiner, row-major per seed. The view targets are
/// stored; the score and width targets are built for whichever view a seed is grouped along
/// ([`SeedTargets::grasp_targets`]), because the trainer samples that view from the
/// network's own view scores (GSNet), not only the label's best one.
#[derive(Clone, Debug, Default)]
pub struct SeedTargets {
    /// Indices into the sample's points.
    pub indices: Vec<u32>,
    /// Camera-frame template view with the most good grasps (the label's best view).
    pub top_view: Vec<usize>,
    /// `[S, views]` view graspness, normalised per seed to [0, 1].
    pub view_graspness: Vec<f32>,
    sources: Vec<SeedLabel>,
    templates: Arc<Vec<Vector3<f32>>>,
    shape: RefinerShape,
}

/// Where a seed's grasp labels come from: the nearest label point of its object.
#[derive(Clone, Debug)]
struct SeedLabel {
    labels: Arc<ObjectLabels>,
    collision_free: Arc<BitMask>,
    point: usize,
    /// Object frame → (augmented) camera frame.
    to_camera: Matrix3<f32>,
    /// Camera-frame template → nearest object-frame template.
    view_map: Arc<Vec<usize>>,
}

impl SeedTargets {
    pub fn len(&self) -> usize {
        self.indices.len()
    }
    pub fn is_empty(&self) -> bool {
        self.indices.is_empty()
    }

    pub fn shape(&self) -> RefinerShape {
        self.shape
    }

    /// Score (`1.1 − μ`, 0 for no grasp) and width (m, 0 where the score is) targets of
    /// seed `seed` grouped along camera-frame template `view`, bins `a·D + d`: the label
    /// point's grasps of the matching object-frame view, their angle bins re-expressed about
    /// the camera view's own frame.
    pub fn grasp_targets(&self, seed: usize, view: usize) -> (Vec<f32>, Vec<f32>) {
        let src = &self.sources[seed];
        let (nv, na, nd) = (self.shape.num_views, self.shape.num_angles, self.shape.num_depths);
        let bins = self.shape.bins();
        let templates = &self.templates;
        let score_level = level_at_most(MAX_SCORE_MU);
        let angle_step = std::f32::consts::PI / na as f32;
        let cam_frame = viewpoint_to_matrix(&(-templates[view]), 0.0).into_inner();
        let (y0, z0) = (cam_frame.column(1).into_owned(), cam_frame.column(2).into_owned());
        let v = src.view_map[view];
        let b = (src.point * nv + v) * bins;
        let mut scores = vec![0.0f32; bins];
        let mut widths = vec![0.0f32; bins];
        for a in 0..na {
            let g = viewpoint_to_matrix(&(-templates[v]), a as f32 * angle_step).into_inner();
            let closing = src.to_camera * g.column(1);
            let phi = closing.dot(&z0).atan2(closing.dot(&y0));
            let cam_bin = ((phi / angle_step).round() as i64).rem_euclid(na as i64) as usize;
            for d in 0..nd {
                let idx = b + a * nd + d;
                let level = src.labels.scores[idx];
                if level == 0 || level > score_level || !src.collision_free.get(idx) {
                    continue;
                }
                let score = SCORE_OFFSET - MU_LEVELS[level as usize - 1];
                let t = cam_bin * nd + d;
                if score > scores[t] {
                    scores[t] = score;
                    widths[t] = src.labels.widths[idx];
                }
            }
        }
        (scores, widths)
    }
}

/// One training example: what the network sees and every target of SPEC §4.
#[derive(Clone, Debug, Default)]
pub struct TrainSample {
    /// Camera-frame points (augmented), metres.
    pub points: Vec<Point>,
    /// 1 on object points, 0 on the table and background.
    pub objectness: Vec<u8>,
    pub parallel_graspness: Vec<f32>,
    pub vacuum_graspness: Vec<f32>,
    /// Selector class: 0 background, 1 parallel, 2 vacuum.
    pub gripper: Vec<u8>,
    pub seeds: SeedTargets,
}

/// An object instance of a frame with its labels.
pub(crate) struct FrameInstance {
    pub(crate) object_id: u32,
    /// Object → camera.
    pub(crate) pose: Isometry3<f32>,
    pub(crate) labels: Arc<ObjectLabels>,
    /// Per (label point, view, angle, depth): free of collision with the scene.
    pub(crate) collision_free: Arc<BitMask>,
}

/// Per-grasp flags packed 64 to a word: a scene's collision masks with 7 mm label points
/// are ≈ 57 M grasps, 57 MB as `Vec<bool>` per cached frame.
#[derive(Clone, Debug, Default)]
pub(crate) struct BitMask {
    words: Vec<u64>,
    len: usize,
}

impl BitMask {
    pub(crate) fn from_bools(bits: &[bool]) -> Self {
        // Whole words at a time, without branches: this runs over tens of millions of flags
        // per scene.
        let words = bits.chunks(64).map(|chunk| chunk.iter().enumerate().fold(0u64, |w, (j, &b)| w | (u64::from(b) << j))).collect();
        BitMask { words, len: bits.len() }
    }

    /// Bit `i`; false beyond the end.
    pub(crate) fn get(&self, i: usize) -> bool {
        i < self.len && self.words[i / 64] >> (i % 64) & 1 == 1
    }
}

/// A labelled frame kept in memory between epochs.
struct LoadedFrame {
    points: Vec<Point>,
    object_id: Vec<i32>,
    parallel_graspness: Vec<f32>,
    vacuum_graspness: Vec<f32>,
    gripper: Vec<u8>,
    instances: Vec<FrameInstance>,
}

pub(crate) fn mat_to_iso(m: &[[f32; 4]; 4]) -> Isometry3<f32> {
    let mat = Matrix4::from_fn(|i, j| m[i][j]);
    let r = Rotation3::from_matrix(&mat.fixed_view::<3, 3>(0, 0).into_owned());
    Isometry3::from_parts(nalgebra::Translation3::new(m[0][3], m[1][3], m[2][3]), UnitQuaternion::from_rotation_matrix(&r))
}

/// μ level (1-based into `MU_LEVELS`) at or below a friction coefficient.
pub(crate) fn level_at_most(mu: f32) -> u8 {
    MU_LEVELS.iter().take_while(|&&m| m <= mu + 1e-6).count() as u8
}

/// The training split of a simulated dataset; decoded frames are kept in a bounded LRU
/// cache (a whole split does not fit in memory: ≈ 20 MB per frame with its grasp labels).
pub struct SimTrainingSet {
    dataset: Dataset,
    frames: Vec<FrameKey>,
    shape: RefinerShape,
    templates: Arc<Vec<Vector3<f32>>>,
    loaded: Mutex<LruCache<FrameKey, Arc<LoadedFrame>>>,
    object_labels: Mutex<HashMap<u32, Arc<ObjectLabels>>>,
    /// Collision masks by scene and object: a scene's views share them (they are most of a
    /// frame's decoding and memory).
    scene_masks: Mutex<LruCache<u32, HashMap<u32, Arc<BitMask>>>>,
    selector_target: SelectorTarget,
}

/// Scenes whose collision masks stay decoded by default (≈ 7 MB each with 7 mm label points):
/// the 240-scene training split of the default model, ≈ 1.7 GB.
pub const DEFAULT_SCENE_CACHE: NonZeroUsize = NonZeroUsize::new(256).unwrap();

impl SimTrainingSet {
    /// Opens `root` and lists the frames of the scenes of `split` (the first `max_scenes`),
    /// keeping up to `cache_frames` decoded frames in memory.
    pub fn open(root: &std::path::Path, split: SceneSplit, max_scenes: Option<usize>, cache_frames: NonZeroUsize) -> Result<Self> {
        let dataset = Dataset::open(root)?;
        let mut scenes = dataset.scene_ids(split)?;
        if let Some(m) = max_scenes {
            scenes.truncate(m);
        }
        let mut frames = Vec::new();
        for &scene_id in &scenes {
            let rec = dataset.read_scene_record(scene_id)?;
            for &camera in &rec.cameras {
                for view in 0..rec.views {
                    frames.push(FrameKey { scene_id, camera, view });
                }
            }
        }
        if frames.is_empty() {
            return Err(TrainError::NoData(format!(
                "{} has no finished {split:?} scenes (run `multigrasp dataset generate`)",
                root.display()
            )));
        }
        let lc = &dataset.config.labels;
        let shape = RefinerShape { num_views: lc.num_views, num_angles: lc.num_angles, num_depths: lc.depths.len() };
        Ok(Self {
            templates: Arc::new(fibonacci_views(shape.num_views)),
            dataset,
            frames,
            shape,
            loaded: Mutex::new(LruCache::new(cache_frames)),
            object_labels: Mutex::new(HashMap::new()),
            scene_masks: Mutex::new(LruCache::new(DEFAULT_SCENE_CACHE)),
            selector_target: SelectorTarget::ObjectClass,
        })
    }

    /// Keep the collision masks of up to `scenes` scenes decoded.
    pub fn with_scene_cache(mut self, scenes: NonZeroUsize) -> Self {
        self.scene_masks = Mutex::new(LruCache::new(scenes));
        self
    }

    /// Teach the selector `target` instead of the labelled object class.
    pub fn with_selector_target(mut self, target: SelectorTarget) -> Self {
        self.selector_target = target;
        self
    }

    pub fn frames(&self) -> &[FrameKey] {
        &self.frames
    }

    pub fn shape(&self) -> RefinerShape {
        self.shape
    }

    /// Depth of the dataset's label grid, metres, per depth bin.
    pub fn label_depths(&self) -> &[f32] {
        &self.dataset.config.labels.depths
    }

    fn labels_of(&self, object_id: u32) -> Result<Arc<ObjectLabels>> {
        let mut map = self.object_labels.lock().map_err(|_| TrainError::NoData("label cache poisoned".into()))?;
        if let Some(l) = map.get(&object_id) {
            return Ok(l.clone());
        }
        let l = Arc::new(self.dataset.object_labels(object_id)?);
        map.insert(object_id, l.clone());
        Ok(l)
    }

    /// The collision mask of `object_id` in scene `scene_id`, decoded once per scene.
    fn collision_free(&self, scene_id: u32, object_id: u32) -> Result<Arc<BitMask>> {
        let poisoned = || TrainError::NoData("collision mask cache poisoned".into());
        if let Some(m) = self.scene_masks.lock().map_err(|_| poisoned())?.get(&scene_id).and_then(|s| s.get(&object_id)) {
            return Ok(m.clone());
        }
        let mask = Arc::new(BitMask::from_bools(&self.dataset.collision_free(scene_id, object_id)?));
        self.scene_masks.lock().map_err(|_| poisoned())?.get_or_insert_mut(scene_id, HashMap::new).insert(object_id, mask.clone());
        Ok(mask)
    }

    fn load(&self, key: FrameKey) -> Result<Arc<LoadedFrame>> {
        if let Some(f) = self.loaded.lock().map_err(|_| TrainError::NoData("frame cache poisoned".into()))?.get(&key) {
            return Ok(f.clone());
        }
        let tf = self.dataset.training_frame(key.scene_id, key.camera, key.view)?;
        let instances = frame_instances(&tf.meta, |id| Ok((self.labels_of(id)?, self.collision_free(key.scene_id, id)?)))?;
        let gripper = match self.selector_target {
            SelectorTarget::ObjectClass => tf.gripper,
            SelectorTarget::VisibleSeal => visible_seal_gripper(&tf.object_id, &tf.vacuum_graspness),
        };
        let frame = Arc::new(LoadedFrame {
            points: tf.points,
            object_id: tf.object_id,
            parallel_graspness: tf.parallel_graspness,
            gripper,
            vacuum_graspness: tf.vacuum_graspness,
            instances,
        });
        self.loaded.lock().map_err(|_| TrainError::NoData("frame cache poisoned".into()))?.put(key, frame.clone());
        Ok(frame)
    }

    /// Samples `num_points` points of frame `index`, augments them and builds every target.
    pub fn sample(
        &self,
        index: usize,
        num_points: usize,
        augment: &AugmentConfig,
        seeds: &SeedConfig,
        rng: &mut impl Rng,
    ) -> Result<TrainSample> {
        let key = *self.frames.get(index).ok_or_else(|| TrainError::NoData(format!("frame {index} out of range")))?;
        let frame = self.load(key)?;
        let n = frame.points.len();
        if n == 0 {
            return Err(TrainError::NoData(format!("frame {key:?} has no valid depth")));
        }
        let picked = pick_points(n, num_points, rng);
        let aug = augmentation(augment, rng);
        let mut out = TrainSample::default();
        for &i in &picked {
            let p = aug * Vector3::from(frame.points[i]);
            out.points.push([p.x, p.y, p.z]);
            out.objectness.push(u8::from(frame.object_id[i] >= 0));
            out.parallel_graspness.push(frame.parallel_graspness[i]);
            out.vacuum_graspness.push(frame.vacuum_graspness[i]);
            out.gripper.push(if frame.object_id[i] >= 0 { frame.gripper[i] } else { GRIPPER_BACKGROUND });
        }
        let object_of: Vec<i32> = picked.iter().map(|&i| frame.object_id[i]).collect();
        out.seeds = seed_targets(&out, &object_of, &frame.instances, &aug, &self.templates, self.shape, seeds)?;
        Ok(out)
    }
}

fn frame_instances(
    meta: &FrameMeta,
    mut fetch: impl FnMut(u32) -> Result<(Arc<ObjectLabels>, Arc<BitMask>)>,
) -> Result<Vec<FrameInstance>> {
    meta.object_ids
        .iter()
        .zip(&meta.object_poses)
        .map(|(&object_id, pose)| {
            let (labels, collision_free) = fetch(object_id)?;
            Ok(FrameInstance { object_id, pose: mat_to_iso(pose), labels, collision_free })
        })
        .collect()
}

/// The points a sample keeps: all of them when there are at most `num_points`, else
/// `num_points` drawn without replacement.
pub(crate) fn pick_points(n: usize, num_points: usize, rng: &mut impl Rng) -> Vec<usize> {
    if n <= num_points { (0..n).collect() } else { sample_index(rng, n, num_points).into_vec() }
}

/// A random rotation about the optical axis, optionally mirrored in x.
pub fn augmentation(cfg: &AugmentConfig, rng: &mut impl Rng) -> Matrix3<f32> {
    let flip = cfg.flip_probability > 0.0 && rng.random::<f32>() < cfg.flip_probability;
    let max = cfg.max_rotation_deg.to_radians();
    let angle = if max > 0.0 { rng.random_range(-max..=max) } else { 0.0 };
    let rot = *Rotation3::from_axis_angle(&Vector3::z_axis(), angle).matrix();
    let mirror = Matrix3::from_diagonal(&Vector3::new(if flip { -1.0 } else { 1.0 }, 1.0, 1.0));
    rot * mirror
}

fn nearest_template(templates: &[Vector3<f32>], d: &Vector3<f32>) -> usize {
    let mut best = (0, f32::MIN);
    for (k, t) in templates.iter().enumerate() {
        let c = t.dot(d);
        if c > best.1 {
            best = (k, c);
        }
    }
    best.0
}

/// Each label-graspable object point of the sample with its nearest label point (indices into
/// the sample and the instance's label points), kept when that point is close enough for the
/// label's grasps to hold at the seed.
fn seed_candidates(
    sample: &TrainSample,
    object_of: &[i32],
    instances: &[FrameInstance],
    by_id: &HashMap<u32, usize>,
    aug_t: &Matrix3<f32>,
    cfg: &SeedConfig,
) -> Result<Vec<(u32, usize)>> {
    let max_d2 = cfg.max_label_distance_m * cfg.max_label_distance_m;
    let mut candidates: Vec<(u32, usize)> = Vec::new();
    // Each instance's label points in a kd-tree, built when a point of it first asks.
    let mut label_trees: HashMap<usize, Option<KdTree>> = HashMap::new();
    // `i` indexes five per-point arrays of the sample at once.
    #[allow(clippy::needless_range_loop)]
    for i in 0..sample.points.len() {
        if sample.objectness[i] != 1 || sample.parallel_graspness[i] <= cfg.graspness_threshold || object_of[i] < 0 {
            continue;
        }
        let Some(&k) = by_id.get(&(object_of[i] as u32)) else {
            continue;
        };
        let p = sample.points[i];
        // Back to the un-augmented camera frame, then into the object frame.
        let cam = Point3::from(aug_t * Vector3::new(p[0], p[1], p[2]));
        let q = instances[k].pose.inverse_transform_point(&cam);
        let tree = match label_trees.entry(k) {
            std::collections::hash_map::Entry::Occupied(e) => e.into_mut(),
            std::collections::hash_map::Entry::Vacant(e) => {
                let pts = &instances[k].labels.points;
                e.insert(if pts.is_empty() { None } else { Some(KdTree::new(pts)?) })
            }
        };
        let Some(tree) = tree else { continue };
        if let Some(n) = tree.knn_within(&[q.x, q.y, q.z], 1, cfg.max_label_distance_m)?.first()
            && n.dist_sq <= max_d2
        {
            candidates.push((i as u32, n.index as usize));
        }
    }
    Ok(candidates)
}

/// Builds the refiner targets of the seeds of a sample (teacher forcing: seeds are label-
/// graspable object points near a label point, reduced by farthest point sampling; each is
/// grouped along its label's best camera view).
pub(crate) fn seed_targets(
    sample: &TrainSample,
    object_of: &[i32],
    instances: &[FrameInstance],
    aug: &Matrix3<f32>,
    templates: &Arc<Vec<Vector3<f32>>>,
    shape: RefinerShape,
    cfg: &SeedConfig,
) -> Result<SeedTargets> {
    let by_id: HashMap<u32, usize> = instances.iter().enumerate().map(|(k, inst)| (inst.object_id, k)).collect();
    let aug_t = aug.transpose();
    let candidates = seed_candidates(sample, object_of, instances, &by_id, &aug_t, cfg)?;
    let mut out = SeedTargets { templates: templates.clone(), shape, ..SeedTargets::default() };
    if candidates.is_empty() {
        return Ok(out);
    }
    let cand_points: Vec<Point> = candidates.iter().map(|&(i, _)| sample.points[i as usize]).collect();
    let picked = farthest_point_sampling(&cand_points, cfg.num_seeds.min(candidates.len()))?;
    let (nv, na, nd) = (shape.num_views, shape.num_angles, shape.num_depths);
    let bins = shape.bins();
    let view_level = level_at_most(VIEW_GRASPNESS_MU);
    // Camera-frame template j → object-frame template, per instance (computed on demand).
    let mut view_maps: HashMap<usize, Arc<Vec<usize>>> = HashMap::new();
    for &c in &picked {
        let (i, pi) = candidates[c as usize];
        let i = i as usize;
        let k = by_id[&(object_of[i] as u32)];
        let inst = &instances[k];
        let labels = &inst.labels;
        let grasps = labels.points.len() * nv * bins;
        if labels.points.is_empty() || labels.num_views != nv || labels.num_angles != na || labels.num_depths != nd {
            continue;
        }
        if labels.scores.len() != grasps || labels.widths.len() != grasps {
            return Err(TrainError::NoData(format!(
                "object {} labels hold {} scores and {} widths for {grasps} grasps",
                inst.object_id,
                labels.scores.len(),
                labels.widths.len()
            )));
        }
        let r_co = inst.pose.rotation.to_rotation_matrix().into_inner();
        let map = view_maps.entry(k).or_insert_with(|| {
            let m = r_co.transpose() * aug_t;
            Arc::new(templates.iter().map(|t| nearest_template(templates, &(m * t))).collect())
        });
        let grasp_base = |v: usize| (pi * nv + v) * bins;
        let good = |idx: usize, max_level: u8| {
            let s = labels.scores[idx];
            s > 0 && s <= max_level && inst.collision_free.get(idx)
        };
        let mut row: Vec<f32> = (0..nv)
            .map(|j| {
                let b = grasp_base(map[j]);
                (0..bins).filter(|&x| good(b + x, view_level)).count() as f32 / bins as f32
            })
            .collect();
        let (lo, hi) = row.iter().fold((f32::MAX, f32::MIN), |(l, h), &x| (l.min(x), h.max(x)));
        for x in &mut row {
            *x = (*x - lo) / (hi - lo + 1e-8);
        }
        let top = multigrasp_model::pipeline::first_argmax(&row);
        out.sources.push(SeedLabel {
            labels: labels.clone(),
            collision_free: inst.collision_free.clone(),
            point: pi,
            to_camera: aug * r_co,
            view_map: map.clone(),
        });
        out.indices.push(i as u32);
        out.top_view.push(top);
        out.view_graspness.extend(row);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// An object with one label point whose only labelled grasp is `grasp` (index into
    /// views × angles × depths), at friction level `level` and opening `width`, collision-free.
    fn one_grasp_instance(
        object_id: u32,
        pose: Isometry3<f32>,
        point: Point3<f32>,
        shape: RefinerShape,
        grasp: usize,
        level: u8,
        width: f32,
    ) -> Vec<FrameInstance> {
        let n = shape.num_views * shape.bins();
        let mut scores = vec![0u8; n];
        let mut widths = vec![0.0f32; n];
        scores[grasp] = level;
        widths[grasp] = width;
        let labels = Arc::new(ObjectLabels {
            object_id,
            num_views: shape.num_views,
            num_angles: shape.num_angles,
            num_depths: shape.num_depths,
            points: vec![[point.x, point.y, point.z]],
            scores,
            widths,
            vacuum_points: Vec::new(),
            vacuum_normals: Vec::new(),
            seal: Vec::new(),
        });
        vec![FrameInstance { object_id, pose, labels, collision_free: Arc::new(BitMask::from_bools(&vec![true; n])) }]
    }

    #[test]
    fn bit_mask_round_trips() {
        let bits: Vec<bool> = (0..130).map(|i| i % 3 == 0 || i == 129).collect();
        let m = BitMask::from_bools(&bits);
        assert!(bits.iter().enumerate().all(|(i, &b)| m.get(i) == b));
        assert!(!m.get(130) && !m.get(10_000));
    }

    #[test]
    fn levels() {
        assert_eq!(level_at_most(0.8), 4);
        assert_eq!(level_at_most(1.0), 5);
        assert_eq!(level_at_most(0.1), 0);
    }

    #[test]
    fn augmentation_is_orthogonal_and_respects_config() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for _ in 0..20 {
            let a = augmentation(&AugmentConfig::default(), &mut rng);
            assert!((a.transpose() * a - Matrix3::identity()).norm() < 1e-5);
            // Rotation about z keeps z.
            assert!((a * Vector3::z() - Vector3::z()).norm() < 1e-6);
        }
        let none = AugmentConfig { flip_probability: 0.0, max_rotation_deg: 0.0 };
        assert_eq!(augmentation(&none, &mut rng), Matrix3::identity());
    }

    /// One object with a single label point whose only good grasp is view 0, angle 2, depth 1,
    /// posed with the identity: the seed's targets must name exactly that grasp.
    #[test]
    fn seed_targets_pick_the_labelled_grasp() {
        let shape = RefinerShape { num_views: 12, num_angles: 6, num_depths: 2 };
        let templates = Arc::new(fibonacci_views(shape.num_views));
        let bins = shape.bins();
        let target_view = 5;
        let idx = target_view * bins + 2 * shape.num_depths + 1;
        // μ level 2 = 0.4.
        let instances = one_grasp_instance(7, Isometry3::identity(), Point3::new(0.0, 0.0, 0.5), shape, idx, 2, 0.05);
        let sample = TrainSample {
            points: vec![[0.0, 0.0, 0.5], [0.1, 0.0, 0.6]],
            objectness: vec![1, 0],
            parallel_graspness: vec![0.9, 0.0],
            vacuum_graspness: vec![0.0, 0.0],
            gripper: vec![1, 0],
            seeds: SeedTargets::default(),
        };
        let t = seed_targets(&sample, &[7, -1], &instances, &Matrix3::identity(), &templates, shape, &SeedConfig::default()).unwrap();
        assert_eq!(t.indices, vec![0]);
        assert_eq!(t.top_view, vec![target_view]);
        assert!((t.view_graspness[target_view] - 1.0).abs() < 1e-6);
        assert_eq!(t.view_graspness.iter().filter(|&&x| x > 0.0).count(), 1);
        let bin = 2 * shape.num_depths + 1;
        let (scores, widths) = t.grasp_targets(0, target_view);
        assert!((scores[bin] - (SCORE_OFFSET - 0.4)).abs() < 1e-6);
        assert_eq!(scores.iter().filter(|&&x| x > 0.0).count(), 1);
        assert!((widths[bin] - 0.05).abs() < 1e-6);
        // Grouped along another view, the seed has no grasp to learn.
        let (other, _) = t.grasp_targets(0, (target_view + 1) % shape.num_views);
        assert!(other.iter().all(|&x| x == 0.0));

        // A seed farther from the label point than `max_label_distance_m` gets no targets.
        let far = TrainSample { points: vec![[0.006, 0.0, 0.5]], ..sample.clone() };
        let cfg = SeedConfig::default();
        assert!(cfg.max_label_distance_m < 0.006);
        let t_far = seed_targets(&far, &[7], &instances, &Matrix3::identity(), &templates, shape, &cfg).unwrap();
        assert!(t_far.is_empty());

        // A colliding grasp gives no targets at all.
        let mut blocked = instances;
        blocked[0].collision_free = Arc::new(BitMask::from_bools(&vec![false; shape.num_views * bins]));
        let t = seed_targets(&sample, &[7, -1], &blocked, &Matrix3::identity(), &templates, shape, &SeedConfig::default()).unwrap();
        assert!(t.grasp_targets(0, t.top_view[0]).0.iter().all(|&x| x == 0.0));
    }

    /// The targets name the labelled grasp: decoded the way inference decodes the SWAD head
    /// (`decode_parallel` along the target's view), a grasp labelled in a rotated object's
    /// frame comes back as the same camera-frame grasp after augmentation, up to the template
    /// spacing (views) and half an angle bin.
    #[test]
    fn targets_decode_to_the_labelled_grasp_under_pose_and_augmentation() {
        use multigrasp_model::config::ParallelRefinerConfig;
        use multigrasp_model::decode::decode_parallel;
        let cfg = ParallelRefinerConfig::default();
        let shape = RefinerShape { num_views: cfg.num_views, num_angles: cfg.num_angles, num_depths: cfg.num_depths };
        let templates = Arc::new(fibonacci_views(shape.num_views));
        let bins = shape.bins();
        let angle_step = std::f32::consts::PI / shape.num_angles as f32;
        let pose = Isometry3::from_parts(nalgebra::Translation3::new(0.05, -0.02, 0.6), UnitQuaternion::from_euler_angles(0.7, -0.4, 1.9));
        let aug = Rotation3::from_axis_angle(&Vector3::z_axis(), 0.35).into_inner() * Matrix3::from_diagonal(&Vector3::new(-1.0, 1.0, 1.0));
        let r_co = pose.rotation.to_rotation_matrix().into_inner();
        let mut checked = 0;
        for (v, a, d) in [(17usize, 3usize, 1usize), (140, 0, 2), (251, 9, 0), (77, 6, 3)] {
            // The labelled grasp must face the camera (approach with +z in the camera).
            let approach_cam = aug * r_co * -templates[v];
            if approach_cam.z <= 0.2 {
                continue;
            }
            let idx = v * bins + a * shape.num_depths + d;
            let lp = Point3::new(0.01, 0.02, -0.01);
            // μ level 1 = 0.2.
            let instances = one_grasp_instance(3, pose, lp, shape, idx, 1, 0.04);
            let p = aug * (pose * lp).coords;
            let sample = TrainSample {
                points: vec![[p.x, p.y, p.z]],
                objectness: vec![1],
                parallel_graspness: vec![0.9],
                vacuum_graspness: vec![0.0],
                gripper: vec![1],
                seeds: SeedTargets::default(),
            };
            let t = seed_targets(&sample, &[3], &instances, &aug, &templates, shape, &SeedConfig::default()).unwrap();
            assert_eq!(t.indices, vec![0]);
            let (mut swad, widths) = t.grasp_targets(0, t.top_view[0]);
            swad.extend(widths.iter().map(|w| w * cfg.width_label_scale));
            let g = decode_parallel(&cfg, Point3::new(p.x, p.y, p.z), &templates[t.top_view[0]], &swad);
            let want = aug * r_co * viewpoint_to_matrix(&-templates[v], a as f32 * angle_step).into_inner();
            let got = g.rotation().into_inner();
            let approach_err = got.column(0).dot(&want.column(0)).clamp(-1.0, 1.0).acos();
            assert!(approach_err < 12f32.to_radians(), "view {v}: approach off by {approach_err}");
            // Closing axes agree up to sign (a parallel grasp is symmetric) within half an
            // angle bin plus the approach error.
            let closing_err = got.column(1).dot(&want.column(1)).abs().clamp(-1.0, 1.0).acos();
            assert!(
                closing_err < angle_step / 2.0 + approach_err + 1e-3,
                "view {v} angle {a}: closing axis off by {}°",
                closing_err.to_degrees()
            );
            assert!((g.depth - cfg.depth_step_m * (d + 1) as f32).abs() < 1e-6);
            assert!((g.width - (cfg.width_margin * 0.04).min(cfg.max_width_m)).abs() < 1e-5);
            checked += 1;
        }
        assert!(checked >= 2, "too few camera-facing cases: {checked}");
    }
}
