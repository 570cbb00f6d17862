//! Cylinder query and grouping of GSNet's grasp crop (SPEC §3): for each seed `c` with frame
//! `R` (columns = frame axes, x along the approach), the local coordinates of a point are
//! `l = Rᵀ (p − c)` and the point is inside when `l_y² + l_z² < radius²` and
//! `hmin < l_x < hmax` (strict, as pointnet2's kernel). The first `num_samples` inside points in
//! index order fill the group; a group with fewer is padded with its first member, and an empty
//! group holds index 0 with count 0 (pointnet2 leaves zeros), so callers must check counts.

use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::Point;
use crate::error::{GeometryError, Result, check_cloud, check_finite, check_positive};
use crate::neighbors::KdTree;

/// Cylinder parameters; defaults are GSNet's (radius 0.05 m, hmin −0.02 m, hmax 0.04 m, 16).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CylinderQuery {
    /// Cylinder radius around the approach axis, metres.
    pub radius_m: f32,
    /// Lower bound along the approach axis, metres (negative: behind the seed).
    pub hmin_m: f32,
    /// Upper bound along the approach axis, metres.
    pub hmax_m: f32,
    /// Points kept per group.
    pub num_samples: usize,
    /// Divide local coordinates by the radius (GSNet's `normalize_xyz`).
    pub normalize_xyz: bool,
}

impl Default for CylinderQuery {
    fn default() -> Self {
        Self { radius_m: 0.05, hmin_m: -0.02, hmax_m: 0.04, num_samples: 16, normalize_xyz: true }
    }
}

impl CylinderQuery {
    fn validate(&self) -> Result<()> {
        check_positive("radius_m", self.radius_m as f64)?;
        if !(self.hmin_m.is_finite() && self.hmax_m.is_finite() && self.hmin_m < self.hmax_m) {
            return Err(GeometryError::InvalidParameter {
                name: "hmin_m",
                value: self.hmin_m as f64,
                reason: "hmin and hmax must be finite with hmin < hmax",
            });
        }
        if self.num_samples == 0 {
            return Err(GeometryError::InvalidCount { name: "num_samples", value: 0, reason: "must be ≥ 1" });
        }
        Ok(())
    }

    /// Whether local coordinates `l` lie inside the cylinder.
    #[inline]
    fn contains(&self, l: &Vector3<f32>) -> bool {
        l.y * l.y + l.z * l.z < self.radius_m * self.radius_m && l.x > self.hmin_m && l.x < self.hmax_m
    }
}

/// Groups of a cylinder query, `num_samples` slots per seed, row-major by seed.
#[derive(Debug, Clone, PartialEq)]
pub struct CylinderGroups {
    pub num_samples: usize,
    /// Point index of each slot.
    pub indices: Vec<u32>,
    /// Local (approach-frame) coordinates of each slot, normalised if requested.
    pub local_xyz: Vec<Point>,
    /// Number of distinct inside points per seed (≤ `num_samples`).
    pub counts: Vec<u32>,
}

