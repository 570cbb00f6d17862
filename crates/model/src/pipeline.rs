//! One forward of MultiGraspNet over a batch of frames, written once over the four learned
//! stages ([`NetStages`]) so the trainable burn model and the fast CPU path share every
//! non-learned step: voxelisation, maps, seed sampling, view selection, cylinder grouping,
//! decoding and the vacuum refiner.

use multigrasp_geometry::Point;
use multigrasp_geometry::cylinder::{CylinderGroups, CylinderQuery, cylinder_query};
use multigrasp_geometry::grasp::VacuumGrasp;
use multigrasp_geometry::neighbors::KdTree;
use multigrasp_geometry::normals::{NeighbourhoodSearch, NormalConfig, NormalQuality, estimate_normals_at};
use nalgebra::{Matrix3, Point3, Vector3};
use rayon::prelude::*;

use crate::config::{CylinderConfig, MultiGraspNetConfig};
use crate::decode::decode_parallel;
use crate::error::{ModelError, Result};
use crate::geometry::PreparedBatch;
use crate::heads::{PointMaps, decode_point};
use crate::mat::Mat;
use crate::output::ModelOutput;
use crate::sampling::{Seeds, sample_seeds};
use multigrasp_geometry::grasp::view_rotation;

/// The learned stages of the network, on plain matrices.
pub trait NetStages {
    /// Per-voxel backbone features `[V, C]` of a prepared batch (all-ones inputs).
    fn backbone(&self, batch: &PreparedBatch) -> Result<Mat>;
    /// Map logits `[rows, 4]` and selector logits `[rows, 3]` of features `[rows, C]`.
    fn point_heads(&self, features: &Mat) -> Result<(Mat, Mat)>;
    /// View logits `[S, views]` and residual features `[S, C]` of seed features `[S, C]`.
    fn approach(&self, seed_features: &Mat) -> Result<(Mat, Mat)>;
    /// SWAD outputs `[S, 2·A·D]` of the cylinder groups of `S` seeds.
    fn crop_swad(&self, groups: &Groups) -> Result<Mat>;
}

/// Cylinder groups of `S` seeds, `samples` slots each (GSNet CloudCrop's grouped input is
/// `[local_xyz[slot], seed_features[members[slot]]]`).
#[derive(Clone, Debug, PartialEq)]
pub struct Groups {
    /// Seed features after the ViewNet residual, `[S, C]`.
    pub seed_features: Mat,
    /// Row of `seed_features` in each slot, `S · samples`.
    pub members: Vec<u32>,
    /// Normalised view-frame coordinates of each slot.
    pub local_xyz: Vec<[f32; 3]>,
}

/// Wall-clock time of each stage of the last forward, milliseconds.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StageTimes {
    pub prepare_ms: f64,
    pub backbone_ms: f64,
    pub heads_ms: f64,
    pub sampling_ms: f64,
    pub approach_ms: f64,
    pub grouping_ms: f64,
    pub crop_swad_ms: f64,
    pub vacuum_ms: f64,
}

impl StageTimes {
    /// Adds another forward's times stage by stage.
    pub fn add(&mut self, o: &StageTimes) {
        self.prepare_ms += o.prepare_ms;
        self.backbone_ms += o.backbone_ms;
        self.heads_ms += o.heads_ms;
        self.sampling_ms += o.sampling_ms;
        self.approach_ms += o.approach_ms;
        self.grouping_ms += o.grouping_ms;
        self.crop_swad_ms += o.crop_swad_ms;
        self.vacuum_ms += o.vacuum_ms;
    }

    pub fn total_ms(&self) -> f64 {
        self.prepare_ms
            + self.backbone_ms
            + self.heads_ms
            + self.sampling_ms
            + self.approach_ms
            + self.grouping_ms
            + self.crop_swad_ms
            + self.vacuum_ms
    }
}

