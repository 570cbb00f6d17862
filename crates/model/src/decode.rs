//! Decoding of the SWAD head into SPEC §2 parallel grasps (GSNet `pred_decode`).

use multigrasp_geometry::grasp::ParallelGrasp;
use nalgebra::{Point3, Vector3};

use crate::config::ParallelRefinerConfig;

/// Decodes one seed: `swad` holds `2·A·D` values, scores first (`a·D + d`), then widths.
/// The best (angle, depth) bin by score gives angle `a·π/A`, depth `(d + 1)·step`, and width
/// `margin · w / label_scale` clamped to `[0, max_width]`.
pub fn decode_parallel(cfg: &ParallelRefinerConfig, center: Point3<f32>, view: &Vector3<f32>, swad: &[f32]) -> ParallelGrasp {
    let bins = cfg.num_angles * cfg.num_depths;
    let (scores, widths) = swad.split_at(bins);
    let mut best = 0;
    for (i, &s) in scores.iter().enumerate() {
        // Strict comparison keeps the first maximum, as torch.max does on CPU.
        if s > scores[best] {
            best = i;
        }
    }
    let angle_bin = best / cfg.num_depths;
    let depth_bin = best % cfg.num_depths;
    let width = (cfg.width_margin * widths[best] / cfg.width_label_scale).clamp(0.0, cfg.max_width_m);
    ParallelGrasp {
        center,
        approach: -view.normalize(),
        angle: angle_bin as f32 * std::f32::consts::PI / cfg.num_angles as f32,
        width,
        depth: (depth_bin + 1) as f32 * cfg.depth_step_m,
        score: scores[best],
        object_id: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn picks_best_bin_and_scales_width() {
        let cfg = ParallelRefinerConfig::default();
        let mut swad = vec![0.0f32; 96];
        // angle 5, depth 2 → bin 22.
        swad[22] = 0.9;
        swad[48 + 22] = 0.5; // width label 0.5 → 1.2 · 0.05 = 0.06 m
        let view = Vector3::new(0.0, 0.0, 1.0);
        let g = decode_parallel(&cfg, Point3::new(0.1, 0.2, 0.3), &view, &swad);
        assert!((g.angle - 5.0 * std::f32::consts::PI / 12.0).abs() < 1e-6);
        assert!((g.depth - 0.03).abs() < 1e-6);
        assert!((g.width - 0.06).abs() < 1e-6);
        assert_eq!(g.score, 0.9);
        assert_eq!(g.approach, Vector3::new(0.0, 0.0, -1.0));
        // The 17-float row puts the approach in the rotation's first column.
        let row = g.to_graspnet_row();
        assert!((row[4 + 6] - -1.0).abs() < 1e-6);
        // Widths clamp to the gripper's range.
        swad[48 + 22] = 5.0;
        assert_eq!(decode_parallel(&cfg, Point3::origin(), &view, &swad).width, cfg.max_width_m);
        swad[48 + 22] = -1.0;
        assert_eq!(decode_parallel(&cfg, Point3::origin(), &view, &swad).width, 0.0);
    }

    #[test]
    fn ties_keep_first_bin() {
        let cfg = ParallelRefinerConfig::default();
        let swad = vec![0.0f32; 96];
        let g = decode_parallel(&cfg, Point3::origin(), &Vector3::x(), &swad);
        assert_eq!(g.angle, 0.0);
        assert!((g.depth - 0.01).abs() < 1e-6);
    }
}
