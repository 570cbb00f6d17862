//! Surface normals by PCA of a neighbourhood: the eigenvector of the smallest eigenvalue of the
//! neighbours' covariance, oriented towards a viewpoint (the camera), as Open3D's
//! `estimate_normals` + `orient_normals_towards_camera_location`.
//!
//! The covariance is accumulated in f64 relative to the query point (no catastrophic
//! cancellation far from the origin) and decomposed in closed form, with nalgebra's iterative
//! solver as the fallback where the closed form is ill-conditioned. Degenerate neighbourhoods
//! (too few points, collinear or coincident points) are flagged, never a panic or a NaN.

use std::num::NonZeroUsize;

use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::Point;
use crate::error::{GeometryError, Result, check_cloud, check_finite, check_positive};
use crate::grid::RadiusGrid;
use crate::neighbors::KdTree;

/// How each query's neighbourhood is gathered.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum NeighbourhoodSearch {
    /// Every point within `radius_m` (Open3D `KDTreeSearchParamRadius`): the accurate choice.
    Radius { radius_m: f32 },
    /// The `k` nearest points (Open3D `KDTreeSearchParamKNN`).
    Knn { k: usize },
    /// The `max_nn` nearest points within `radius_m` (Open3D `KDTreeSearchParamHybrid`).
    Hybrid { radius_m: f32, max_nn: usize },
}

/// Normal-estimation settings. Defaults follow the SuctionNet baseline of SPEC §3: radius
/// 0.015 m, camera at the origin of the cloud's frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NormalConfig {
    pub search: NeighbourhoodSearch,
    /// Fewer neighbours than this (the query included) is `TooFewNeighbours`; PCA needs 3.
    pub min_neighbours: usize,
    /// Normals are flipped to point towards this location (metres, cloud frame).
    pub viewpoint: Point,
    /// `λ_mid / λ_max` below this means the points are (nearly) collinear: no unique normal.
    pub min_planarity_ratio: f64,
}

/// SuctionNet's normal radius in metres.
pub const DEFAULT_NORMAL_RADIUS_M: f32 = 0.015;
/// PCA needs three non-collinear points.
pub const MIN_PCA_NEIGHBOURS: usize = 3;
/// A line of points 1 mm thick and 3 cm long has λ_mid/λ_max ≈ 1e-3.
pub const DEFAULT_MIN_PLANARITY_RATIO: f64 = 1.0e-3;

impl Default for NormalConfig {
    fn default() -> Self {
        Self {
            search: NeighbourhoodSearch::Radius { radius_m: DEFAULT_NORMAL_RADIUS_M },
            min_neighbours: MIN_PCA_NEIGHBOURS,
            viewpoint: [0.0; 3],
            min_planarity_ratio: DEFAULT_MIN_PLANARITY_RATIO,
        }
    }
}

/// Whether a normal could be estimated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum NormalQuality {
    /// A well-defined PCA normal.
    Good,
    /// Fewer neighbours than `min_neighbours`; the normal points at the viewpoint.
    TooFewNeighbours,
    /// Collinear or coincident neighbours; the normal points at the viewpoint.
    Degenerate,
}

/// A normal estimate at one query point.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NormalEstimate {
    /// Unit normal, oriented towards the viewpoint.
    pub normal: Point,
    /// Surface variation `λ_min / (λ_0 + λ_1 + λ_2)`, 0 on a perfect plane (0 when not `Good`).
    pub curvature: f32,
    /// Number of neighbours used, the query point included when it is in the cloud.
    pub neighbours: u32,
    pub quality: NormalQuality,
}

impl NormalConfig {
    fn validate(&self) -> Result<()> {
        match self.search {
            NeighbourhoodSearch::Radius { radius_m } => check_positive("radius_m", radius_m as f64)?,
            NeighbourhoodSearch::Knn { k } => check_nonzero("k", k)?,
            NeighbourhoodSearch::Hybrid { radius_m, max_nn } => {
                check_positive("radius_m", radius_m as f64)?;
                check_nonzero("max_nn", max_nn)?;
            }
        }
        check_finite(std::slice::from_ref(&self.viewpoint), "viewpoint")?;
        if !(self.min_planarity_ratio.is_finite() && (0.0..1.0).contains(&self.min_planarity_ratio)) {
            return Err(GeometryError::InvalidParameter {
                name: "min_planarity_ratio",
                value: self.min_planarity_ratio,
                reason: "must be in [0, 1)",
            });
        }
        Ok(())
    }
}

