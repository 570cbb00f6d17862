//! Euclidean clustering of points into instances: connected components of the graph linking
//! points at most `tolerance_m` apart (PCL's `EuclideanClusterExtraction`), used by the
//! switching strategy to vote per object.

use serde::{Deserialize, Serialize};

use crate::Point;
use crate::coords::{CoordHashMap, pack};
use crate::error::{GeometryError, Result, check_finite, check_positive};

/// Clustering settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ClusterConfig {
    /// Points at most this far apart (metres) belong to one instance.
    pub tolerance_m: f32,
    /// Components smaller than this are noise (no label).
    pub min_points: usize,
}

/// Two voxels (2 × 5 mm) bridge the gaps of a depth-camera scan of one object.
pub const DEFAULT_CLUSTER_TOLERANCE_M: f32 = 0.01;
/// Fewer points than this is a speck, not an object worth a grasp vote.
pub const DEFAULT_MIN_CLUSTER_POINTS: usize = 20;

impl Default for ClusterConfig {
    fn default() -> Self {
        Self { tolerance_m: DEFAULT_CLUSTER_TOLERANCE_M, min_points: DEFAULT_MIN_CLUSTER_POINTS }
    }
}

/// Instances found: `labels[i]` is the instance of point `i` (`None` for noise); instance `k`
/// is `members[k]`, ascending. Instances are numbered by their lowest point index.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Clustering {
    pub labels: Vec<Option<u32>>,
    pub members: Vec<Vec<u32>>,
}

/// Largest number of grid cells along one axis: cell coordinates must pack into 16 bits.
const MAX_CELLS_PER_AXIS: f64 = 65_000.0;

/// Clusters `points`; an empty cloud gives no instance.
pub fn euclidean_clusters(points: &[Point], config: &ClusterConfig) -> Result<Clustering> {
    check_positive("tolerance_m", config.tolerance_m as f64)?;
    check_finite(points, "point cloud")?;
    if points.is_empty() {
        return Ok(Clustering { labels: Vec::new(), members: Vec::new() });
    }
    let tol = config.tolerance_m as f64;
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in points {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a] as f64);
            hi[a] = hi[a].max(p[a] as f64);
        }
    }
    if (0..3).any(|a| (hi[a] - lo[a]) / tol > MAX_CELLS_PER_AXIS) {
        return Err(GeometryError::InvalidParameter {
            name: "tolerance_m",
            value: tol,
            reason: "too small for the cloud's extent (over 65 000 cells per axis)",
        });
    }
    // Cells of edge `tol`: linked points are in the same or an adjacent cell.
    let cell_of = |p: &Point| [0, 1, 2].map(|a| ((p[a] as f64 - lo[a]) / tol).floor() as i32 + crate::coords::COORD_MIN);
    let mut order: Vec<(u64, u32)> = points.iter().enumerate().map(|(i, p)| (pack(0, cell_of(p)).unwrap_or_default(), i as u32)).collect();
    order.sort_unstable();
    let mut cells = CoordHashMap::with_capacity(order.len());
    let mut starts = Vec::new();
    for (n, &(key, _)) in order.iter().enumerate() {
        if n == 0 || order[n - 1].0 != key {
            cells.insert_if_absent(key, starts.len() as u32);
            starts.push(n);
        }
    }
    starts.push(order.len());

    let tol_sq = config.tolerance_m * config.tolerance_m;
    let mut forest = DisjointSets::new(points.len());
    for (i, p) in points.iter().enumerate() {
        let c = cell_of(p);
        for dz in -1..=1 {
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let Some(key) = pack(0, [c[0] + dx, c[1] + dy, c[2] + dz]) else {
                        continue;
                    };
                    let Some(cell) = cells.get(key) else { continue };
                    for &(_, j) in &order[starts[cell as usize]..starts[cell as usize + 1]] {
                        // Each pair once, from its lower index.
                        if (j as usize) > i && dist_sq(p, &points[j as usize]) <= tol_sq {
                            forest.union(i, j as usize);
                        }
                    }
                }
            }
        }
    }
    Ok(label_components(&mut forest, config.min_points))
}

