//! Exact greedy farthest point sampling with pointnet2's semantics: the first sample is index 0,
//! each next sample maximises the squared distance to the samples chosen so far
//! (`d_i = min(d_i, |p_i − p_last|²)`, f32, starting at +∞), ties going to the lowest index.
//!
//! pointnet2's CUDA kernel also skips points with `|p|² ≤ 1e-3`; that quirk is not reproduced.
//!
//! The cloud is split into small spatial blocks (a median kd-split). A block whose bounding box
//! lies farther from the newest sample than the block's largest current distance cannot change,
//! so after the first few samples most blocks are skipped; the rest are updated with a
//! vectorisable loop. The result equals the plain O(N·M) greedy exactly.

use rayon::prelude::*;

use crate::Point;
use crate::error::{GeometryError, Result, check_cloud};

/// Largest number of points per block: small enough for tight boxes, large enough that the
/// per-block bound check is cheap next to the update it saves.
const BLOCK_SIZE: usize = 64;
/// Lanes of the manual max reduction; eight f32 fill one AVX register, two SSE registers.
const LANES: usize = 8;
/// Relative safety margin on the box lower bound so f32 rounding never skips a block that the
/// exact greedy would update.
const BOUND_MARGIN: f32 = 1.0e-5;

struct Block {
    start: usize,
    end: usize,
    lo: [f32; 3],
    hi: [f32; 3],
    max_dist: f32,
}

/// Indices of `num_samples` points chosen by farthest point sampling, in selection order.
pub fn farthest_point_sampling(points: &[Point], num_samples: usize) -> Result<Vec<u32>> {
    check_cloud(points, "point cloud")?;
    if num_samples == 0 || num_samples > points.len() {
        return Err(GeometryError::InvalidCount { name: "num_samples", value: num_samples, reason: "must be in 1..=number of points" });
    }
    if points.len() > u32::MAX as usize {
        return Err(GeometryError::InvalidCount { name: "points", value: points.len(), reason: "at most u32::MAX points" });
    }
    Ok(BlockedSampler::new(points).run(points, num_samples))
}

/// Farthest point sampling of several clouds in parallel (one task per cloud).
pub fn farthest_point_sampling_batch(clouds: &[&[Point]], num_samples: usize) -> Result<Vec<Vec<u32>>> {
    clouds.par_iter().map(|c| farthest_point_sampling(c, num_samples)).collect()
}

struct BlockedSampler {
    xs: Vec<f32>,
    ys: Vec<f32>,
    zs: Vec<f32>,
    original: Vec<u32>,
    dist: Vec<f32>,
    blocks: Vec<Block>,
}

impl BlockedSampler {
    fn new(points: &[Point]) -> Self {
        let mut order: Vec<u32> = (0..points.len() as u32).collect();
        let mut ranges = Vec::new();
        split(points, &mut order, 0, &mut ranges);
        let pick = |axis: usize| order.iter().map(|&i| points[i as usize][axis]).collect::<Vec<f32>>();
        let (xs, ys, zs) = (pick(0), pick(1), pick(2));
        let blocks = ranges
            .into_iter()
            .map(|(start, end)| {
                let mut lo = [f32::INFINITY; 3];
                let mut hi = [f32::NEG_INFINITY; 3];
                for i in start..end {
                    for (a, v) in [xs[i], ys[i], zs[i]].into_iter().enumerate() {
                        lo[a] = lo[a].min(v);
                        hi[a] = hi[a].max(v);
                    }
                }
                Block { start, end, lo, hi, max_dist: f32::INFINITY }
            })
            .collect();
        Self { dist: vec![f32::INFINITY; points.len()], xs, ys, zs, original: order, blocks }
    }

