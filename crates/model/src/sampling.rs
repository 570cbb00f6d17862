//! Seed sampling per gripper (SPEC §3): score = objectness probability × graspness; points
//! above the threshold are reduced to `num_seeds` by farthest point sampling; when fewer
//! survive, the FPS sequence is repeated (pointnet2 semantics) so the refiner always sees a
//! full seed set.

use multigrasp_geometry::Point;
use multigrasp_geometry::fps::farthest_point_sampling;

use crate::error::Result;

/// Seeds of one gripper in one frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Seeds {
    /// Frame-local point indices, `num_seeds` long (repetitions when padding); empty when no
    /// point passed the threshold.
    pub indices: Vec<u32>,
    /// How many of `indices` are distinct (the first `distinct` entries).
    pub distinct: usize,
}

/// Selects seeds among `points` with `score[i] > threshold`.
pub fn sample_seeds(points: &[Point], scores: &[f32], threshold: f32, num_seeds: usize) -> Result<Seeds> {
    let candidates: Vec<u32> = scores.iter().enumerate().filter(|&(_, &s)| s > threshold).map(|(i, _)| i as u32).collect();
    if candidates.is_empty() || num_seeds == 0 {
        return Ok(Seeds::default());
    }
    let cand_points: Vec<Point> = candidates.iter().map(|&i| points[i as usize]).collect();
    let m = num_seeds.min(candidates.len());
    let picked = farthest_point_sampling(&cand_points, m)?;
    let distinct = picked.len();
    let indices = (0..num_seeds).map(|j| candidates[picked[j % distinct] as usize]).collect();
    Ok(Seeds { indices, distinct })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thresholds_then_pads_by_repetition() {
        let points: Vec<Point> = (0..10).map(|i| [i as f32, 0.0, 0.0]).collect();
        let scores = [0.0, 0.5, 0.05, 0.9, 0.11, 0.0, 0.0, 0.2, 0.0, 0.1];
        let s = sample_seeds(&points, &scores, 0.1, 6).unwrap();
        assert_eq!(s.distinct, 4);
        assert_eq!(s.indices.len(), 6);
        // FPS starts at the first candidate (1), then the farthest (7), then the rest.
        assert_eq!(s.indices[0], 1);
        assert_eq!(s.indices[1], 7);
        let mut first: Vec<u32> = s.indices[..4].to_vec();
        first.sort();
        assert_eq!(first, vec![1, 3, 4, 7]);
        assert_eq!(&s.indices[4..], &s.indices[..2]);
        let none = sample_seeds(&points, &[0.0; 10], 0.1, 6).unwrap();
        assert!(none.indices.is_empty());
    }
}