fn check_nonzero(name: &'static str, v: usize) -> Result<()> {
    if v == 0 { Err(GeometryError::InvalidCount { name, value: v, reason: "must be ≥ 1" }) } else { Ok(()) }
}

/// Normals of every point of `cloud`; `tree` must index `cloud` (radius searches use a grid
/// built here instead; the tree serves the kNN and hybrid searches).
pub fn estimate_normals(cloud: &[Point], tree: &KdTree, config: &NormalConfig) -> Result<Vec<NormalEstimate>> {
    estimate_normals_at(cloud, tree, cloud, config)
}

/// Normals at arbitrary query positions (e.g. the 1024 vacuum seeds) from the neighbours in
/// `cloud`; `tree` must index `cloud`.
pub fn estimate_normals_at(cloud: &[Point], tree: &KdTree, queries: &[Point], config: &NormalConfig) -> Result<Vec<NormalEstimate>> {
    config.validate()?;
    check_cloud(cloud, "cloud")?;
    check_finite(queries, "queries")?;
    if tree.len() != cloud.len() {
        return Err(GeometryError::LengthMismatch { what: "kd-tree", expected: cloud.len(), actual: tree.len() });
    }
    // Same-radius queries run on a uniform grid (several times faster than the tree here).
    let grid = match config.search {
        NeighbourhoodSearch::Radius { radius_m } => Some(RadiusGrid::new(cloud, radius_m)?),
        _ => None,
    };
    Ok(queries
        .par_iter()
        .map(|q| {
            let mut acc = Covariance::new(*q);
            match config.search {
                NeighbourhoodSearch::Radius { .. } => {
                    if let Some(grid) = &grid {
                        grid.visit(q, |_, p, _| acc.add(&p));
                    }
                }
                NeighbourhoodSearch::Knn { k } => {
                    // Validated non-zero above.
                    let k = NonZeroUsize::new(k).unwrap_or(NonZeroUsize::MIN);
                    for n in tree.knn_within_unchecked(q, k, f32::INFINITY) {
                        acc.add(&cloud[n.index as usize]);
                    }
                }
                NeighbourhoodSearch::Hybrid { radius_m, max_nn } => {
                    let k = NonZeroUsize::new(max_nn).unwrap_or(NonZeroUsize::MIN);
                    for n in tree.knn_within_unchecked(q, k, radius_m) {
                        acc.add(&cloud[n.index as usize]);
                    }
                }
            }
            acc.estimate(config)
        })
        .collect())
}

/// Running sums of neighbour offsets from the query point, in f64.
struct Covariance {
    origin: [f64; 3],
    n: u32,
    sum: [f64; 3],
    /// xx, xy, xz, yy, yz, zz.
    sum_sq: [f64; 6],
}

impl Covariance {
    fn new(origin: Point) -> Self {
        Self { origin: origin.map(f64::from), n: 0, sum: [0.0; 3], sum_sq: [0.0; 6] }
    }

    #[inline]
    fn add(&mut self, p: &Point) {
        let d = [0, 1, 2].map(|a| p[a] as f64 - self.origin[a]);
        self.n += 1;
        for (s, v) in self.sum.iter_mut().zip(d) {
            *s += v;
        }
        self.sum_sq[0] += d[0] * d[0];
        self.sum_sq[1] += d[0] * d[1];
        self.sum_sq[2] += d[0] * d[2];
        self.sum_sq[3] += d[1] * d[1];
        self.sum_sq[4] += d[1] * d[2];
        self.sum_sq[5] += d[2] * d[2];
    }

    fn matrix(&self) -> Matrix3<f64> {
        let n = self.n as f64;
        let m = self.sum.map(|s| s / n);
        let c = |k: usize, a: usize, b: usize| self.sum_sq[k] / n - m[a] * m[b];
        let (xx, xy, xz, yy, yz, zz) = (c(0, 0, 0), c(1, 0, 1), c(2, 0, 2), c(3, 1, 1), c(4, 1, 2), c(5, 2, 2));
        Matrix3::new(xx, xy, xz, xy, yy, yz, xz, yz, zz)
    }