    fn run(mut self, points: &[Point], num_samples: usize) -> Vec<u32> {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above), the only requirement of
            // `run_avx2`; the code is the same as `run_portable`, compiled for wider vectors.
            return unsafe { self.run_avx2(points, num_samples) };
        }
        self.run_portable(points, num_samples)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn run_avx2(&mut self, points: &[Point], num_samples: usize) -> Vec<u32> {
        self.run_portable(points, num_samples)
    }

    /// The sampler loop; inlined into each instruction-set variant. No FMA is enabled, so
    /// distances round exactly as in the reference greedy.
    #[inline(always)]
    fn run_portable(&mut self, points: &[Point], num_samples: usize) -> Vec<u32> {
        let mut out = Vec::with_capacity(num_samples);
        let mut last = 0u32;
        out.push(last);
        while out.len() < num_samples {
            let p = points[last as usize];
            for b in 0..self.blocks.len() {
                let block = &self.blocks[b];
                if box_distance_sq(&block.lo, &block.hi, &p) * (1.0 - BOUND_MARGIN) > block.max_dist {
                    continue;
                }
                let (s, e) = (block.start, block.end);
                let max = update_block(&self.xs[s..e], &self.ys[s..e], &self.zs[s..e], &mut self.dist[s..e], p);
                self.blocks[b].max_dist = max;
            }
            last = self.argmax();
            out.push(last);
        }
        out
    }

    /// Original index of the point with the largest distance, lowest original index on ties.
    fn argmax(&self) -> u32 {
        let best = self.blocks.iter().map(|b| b.max_dist).fold(f32::NEG_INFINITY, f32::max);
        let mut winner = u32::MAX;
        for block in self.blocks.iter().filter(|b| b.max_dist == best) {
            for i in block.start..block.end {
                if self.dist[i] == best && self.original[i] < winner {
                    winner = self.original[i];
                }
            }
        }
        winner
    }
}

/// Recursive median split on the widest axis until blocks hold at most `BLOCK_SIZE` points.
fn split(points: &[Point], order: &mut [u32], offset: usize, ranges: &mut Vec<(usize, usize)>) {
    if order.len() <= BLOCK_SIZE {
        ranges.push((offset, offset + order.len()));
        return;
    }
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for &i in order.iter() {
        for a in 0..3 {
            lo[a] = lo[a].min(points[i as usize][a]);
            hi[a] = hi[a].max(points[i as usize][a]);
        }
    }
    let axis = (0..3).max_by(|&a, &b| (hi[a] - lo[a]).total_cmp(&(hi[b] - lo[b]))).unwrap_or(0);
    let mid = order.len() / 2;
    order.select_nth_unstable_by(mid, |&a, &b| points[a as usize][axis].total_cmp(&points[b as usize][axis]));
    let (left, right) = order.split_at_mut(mid);
    split(points, left, offset, ranges);
    split(points, right, offset + mid, ranges);
}

#[inline(always)]
fn box_distance_sq(lo: &[f32; 3], hi: &[f32; 3], p: &Point) -> f32 {
    let mut d = 0.0;
    for a in 0..3 {
        let excess = (lo[a] - p[a]).max(0.0).max(p[a] - hi[a]);
        d += excess * excess;
    }
    d
}

/// `dist = min(dist, |x − p|²)` over one block; returns the block's new largest distance.
// Indexed lane loops are what the auto-vectoriser turns into packed min/max.
#[allow(clippy::needless_range_loop)]
#[inline(always)]
fn update_block(xs: &[f32], ys: &[f32], zs: &[f32], dist: &mut [f32], p: Point) -> f32 {
    let mut lanes = [f32::NEG_INFINITY; LANES];
    let n = dist.len();
    let full = n - n % LANES;
    for c in (0..full).step_by(LANES) {
        for l in 0..LANES {
            let i = c + l;
            let d = sq_dist(xs[i], ys[i], zs[i], p);
            let m = if d < dist[i] { d } else { dist[i] };
            dist[i] = m;
            lanes[l] = if m > lanes[l] { m } else { lanes[l] };
        }
    }
    for i in full..n {
        let d = sq_dist(xs[i], ys[i], zs[i], p);
        let m = if d < dist[i] { d } else { dist[i] };
        dist[i] = m;
        lanes[0] = if m > lanes[0] { m } else { lanes[0] };
    }
    lanes.into_iter().fold(f32::NEG_INFINITY, f32::max)
}