/// Runs the cylinder query of every seed against `cloud` (indexed by `tree`, built on `cloud`).
pub fn cylinder_query(
    cloud: &[Point],
    tree: &KdTree,
    centers: &[Point],
    rotations: &[Matrix3<f32>],
    query: &CylinderQuery,
) -> Result<CylinderGroups> {
    query.validate()?;
    check_cloud(cloud, "cloud")?;
    check_finite(centers, "centers")?;
    if tree.len() != cloud.len() {
        return Err(GeometryError::LengthMismatch { what: "kd-tree", expected: cloud.len(), actual: tree.len() });
    }
    if rotations.len() != centers.len() {
        return Err(GeometryError::LengthMismatch { what: "rotations", expected: centers.len(), actual: rotations.len() });
    }
    if let Some(index) = rotations.iter().position(|r| !r.iter().all(|v| v.is_finite())) {
        return Err(GeometryError::NonFinitePoint { what: "rotations", index });
    }
    // Every inside point lies within this sphere around the seed.
    let reach = query.hmin_m.abs().max(query.hmax_m.abs());
    let bound = (query.radius_m * query.radius_m + reach * reach).sqrt();
    let scale = if query.normalize_xyz { 1.0 / query.radius_m } else { 1.0 };
    let s = query.num_samples;

    let per_seed: Vec<(Vec<u32>, Vec<Point>, u32)> = centers
        .par_iter()
        .zip(rotations.par_iter())
        .map(|(c, r)| {
            let center = Vector3::from(*c);
            let rt = r.transpose();
            let mut candidates: Vec<u32> = Vec::new();
            tree.radius_visit_unchecked(c, bound, &mut |i, _| candidates.push(i));
            candidates.sort_unstable();
            let mut idx = Vec::with_capacity(s);
            let mut local = Vec::with_capacity(s);
            for i in candidates {
                let l = rt * (Vector3::from(cloud[i as usize]) - center);
                if query.contains(&l) {
                    idx.push(i);
                    local.push([l.x * scale, l.y * scale, l.z * scale]);
                    if idx.len() == s {
                        break;
                    }
                }
            }
            let count = idx.len() as u32;
            let (pad_i, pad_l) = match (idx.first(), local.first()) {
                (Some(&i), Some(&l)) => (i, l),
                _ => (0, {
                    let l = rt * (Vector3::from(cloud[0]) - center);
                    [l.x * scale, l.y * scale, l.z * scale]
                }),
            };
            idx.resize(s, pad_i);
            local.resize(s, pad_l);
            (idx, local, count)
        })
        .collect();

    let mut groups = CylinderGroups {
        num_samples: s,
        indices: Vec::with_capacity(centers.len() * s),
        local_xyz: Vec::with_capacity(centers.len() * s),
        counts: Vec::with_capacity(centers.len()),
    };
    for (i, l, c) in per_seed {
        groups.indices.extend(i);
        groups.local_xyz.extend(l);
        groups.counts.push(c);
    }
    Ok(groups)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Unit};
    use proptest::prelude::*;

    fn brute_force(cloud: &[Point], c: &Point, r: &Matrix3<f32>, q: &CylinderQuery) -> (Vec<u32>, u32) {
        let mut idx = Vec::new();
        for (i, p) in cloud.iter().enumerate() {
            let l = r.transpose() * (Vector3::from(*p) - Vector3::from(*c));
            if q.contains(&l) && idx.len() < q.num_samples {
                idx.push(i as u32);
            }
        }
        let count = idx.len() as u32;
        let pad = idx.first().copied().unwrap_or(0);
        idx.resize(q.num_samples, pad);
        (idx, count)
    }

    #[test]
    fn hand_computed_axis_aligned() {
        let cloud = [[0.0, 0.0, 0.0], [0.03, 0.0, 0.0], [0.05, 0.0, 0.0], [0.0, 0.06, 0.0], [-0.01, 0.0, 0.049]];
        let tree = KdTree::new(&cloud).unwrap();
        let q = CylinderQuery { num_samples: 4, normalize_xyz: false, ..Default::default() };
        let g = cylinder_query(&cloud, &tree, &[[0.0; 3]], &[Matrix3::identity()], &q).unwrap();
        assert_eq!(g.counts, vec![3]);
        assert_eq!(g.indices, vec![0, 1, 4, 0]);
        assert_eq!(g.local_xyz[1], [0.03, 0.0, 0.0]);
    }

    #[test]
    fn bad_input_is_an_error() {
        let cloud = [[0.0; 3]];
        let tree = KdTree::new(&cloud).unwrap();
        let q = CylinderQuery::default();
        assert!(cylinder_query(&cloud, &tree, &[[0.0; 3]], &[], &q).is_err());
        let bad = CylinderQuery { hmin_m: 0.1, ..q };
        assert!(cylinder_query(&cloud, &tree, &[[0.0; 3]], &[Matrix3::identity()], &bad).is_err());
        let nan = Matrix3::from_element(f32::NAN);
        assert!(cylinder_query(&cloud, &tree, &[[0.0; 3]], &[nan], &q).is_err());
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        #[test]
        fn equals_brute_force(
            cloud in proptest::collection::vec(prop::array::uniform3(-0.1f32..0.1), 1..300),
            seeds in proptest::collection::vec((prop::array::uniform3(-0.1f32..0.1), prop::array::uniform3(-1.0f32..1.0), -3.0f32..3.0), 1..20),
        ) {
            let q = CylinderQuery { num_samples: 8, ..Default::default() };
            let tree = KdTree::new(&cloud).unwrap();
            let centers: Vec<Point> = seeds.iter().map(|s| s.0).collect();
            let rots: Vec<Matrix3<f32>> = seeds.iter().map(|s| {
                let axis = Vector3::from(s.1);
                let axis = if axis.norm() < 1e-3 { Vector3::z() } else { axis };
                *Rotation3::from_axis_angle(&Unit::new_normalize(axis), s.2).matrix()
            }).collect();
            let g = cylinder_query(&cloud, &tree, &centers, &rots, &q).unwrap();
            for m in 0..centers.len() {
                let (idx, count) = brute_force(&cloud, &centers[m], &rots[m], &q);
                prop_assert_eq!(&g.indices[m * 8..(m + 1) * 8], &idx[..]);
                prop_assert_eq!(g.counts[m], count);
            }
        }
    }
}