    fn estimate(&self, config: &NormalConfig) -> NormalEstimate {
        let towards_view = {
            let v = Vector3::from(config.viewpoint.map(f64::from)) - Vector3::from(self.origin);
            let norm = v.norm();
            // A query at the viewpoint itself has no "towards": fall back to facing the camera axis.
            if norm > 0.0 { v / norm } else { -Vector3::z() }
        };
        let fallback = |quality| NormalEstimate { normal: to_point(&towards_view), curvature: 0.0, neighbours: self.n, quality };
        if (self.n as usize) < config.min_neighbours.max(MIN_PCA_NEIGHBOURS) {
            return fallback(NormalQuality::TooFewNeighbours);
        }
        let Some((eigenvalues, normal)) = smallest_eigenvector(&self.matrix()) else {
            return fallback(NormalQuality::Degenerate);
        };
        let [l0, l1, l2] = eigenvalues;
        if l2.is_nan() || l2 <= 0.0 || l1 < config.min_planarity_ratio * l2 {
            return fallback(NormalQuality::Degenerate);
        }
        let oriented = if normal.dot(&towards_view) < 0.0 { -normal } else { normal };
        NormalEstimate {
            normal: to_point(&oriented),
            curvature: (l0.max(0.0) / (l0.max(0.0) + l1 + l2)) as f32,
            neighbours: self.n,
            quality: NormalQuality::Good,
        }
    }
}

fn to_point(v: &Vector3<f64>) -> Point {
    [v.x as f32, v.y as f32, v.z as f32]
}

/// Below this, a cross product of two rows of `A − λI` is too short to trust (relative to the
/// squared row scale); the iterative solver takes over.
const CROSS_PRODUCT_RELATIVE_FLOOR: f64 = 1.0e-12;