fn dist_sq(a: &Point, b: &Point) -> f32 {
    let (dx, dy, dz) = (a[0] - b[0], a[1] - b[1], a[2] - b[2]);
    dx * dx + dy * dy + dz * dz
}

fn label_components(forest: &mut DisjointSets, min_points: usize) -> Clustering {
    let n = forest.parent.len();
    let mut by_root: Vec<Option<u32>> = vec![None; n];
    let mut members: Vec<Vec<u32>> = Vec::new();
    // Visiting points in index order numbers components by their lowest index.
    for i in 0..n {
        let r = forest.find(i);
        let k = *by_root[r].get_or_insert_with(|| {
            members.push(Vec::new());
            (members.len() - 1) as u32
        });
        members[k as usize].push(i as u32);
    }
    let mut relabel = vec![None; members.len()];
    let mut kept = Vec::new();
    for (k, m) in members.into_iter().enumerate() {
        if m.len() >= min_points.max(1) {
            relabel[k] = Some(kept.len() as u32);
            kept.push(m);
        }
    }
    let labels = (0..n).map(|i| by_root[forest.find(i)].and_then(|k| relabel[k as usize])).collect();
    Clustering { labels, members: kept }
}

/// Union-find with path halving and union by size.
struct DisjointSets {
    parent: Vec<usize>,
    size: Vec<u32>,
}

impl DisjointSets {
    fn new(n: usize) -> Self {
        Self { parent: (0..n).collect(), size: vec![1; n] }
    }

    fn find(&mut self, mut x: usize) -> usize {
        while self.parent[x] != x {
            self.parent[x] = self.parent[self.parent[x]];
            x = self.parent[x];
        }
        x
    }

    fn union(&mut self, a: usize, b: usize) {
        let (mut a, mut b) = (self.find(a), self.find(b));
        if a == b {
            return;
        }
        if self.size[a] < self.size[b] {
            std::mem::swap(&mut a, &mut b);
        }
        self.parent[b] = a;
        self.size[a] += self.size[b];
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn brute_force(points: &[Point], config: &ClusterConfig) -> Clustering {
        let mut forest = DisjointSets::new(points.len());
        for i in 0..points.len() {
            for j in i + 1..points.len() {
                if dist_sq(&points[i], &points[j]) <= config.tolerance_m * config.tolerance_m {
                    forest.union(i, j);
                }
            }
        }
        label_components(&mut forest, config.min_points)
    }

    #[test]
    fn two_boxes_and_a_speck() {
        let mut pts = Vec::new();
        for i in 0..30 {
            pts.push([i as f32 * 0.005, 0.0, 0.5]);
            pts.push([0.5 + i as f32 * 0.005, 0.0, 0.5]);
        }
        pts.push([0.3, 0.3, 0.5]);
        let c = euclidean_clusters(&pts, &ClusterConfig::default()).unwrap();
        assert_eq!(c.members.len(), 2);
        assert_eq!(c.labels[0], Some(0));
        assert_eq!(c.labels[1], Some(1));
        assert_eq!(*c.labels.last().unwrap(), None);
        assert_eq!(c.members[0].len(), 30);
    }

    #[test]
    fn bad_input() {
        assert!(euclidean_clusters(&[[0.0; 3]], &ClusterConfig { tolerance_m: 0.0, ..Default::default() }).is_err());
        assert!(euclidean_clusters(&[[f32::NAN; 3]], &ClusterConfig::default()).is_err());
        assert!(euclidean_clusters(&[[0.0; 3], [1000.0, 0.0, 0.0]], &ClusterConfig { tolerance_m: 1e-4, ..Default::default() }).is_err());
        assert!(euclidean_clusters(&[], &ClusterConfig::default()).unwrap().members.is_empty());
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn equals_brute_force(pts in proptest::collection::vec(prop::array::uniform3(-0.1f32..0.1), 1..300), tol in 0.005f32..0.04, min in 1usize..5) {
            let config = ClusterConfig { tolerance_m: tol, min_points: min };
            prop_assert_eq!(euclidean_clusters(&pts, &config).unwrap(), brute_force(&pts, &config));
        }
    }
}
