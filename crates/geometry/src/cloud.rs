//! A plain point cloud in nalgebra types, its packed little-endian wire form (SPEC §6: clouds
//! travel as packed f32 XYZ bytes), workspace crop and deterministic subsampling.

use nalgebra::{Isometry3, Point3};
use serde::{Deserialize, Serialize};

use crate::error::{GeometryError, Result};

/// Bytes of one packed XYZ f32 point.
pub const XYZ_F32_BYTES: usize = 12;

/// Points in metres.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PointCloud {
    pub points: Vec<Point3<f32>>,
}

impl PointCloud {
    /// Decodes packed little-endian f32 `x y z` triples; the length must be a multiple of 12.
    pub fn from_xyz_le_bytes(bytes: &[u8]) -> Result<Self> {
        if !bytes.len().is_multiple_of(XYZ_F32_BYTES) {
            return Err(GeometryError::Parse {
                format: "packed XYZ f32",
                reason: format!("{} bytes is not a multiple of {XYZ_F32_BYTES}", bytes.len()),
            });
        }
        let f = |b: &[u8]| f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
        let points = bytes
            .chunks_exact(XYZ_F32_BYTES)
            .map(|c| Point3::new(f(&c[0..4]), f(&c[4..8]), f(&c[8..12])))
            .collect();
        Ok(Self { points })
    }

    /// Encodes as packed little-endian f32 `x y z` triples.
    pub fn to_xyz_le_bytes(&self) -> Vec<u8> {
        self.points
            .iter()
            .flat_map(|p| [p.x, p.y, p.z])
            .flat_map(f32::to_le_bytes)
            .collect()
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether the cloud holds no point.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Removes points with a NaN or infinite coordinate; returns how many were removed.
    pub fn drop_non_finite(&mut self) -> usize {
        let before = self.points.len();
        self.points.retain(|p| p.iter().all(|c| c.is_finite()));
        before - self.points.len()
    }

    /// The points as `[f32; 3]`, the layout of the kernels in this crate.
    pub fn to_arrays(&self) -> Vec<crate::Point> {
        self.points.iter().map(|p| [p.x, p.y, p.z]).collect()
    }
}

/// Axis-aligned box in metres, bounds inclusive.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Aabb {
    pub min: Point3<f32>,
    pub max: Point3<f32>,
}

impl Aabb {
    /// Checks finite bounds with `min ≤ max` on every axis.
    pub fn validate(&self) -> Result<()> {
        crate::depth::Aabb {
            min: self.min.into(),
            max: self.max.into(),
        }
        .validate()
    }

    /// Whether `p` lies inside (bounds included; NaN is outside).
    pub fn contains(&self, p: &Point3<f32>) -> bool {
        (0..3).all(|a| p[a] >= self.min[a] && p[a] <= self.max[a])
    }
}

/// Indices of the points inside `bbox`, ascending; with a transform, each point is first mapped
/// into the box's frame (e.g. camera → robot base). Non-finite points are never inside.
pub fn crop_indices(
    points: &[Point3<f32>],
    bbox: &Aabb,
    points_to_box_frame: Option<&Isometry3<f32>>,
) -> Vec<u32> {
    points
        .iter()
        .enumerate()
        .filter(|(_, p)| match points_to_box_frame {
            Some(t) => bbox.contains(&(t * *p)),
            None => bbox.contains(p),
        })
        .map(|(i, _)| i as u32)
        .collect()
}

/// `n` distinct indices out of `0..n_points`, sorted, reproducible from `seed`; all indices when
/// `n ≥ n_points`. (GSNet's pad-by-repetition variant is [`crate::depth::sample_indices`].)
pub fn subsample_indices(n_points: usize, n: usize, seed: u64) -> Vec<u32> {
    if n >= n_points {
        return (0..n_points as u32).collect();
    }
    if n == 0 {
        return Vec::new();
    }
    // n < n_points here, so the sampler returns n distinct indices.
    crate::depth::sample_indices(n_points, n, seed).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn bytes_roundtrip_and_errors() {
        let c = PointCloud {
            points: vec![Point3::new(1.0, -2.0, 0.5), Point3::new(f32::NAN, 0.0, 0.0)],
        };
        let bytes = c.to_xyz_le_bytes();
        assert_eq!(bytes.len(), 24);
        let mut back = PointCloud::from_xyz_le_bytes(&bytes).unwrap();
        assert_eq!(back.points[0], c.points[0]);
        assert_eq!(back.drop_non_finite(), 1);
        assert_eq!(back.len(), 1);
        assert!(PointCloud::from_xyz_le_bytes(&bytes[..13]).is_err());
    }

    #[test]
    fn crop_and_subsample() {
        let pts = [
            Point3::new(0.0, 0.0, 0.5),
            Point3::new(0.0, 0.0, 1.5),
            Point3::new(f32::NAN, 0.0, 0.5),
        ];
        let b = Aabb {
            min: Point3::new(-0.1, -0.1, 0.0),
            max: Point3::new(0.1, 0.1, 1.0),
        };
        b.validate().unwrap();
        assert_eq!(crop_indices(&pts, &b, None), vec![0]);
        let t = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, -1.0),
            UnitQuaternion::identity(),
        );
        assert_eq!(crop_indices(&pts, &b, Some(&t)), vec![1]);
        assert_eq!(subsample_indices(5, 10, 1), vec![0, 1, 2, 3, 4]);
        let s = subsample_indices(100, 10, 1);
        assert_eq!(s, subsample_indices(100, 10, 1));
        assert_eq!(s.len(), 10);
        assert!(s.windows(2).all(|w| w[0] < w[1]));
    }
}