fn ms(t: std::time::Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// Index of the first largest value (0 for an empty slice): a seed's view, from its view
/// logits at inference or its label's view graspness in training.
pub fn first_argmax(values: &[f32]) -> usize {
    let mut best = 0;
    for (i, &v) in values.iter().enumerate() {
        if v > values[best] {
            best = i;
        }
    }
    best
}

/// CloudCrop's grouping of one frame's seeds: a cylinder along each seed's view (`views[top]`),
/// filled from the frame's seeds themselves as GSNet does (`grouper(seed_xyz, seed_xyz, …)`),
/// local coordinates normalised by the radius. Shared by inference and training.
pub fn group_seeds(seed_pts: &[Point], views: &[Vector3<f32>], top: &[usize], cyl: &CylinderConfig) -> Result<CylinderGroups> {
    let rotations: Vec<Matrix3<f32>> = top.iter().map(|&v| view_rotation(&views[v])).collect();
    let query =
        CylinderQuery { radius_m: cyl.radius_m, hmin_m: cyl.hmin_m, hmax_m: cyl.hmax_m, num_samples: cyl.num_samples, normalize_xyz: true };
    let tree = KdTree::new(seed_pts)?;
    Ok(cylinder_query(seed_pts, &tree, seed_pts, &rotations, &query)?)
}

/// Runs the whole network on `frames`.
pub fn forward(
    net: &impl NetStages,
    cfg: &MultiGraspNetConfig,
    views: &[Vector3<f32>],
    frames: &[&[Point]],
    times: &mut StageTimes,
) -> Result<Vec<ModelOutput>> {
    if frames.is_empty() {
        return Ok(Vec::new());
    }
    let t = std::time::Instant::now();
    let batch = PreparedBatch::new(frames, cfg.voxel_size_m)?;
    times.prepare_ms = ms(t);

    let t = std::time::Instant::now();
    let voxel_features = net.backbone(&batch)?;
    times.backbone_ms = ms(t);

    let t = std::time::Instant::now();
    let (graspable, selector) = net.point_heads(&voxel_features)?;
    let voxel_maps: Vec<PointMaps> = (0..graspable.rows).map(|v| decode_point(graspable.row(v), selector.row(v))).collect();
    let p2v = batch.voxels.point_to_voxel();
    let mut outputs: Vec<ModelOutput> = (0..batch.num_frames())
        .map(|b| {
            let maps: Vec<&PointMaps> = batch.frame_range(b).map(|i| &voxel_maps[p2v[i] as usize]).collect();
            ModelOutput {
                objectness: maps.iter().map(|m| m.objectness).collect(),
                parallel_graspness: maps.iter().map(|m| m.parallel_graspness).collect(),
                vacuum_graspness: maps.iter().map(|m| m.vacuum_graspness).collect(),
                selector: maps.iter().map(|m| m.selector).collect(),
                ..ModelOutput::default()
            }
        })
        .collect();
    times.heads_ms = ms(t);

    let t = std::time::Instant::now();
    let s = &cfg.sampling;
    // Frames are independent here: one rayon task per frame (FPS itself is sequential).
    let seeds: Vec<(Seeds, Seeds)> = outputs
        .par_iter()
        .enumerate()
        .map(|(b, out)| {
            let pts = &batch.points[batch.frame_range(b)];
            let sp: Vec<f32> = out.objectness.iter().zip(&out.parallel_graspness).map(|(o, g)| o * g).collect();
            let sv: Vec<f32> = out.objectness.iter().zip(&out.vacuum_graspness).map(|(o, g)| o * g).collect();
            let (p, v) = rayon::join(
                || sample_seeds(pts, &sp, s.parallel_threshold, s.num_seeds),
                || sample_seeds(pts, &sv, s.vacuum_threshold, s.num_seeds),
            );
            Ok((p?, v?))
        })
        .collect::<Result<_>>()?;
    let (parallel_seeds, vacuum_seeds): (Vec<Seeds>, Vec<Seeds>) = seeds.into_iter().unzip();
    times.sampling_ms = ms(t);

    parallel_refine(net, cfg, views, &batch, &voxel_features, &parallel_seeds, &mut outputs, times)?;

    let t = std::time::Instant::now();
    outputs
        .par_iter_mut()
        .enumerate()
        .try_for_each(|(b, out)| vacuum_refine(cfg, &batch.points[batch.frame_range(b)], &vacuum_seeds[b], out))?;
    times.vacuum_ms = ms(t);
    Ok(outputs)
}

#[allow(clippy::too_many_arguments)]
fn parallel_refine(
    net: &impl NetStages,
    cfg: &MultiGraspNetConfig,
    views: &[Vector3<f32>],
    batch: &PreparedBatch,
    voxel_features: &Mat,
    seeds: &[Seeds],
    outputs: &mut [ModelOutput],
    times: &mut StageTimes,
) -> Result<()> {
    let p2v = batch.voxels.point_to_voxel();
    // Seeds of all frames in one matrix; `starts[b]` is frame b's first row.
    let mut starts = Vec::with_capacity(seeds.len() + 1);
    let mut voxel_rows = Vec::new();
    for (b, s) in seeds.iter().enumerate() {
        starts.push(voxel_rows.len());
        let base = batch.frame_offsets[b];
        voxel_rows.extend(s.indices.iter().map(|&i| p2v[base + i as usize]));
    }
    starts.push(voxel_rows.len());
    if voxel_rows.is_empty() {
        return Ok(());
    }

    let t = std::time::Instant::now();
    let mut seed_features = voxel_features.gather_rows(&voxel_rows);
    let (view_logits, residual) = net.approach(&seed_features)?;
    // GSNet adds the ViewNet features back onto the seed features before the crop.
    for (f, r) in seed_features.data.iter_mut().zip(&residual.data) {
        *f += r;
    }
    let top_views: Vec<usize> = (0..view_logits.rows).map(|r| first_argmax(view_logits.row(r))).collect();
    times.approach_ms = ms(t);

    let t = std::time::Instant::now();
    let cyl = &cfg.parallel.cylinder;
    let total = voxel_rows.len();
    let mut members = vec![0u32; total * cyl.num_samples];
    let mut local_xyz = vec![[0.0f32; 3]; total * cyl.num_samples];
    for (b, s) in seeds.iter().enumerate() {
        if s.indices.is_empty() {
            continue;
        }
        let pts = &batch.points[batch.frame_range(b)];
        let seed_pts: Vec<Point> = s.indices.iter().map(|&i| pts[i as usize]).collect();
        let g = group_seeds(&seed_pts, views, &top_views[starts[b]..starts[b + 1]], cyl)?;
        let first = starts[b] * cyl.num_samples;
        for (slot, (&m, xyz)) in g.indices.iter().zip(&g.local_xyz).enumerate() {
            members[first + slot] = (starts[b] + m as usize) as u32;
            local_xyz[first + slot] = *xyz;
        }
    }
    let groups = Groups { seed_features, members, local_xyz };
    times.grouping_ms = ms(t);

    let t = std::time::Instant::now();
    let swad = net.crop_swad(&groups)?;
    if swad.rows != total || swad.cols != cfg.swad_outputs() {
        return Err(ModelError::Tensor(format!("SWAD output {}×{}, expected {}×{}", swad.rows, swad.cols, total, cfg.swad_outputs())));
    }
    for (b, s) in seeds.iter().enumerate() {
        let pts = &batch.points[batch.frame_range(b)];
        let out = &mut outputs[b];
        for j in 0..s.distinct {
            let r = starts[b] + j;
            let p = pts[s.indices[j] as usize];
            let g = decode_parallel(&cfg.parallel, Point3::from(p), &views[top_views[r]], swad.row(r));
            out.parallel.push(g);
            out.parallel_seeds.push(s.indices[j]);
        }
    }
    times.crop_swad_ms = ms(t);
    Ok(())
}

/// Vacuum refiner: the surface normal at each distinct seed, oriented towards the camera
/// (the origin of the camera frame); the score is the predicted vacuum graspness.
fn vacuum_refine(cfg: &MultiGraspNetConfig, points: &[Point], seeds: &Seeds, out: &mut ModelOutput) -> Result<()> {
    if seeds.distinct == 0 {
        return Ok(());
    }
    let v = &cfg.vacuum;
    let tree = KdTree::new(points)?;
    let distinct = &seeds.indices[..seeds.distinct];
    let queries: Vec<Point> = distinct.iter().map(|&i| points[i as usize]).collect();
    let normal_cfg = NormalConfig {
        search: NeighbourhoodSearch::Hybrid { radius_m: v.normal_radius_m, max_nn: v.normal_max_neighbours },
        min_neighbours: v.normal_min_neighbours,
        viewpoint: [0.0; 3],
        ..NormalConfig::default()
    };
    let normals = estimate_normals_at(points, &tree, &queries, &normal_cfg)?;
    for (&i, n) in distinct.iter().zip(&normals) {
        if n.quality != NormalQuality::Good {
            continue;
        }
        out.vacuum.push(VacuumGrasp {
            contact: Point3::from(points[i as usize]),
            normal: Vector3::from(n.normal),
            score: out.vacuum_graspness[i as usize],
            object_id: None,
        });
        out.vacuum_seeds.push(i);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::first_argmax;

    #[test]
    fn first_argmax_takes_the_first_of_equal_maxima() {
        assert_eq!(first_argmax(&[0.1, 0.7, 0.3, 0.7]), 1);
        assert_eq!(first_argmax(&[-2.0, -1.0]), 1);
        assert_eq!(first_argmax(&[]), 0);
    }
}
