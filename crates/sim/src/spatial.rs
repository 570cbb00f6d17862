//! Uniform hash grid for radius queries on scene points (cheap to build per scene).
use nalgebra::Point3;
use std::collections::HashMap;

pub struct PointGrid {
    cell: f32,
    cells: HashMap<[i32; 3], Vec<u32>>,
}

impl PointGrid {
    pub fn new(points: &[Point3<f32>], cell: f32) -> Self {
        let cell = cell.max(1e-4);
        let mut cells: HashMap<[i32; 3], Vec<u32>> = HashMap::new();
        for (i, p) in points.iter().enumerate() {
            cells.entry(Self::key(p, cell)).or_default().push(i as u32);
        }
        PointGrid { cell, cells }
    }

    fn key(p: &Point3<f32>, cell: f32) -> [i32; 3] {
        [(p.x / cell).floor() as i32, (p.y / cell).floor() as i32, (p.z / cell).floor() as i32]
    }

    /// Indices of points within `radius` of `q`, in ascending index order.
    pub fn within(&self, points: &[Point3<f32>], q: &Point3<f32>, radius: f32) -> Vec<u32> {
        let r = (radius / self.cell).ceil() as i32;
        let c = Self::key(q, self.cell);
        let r2 = radius * radius;
        let mut out = Vec::new();
        for dx in -r..=r {
            for dy in -r..=r {
                for dz in -r..=r {
                    if let Some(v) = self.cells.get(&[c[0] + dx, c[1] + dy, c[2] + dz]) {
                        out.extend(v.iter().copied().filter(|&i| (points[i as usize] - q).norm_squared() <= r2));
                    }
                }
            }
        }
        out.sort_unstable();
        out
    }
}

/// Indices of the first point in each occupied voxel of side `voxel`, in input order.
pub fn voxel_downsample(points: &[Point3<f32>], voxel: f32) -> Vec<u32> {
    let voxel = voxel.max(1e-5);
    let mut seen = std::collections::HashSet::new();
    (0..points.len() as u32).filter(|&i| seen.insert(PointGrid::key(&points[i as usize], voxel))).collect()
}

/// Greedy farthest point sampling of `m` points starting from index 0.
pub fn farthest_points(points: &[Point3<f32>], m: usize) -> Vec<u32> {
    if points.is_empty() || m == 0 {
        return Vec::new();
    }
    let m = m.min(points.len());
    let mut dist = vec![f32::MAX; points.len()];
    let mut out = Vec::with_capacity(m);
    let mut cur = 0usize;
    for _ in 0..m {
        out.push(cur as u32);
        let p = points[cur];
        let mut best = (0usize, -1.0f32);
        for (i, q) in points.iter().enumerate() {
            let d = (q - p).norm_squared();
            if d < dist[i] {
                dist[i] = d;
            }
            if dist[i] > best.1 {
                best = (i, dist[i]);
            }
        }
        cur = best.0;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_matches_brute_force() {
        let pts: Vec<Point3<f32>> = (0..500)
            .map(|i| {
                let f = i as f32;
                Point3::new((f * 0.37).sin() * 0.1, (f * 0.91).cos() * 0.1, (f * 0.13).sin() * 0.05)
            })
            .collect();
        let g = PointGrid::new(&pts, 0.01);
        for q in pts.iter().step_by(37) {
            let brute: Vec<u32> = (0..pts.len() as u32).filter(|&i| (pts[i as usize] - q).norm() <= 0.03).collect();
            assert_eq!(g.within(&pts, q, 0.03), brute);
        }
        let f = farthest_points(&pts, 10);
        assert_eq!(f.len(), 10);
        assert_eq!(f[0], 0);
    }
}