/// Ascending eigenvalues and the unit eigenvector of the smallest one of a symmetric PSD
/// matrix; `None` when the matrix is zero or non-finite.
pub(crate) fn smallest_eigenvector(a: &Matrix3<f64>) -> Option<([f64; 3], Vector3<f64>)> {
    let scale = a.amax();
    if !(scale.is_finite() && scale > 0.0) {
        return None;
    }
    // Scaling keeps the closed form far from overflow and underflow.
    let m = a / scale;
    let q = m.trace() / 3.0;
    let p1 = m[(0, 1)].powi(2) + m[(0, 2)].powi(2) + m[(1, 2)].powi(2);
    let p2 = (m[(0, 0)] - q).powi(2) + (m[(1, 1)] - q).powi(2) + (m[(2, 2)] - q).powi(2) + 2.0 * p1;
    if p2 <= 0.0 {
        // Isotropic: every direction is an eigenvector, no normal.
        return None;
    }
    let p = (p2 / 6.0).sqrt();
    let b = (m - Matrix3::identity() * q) / p;
    let r = (b.determinant() / 2.0).clamp(-1.0, 1.0);
    let phi = r.acos() / 3.0;
    let l_max = q + 2.0 * p * phi.cos();
    let l_min = q + 2.0 * p * (phi + 2.0 * std::f64::consts::PI / 3.0).cos();
    let l_mid = 3.0 * q - l_max - l_min;

    let shifted = m - Matrix3::identity() * l_min;
    let rows = [shifted.row(0).transpose(), shifted.row(1).transpose(), shifted.row(2).transpose()];
    let candidates = [rows[0].cross(&rows[1]), rows[0].cross(&rows[2]), rows[1].cross(&rows[2])];
    let best = candidates.iter().max_by(|x, y| x.norm_squared().total_cmp(&y.norm_squared())).copied().unwrap_or_else(Vector3::zeros);
    let row_scale = rows.iter().map(|r| r.norm_squared()).fold(0.0, f64::max);
    let values = [l_min * scale, l_mid * scale, l_max * scale];
    // The cross-product vector is exact only if l_min is well separated from l_mid.
    if best.norm_squared() > CROSS_PRODUCT_RELATIVE_FLOOR * row_scale * row_scale && l_mid - l_min > 1e-6 * (l_max - l_min) {
        return Some((values, best.normalize()));
    }
    let eig = SymmetricEigen::new(m);
    let (i_min, _) = eig.eigenvalues.argmin();
    let mut sorted = [eig.eigenvalues[0], eig.eigenvalues[1], eig.eigenvalues[2]].map(|v| v * scale);
    sorted.sort_by(f64::total_cmp);
    Some((sorted, eig.eigenvectors.column(i_min).normalize()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;
    use proptest::prelude::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    fn angle_deg(a: &Point, b: &Vector3<f64>) -> f64 {
        let a = Vector3::from(a.map(f64::from));
        a.dot(b).clamp(-1.0, 1.0).acos().to_degrees()
    }

    fn mean_error(est: &[NormalEstimate], truth: &[Vector3<f64>]) -> f64 {
        est.iter().zip(truth).map(|(e, t)| angle_deg(&e.normal, t)).sum::<f64>() / est.len() as f64
    }

    /// Noisy samples of a tilted plane 0.5 m in front of the camera, with the true normal.
    fn plane(n: usize, noise: f64, rng: &mut ChaCha8Rng) -> (Vec<Point>, Vec<Vector3<f64>>) {
        let rot = Rotation3::from_euler_angles(0.3, -0.2, 0.1);
        let normal = rot * Vector3::new(0.0, 0.0, -1.0);
        let gauss = Normal::new(0.0, noise).unwrap_or_else(|_| Normal::new(0.0, 0.0).unwrap());
        let pts = (0..n)
            .map(|_| {
                let local = Vector3::new(rng.random_range(-0.1..0.1), rng.random_range(-0.1..0.1), gauss.sample(rng));
                let p = rot * local + Vector3::new(0.0, 0.0, 0.5);
                [p.x as f32, p.y as f32, p.z as f32]
            })
            .collect();
        (pts, vec![normal; n])
    }

    #[test]
    fn plane_sphere_cylinder_within_one_degree() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let noise = 0.0005;
        let gauss = Normal::new(0.0, noise).unwrap();
        let (plane_pts, plane_n) = plane(8000, noise, &mut rng);

        // Sphere of radius 0.1 m centred 0.5 m away; the visible cap (facing the camera).
        let centre = Vector3::new(0.0, 0.0, 0.5);
        let (mut sphere_pts, mut sphere_n) = (Vec::new(), Vec::new());
        while sphere_pts.len() < 8000 {
            let d = Vector3::new(gauss.sample(&mut rng) * 1e3, gauss.sample(&mut rng) * 1e3, gauss.sample(&mut rng) * 1e3).normalize();
            if d.z > -0.3 {
                continue;
            }
            let p = centre + d * (0.1 + gauss.sample(&mut rng));
            sphere_pts.push([p.x as f32, p.y as f32, p.z as f32]);
            sphere_n.push(d);
        }

        // Cylinder of radius 0.08 m along y; the half facing the camera.
        let (mut cyl_pts, mut cyl_n) = (Vec::new(), Vec::new());
        while cyl_pts.len() < 8000 {
            let theta: f64 = rng.random_range(-1.2..1.2);
            let d = Vector3::new(theta.sin(), 0.0, -theta.cos());
            let p = centre + d * (0.08 + gauss.sample(&mut rng)) + Vector3::new(0.0, rng.random_range(-0.1..0.1), 0.0);
            cyl_pts.push([p.x as f32, p.y as f32, p.z as f32]);
            cyl_n.push(d);
        }

        let config = NormalConfig { search: NeighbourhoodSearch::Radius { radius_m: 0.015 }, ..Default::default() };
        for (name, pts, truth) in [("plane", plane_pts, plane_n), ("sphere", sphere_pts, sphere_n), ("cylinder", cyl_pts, cyl_n)] {
            let tree = KdTree::new(&pts).unwrap();
            let est = estimate_normals(&pts, &tree, &config).unwrap();
            assert!(est.iter().all(|e| e.quality == NormalQuality::Good), "{name}");
            let err = mean_error(&est, &truth);
            assert!(err < 1.0, "{name}: mean error {err}°");
            // Orientation: every normal faces the camera at the origin.
            assert!(est.iter().zip(&pts).all(|(e, p)| (0..3).map(|a| e.normal[a] * -p[a]).sum::<f32>() > 0.0), "{name}");
        }
    }

    #[test]
    fn query_subset_equals_full_estimate() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (pts, _) = plane(2000, 0.001, &mut rng);
        let tree = KdTree::new(&pts).unwrap();
        let config = NormalConfig::default();
        let full = estimate_normals(&pts, &tree, &config).unwrap();
        let queries: Vec<Point> = pts.iter().step_by(97).copied().collect();
        let subset = estimate_normals_at(&pts, &tree, &queries, &config).unwrap();
        for (i, s) in subset.iter().enumerate() {
            assert_eq!(*s, full[i * 97]);
        }
        for search in [NeighbourhoodSearch::Knn { k: 30 }, NeighbourhoodSearch::Hybrid { radius_m: 0.015, max_nn: 30 }] {
            let est = estimate_normals_at(&pts, &tree, &queries, &NormalConfig { search, ..config }).unwrap();
            assert!(est.iter().all(|e| e.quality == NormalQuality::Good && e.neighbours <= 30));
        }
    }

    #[test]
    fn degenerate_neighbourhoods_are_flagged() {
        let config = NormalConfig { search: NeighbourhoodSearch::Radius { radius_m: 0.05 }, ..Default::default() };
        // Two points: too few.
        let two = [[0.0, 0.0, 1.0], [0.01, 0.0, 1.0]];
        let tree = KdTree::new(&two).unwrap();
        let est = estimate_normals(&two, &tree, &config).unwrap();
        assert!(est.iter().all(|e| e.quality == NormalQuality::TooFewNeighbours));
        assert!((est[0].normal[2] + 1.0).abs() < 1e-6, "falls back to facing the camera");
        // Collinear and coincident points: no unique normal.
        let line: Vec<Point> = (0..20).map(|i| [i as f32 * 0.001, 0.0, 1.0]).collect();
        let same = vec![[0.2, 0.1, 1.0]; 10];
        for pts in [line, same] {
            let tree = KdTree::new(&pts).unwrap();
            let est = estimate_normals(&pts, &tree, &config).unwrap();
            assert!(est.iter().all(|e| e.quality == NormalQuality::Degenerate && e.normal.iter().all(|v| v.is_finite())));
        }
    }

    #[test]
    fn bad_config_is_an_error() {
        let pts = [[0.0; 3]];
        let tree = KdTree::new(&pts).unwrap();
        for search in [
            NeighbourhoodSearch::Radius { radius_m: 0.0 },
            NeighbourhoodSearch::Knn { k: 0 },
            NeighbourhoodSearch::Hybrid { radius_m: f32::NAN, max_nn: 3 },
        ] {
            assert!(estimate_normals(&pts, &tree, &NormalConfig { search, ..Default::default() }).is_err());
        }
        let other = KdTree::new(&[[0.0; 3], [1.0; 3]]).unwrap();
        assert!(estimate_normals(&pts, &other, &NormalConfig::default()).is_err());
        assert!(estimate_normals_at(&pts, &tree, &[[f32::NAN; 3]], &NormalConfig::default()).is_err());
    }

    proptest! {
        #[test]
        fn closed_form_matches_iterative(
            axes in prop::array::uniform3(-3.0f64..3.0),
            values in prop::array::uniform3(0.0f64..1.0),
            spread in 1.0e-4f64..1.0,
        ) {
            // Random PSD matrix with a well-separated smallest eigenvalue.
            let rot = Rotation3::from_euler_angles(axes[0], axes[1], axes[2]);
            let mut v = values;
            v.sort_by(f64::total_cmp);
            let diag = Vector3::new(v[0] * spread * 0.1, v[1] + 0.1, v[2] + 0.2);
            let a = rot.matrix() * Matrix3::from_diagonal(&diag) * rot.matrix().transpose();
            let (values, vec) = smallest_eigenvector(&a).unwrap();
            let expect = rot.matrix().column(0).into_owned();
            prop_assert!(vec.dot(&expect).abs() > 1.0 - 1e-9);
            prop_assert!((values[0] - diag.x).abs() < 1e-9 && (values[2] - diag.z).abs() < 1e-9);
            // Residual ‖A v − λ v‖ is tiny.
            prop_assert!((a * vec - vec * values[0]).norm() < 1e-9);
        }
    }
}
