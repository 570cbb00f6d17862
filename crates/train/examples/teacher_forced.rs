//! Diagnostic: decodes parallel grasps at the trainer's own seeds (label-graspable points,
//! no augmentation) and writes them in the evaluator's prediction layout, so that
//! `multigrasp evaluate --predictions OUT` scores what the refiner was taught:
//!
//! - `--mode labels`: the targets themselves (what a perfect refiner would output);
//! - `--mode label-view`: the network's scores and widths, grouped along the label's view;
//! - `--mode predicted-view`: the network's scores and widths along its own best view.
//!
//! `cargo run --release -p multigrasp-train --example teacher_forced -- --data D
//!  --split train --mode labels --out P [--weights W]`

use std::num::NonZeroUsize;
use std::path::PathBuf;

use burn::tensor::Device;
use clap::{Parser, ValueEnum};
use multigrasp_geometry::Point;
use multigrasp_geometry::grasp::fibonacci_views;
use multigrasp_model::config::MultiGraspNetConfig;
use multigrasp_model::decode::decode_parallel;
use multigrasp_model::geometry::PreparedBatch;
use multigrasp_model::model::group_input;
use multigrasp_model::pipeline::{first_argmax, group_seeds};
use multigrasp_model::sparse::to_vec;
use multigrasp_model::{MultiGraspNet, checkpoint};
use multigrasp_sim::eval::{FramePredictions, write_predictions};
use multigrasp_sim::scene::SceneSplit;
use multigrasp_train::config::{AugmentConfig, SeedConfig};
use multigrasp_train::data::SimTrainingSet;
use multigrasp_train::loss::{index, matrix};
use nalgebra::Point3;
use rand::SeedableRng;

#[derive(Clone, Copy, Debug, ValueEnum, PartialEq)]
enum Mode {
    Labels,
    LabelView,
    PredictedView,
}

#[derive(Parser)]
struct Cli {
    #[arg(long)]
    data: PathBuf,
    #[arg(long, value_enum, default_value = "train")]
    split: SceneSplit,
    #[arg(long)]
    weights: Option<PathBuf>,
    #[arg(long, value_enum)]
    mode: Mode,
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value_t = 10_000)]
    num_points: usize,
    #[arg(long, default_value_t = 256)]
    num_seeds: usize,
    /// Seeds farther than this from their label point get no targets, m.
    #[arg(long, default_value_t = SeedConfig::default().max_label_distance_m)]
    max_label_distance: f32,
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let cli = Cli::parse();
    let set = SimTrainingSet::open(&cli.data, cli.split, None, NonZeroUsize::MIN)?;
    let (cfg, model) = match &cli.weights {
        Some(w) => {
            let (state, manifest) = checkpoint::load(w)?;
            let m = MultiGraspNet::from_state(&manifest.config, &state, &Device::flex())?;
            (manifest.config, Some(m))
        }
        None => (MultiGraspNetConfig::default(), None),
    };
    if cli.mode != Mode::Labels && model.is_none() {
        return Err("--weights is needed for the network modes".into());
    }
    let pc = &cfg.parallel;
    let bins = pc.num_angles * pc.num_depths;
    let views = fibonacci_views(pc.num_views);
    let seeds = SeedConfig { num_seeds: cli.num_seeds, max_label_distance_m: cli.max_label_distance, ..SeedConfig::default() };
    let no_aug = AugmentConfig { flip_probability: 0.0, max_rotation_deg: 0.0 };
    let device = Device::flex();
    for (i, key) in set.frames().iter().enumerate() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(i as u64);
        let s = set.sample(i, cli.num_points, &no_aug, &seeds, &mut rng)?;
        let t = &s.seeds;
        let seed_pts: Vec<Point> = t.indices.iter().map(|&k| s.points[k as usize]).collect();
        // Per seed: (view, SWAD row).
        let rows: Vec<(usize, Vec<f32>)> = match (&model, cli.mode) {
            (_, Mode::Labels) => (0..t.len())
                .map(|j| {
                    let (mut swad, widths) = t.grasp_targets(j, t.top_view[j]);
                    // Undo the decoder's margin: these are the labelled openings.
                    swad.extend(widths.iter().map(|w| w * pc.width_label_scale / pc.width_margin));
                    (t.top_view[j], swad)
                })
                .collect(),
            (Some(m), mode) => {
                let frames: Vec<&[Point]> = vec![s.points.as_slice()];
                let batch = PreparedBatch::new(&frames, cfg.voxel_size_m)?;
                let p2v = batch.voxels.point_to_voxel().to_vec();
                let features = m.backbone_forward(&batch, &device);
                let rows_idx: Vec<u32> = t.indices.iter().map(|&k| p2v[k as usize]).collect();
                let sf = features.select(0, index(&rows_idx, &device));
                let (view_logits, residual) = m.refiner.rotation.forward(sf.clone());
                let vl = to_vec(view_logits)?;
                let top: Vec<usize> = (0..t.len())
                    .map(|j| {
                        if mode == Mode::LabelView {
                            return t.top_view[j];
                        }
                        first_argmax(&vl[j * pc.num_views..(j + 1) * pc.num_views])
                    })
                    .collect();
                let g = group_seeds(&seed_pts, &views, &top, &pc.cylinder)?;
                let xyz: Vec<f32> = g.local_xyz.iter().flatten().copied().collect();
                let grouped = group_input(sf + residual, matrix(xyz, g.indices.len(), 3, &device), &g.indices, &device);
                let swad = to_vec(m.refiner.swad.forward(m.refiner.crop.forward(grouped)))?;
                top.iter().enumerate().map(|(j, &v)| (v, swad[j * 2 * bins..(j + 1) * 2 * bins].to_vec())).collect()
            }
            (None, _) => unreachable!("checked above"),
        };
        // How good the chosen views are by the labels (1 = the seed's best view).
        let view_quality =
            rows.iter().enumerate().map(|(j, (v, _))| t.view_graspness[j * pc.num_views + v]).sum::<f32>() / t.len().max(1) as f32;
        let mean_view = t.view_graspness.iter().sum::<f32>() / t.view_graspness.len().max(1) as f32;
        let mut parallel = Vec::new();
        for (j, (v, swad)) in rows.iter().enumerate() {
            let p = seed_pts[j];
            let g = decode_parallel(pc, Point3::new(p[0], p[1], p[2]), &views[*v], swad);
            if g.score <= 0.0 {
                continue;
            }
            parallel.push(g);
        }
        println!(
            "scene {} {:?} view {}: {} seeds, {} grasps, label view graspness of the chosen views {view_quality:.2} (mean over all views {mean_view:.2})",
            key.scene_id,
            key.camera,
            key.view,
            t.len(),
            parallel.len()
        );
        write_predictions(
            &cli.out,
            key.scene_id,
            key.camera,
            key.view,
            &FramePredictions { parallel: Some(parallel), vacuum: Some(Vec::new()) },
        )?;
    }
    Ok(())
}