/// Squared distance in one fixed evaluation order, shared with the reference greedy.
#[inline(always)]
fn sq_dist(x: f32, y: f32, z: f32, p: Point) -> f32 {
    let (dx, dy, dz) = (x - p[0], y - p[1], z - p[2]);
    dx * dx + dy * dy + dz * dz
}

/// Plain O(N·M) greedy, the reference the blocked sampler must equal.
#[cfg(test)]
pub(crate) fn brute_force_fps(points: &[Point], m: usize) -> Vec<u32> {
    let mut dist = vec![f32::INFINITY; points.len()];
    let mut out = vec![0u32];
    while out.len() < m {
        let p = points[*out.last().unwrap_or(&0) as usize];
        let mut best = (f32::NEG_INFINITY, 0u32);
        for (i, q) in points.iter().enumerate() {
            dist[i] = dist[i].min(sq_dist(q[0], q[1], q[2], p));
            if dist[i] > best.0 {
                best = (dist[i], i as u32);
            }
        }
        out.push(best.1);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn hand_computed_line() {
        let pts = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [3.0, 0.0, 0.0], [10.0, 0.0, 0.0]];
        // 0 → 10 (farthest), then 3 (dist 3 vs 1 from {0, 10}): 3 is 3 from 0, 7 from 10.
        assert_eq!(farthest_point_sampling(&pts, 3).unwrap(), vec![0, 3, 2]);
        assert_eq!(farthest_point_sampling(&pts, 4).unwrap(), vec![0, 3, 2, 1]);
    }

    #[test]
    fn ties_go_to_lowest_index() {
        let pts = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        assert_eq!(farthest_point_sampling(&pts, 2).unwrap(), vec![0, 1]);
    }

    #[test]
    fn equals_brute_force_on_a_large_random_cloud() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let pts: Vec<Point> = (0..3000).map(|_| [rng.random(), rng.random::<f32>() * 0.5, rng.random::<f32>() * 0.1]).collect();
        assert_eq!(farthest_point_sampling(&pts, 256).unwrap(), brute_force_fps(&pts, 256));
    }

    #[test]
    fn bad_input_is_an_error() {
        assert!(farthest_point_sampling(&[], 1).is_err());
        assert!(farthest_point_sampling(&[[0.0; 3]], 0).is_err());
        assert!(farthest_point_sampling(&[[0.0; 3]], 2).is_err());
        assert!(farthest_point_sampling(&[[f32::NAN, 0.0, 0.0]], 1).is_err());
    }

    #[test]
    fn batch_matches_single() {
        let a: Vec<Point> = (0..100).map(|i| [i as f32, (i * i % 7) as f32, 0.0]).collect();
        let b: Vec<Point> = (0..50).map(|i| [0.0, i as f32, (i % 3) as f32]).collect();
        let batch = farthest_point_sampling_batch(&[&a, &b], 10).unwrap();
        assert_eq!(batch[0], farthest_point_sampling(&a, 10).unwrap());
        assert_eq!(batch[1], farthest_point_sampling(&b, 10).unwrap());
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn equals_brute_force(pts in proptest::collection::vec(prop::array::uniform3(-1.0f32..1.0), 1..400), frac in 0.0f64..1.0) {
            let m = ((pts.len() as f64 * frac) as usize).max(1);
            prop_assert_eq!(farthest_point_sampling(&pts, m).unwrap(), brute_force_fps(&pts, m));
        }

        #[test]
        fn equals_brute_force_with_duplicates(pts in proptest::collection::vec(prop::array::uniform3(0i8..4), 1..300)) {
            // Coarse integer grids force many exact distance ties.
            let pts: Vec<Point> = pts.iter().map(|p| p.map(|c| c as f32)).collect();
            let m = pts.len().min(40);
            prop_assert_eq!(farthest_point_sampling(&pts, m).unwrap(), brute_force_fps(&pts, m));
        }
    }
}
