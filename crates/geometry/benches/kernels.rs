//! Criterion benchmarks of every kernel on a 20 000-point synthetic tabletop frame
//! (SPEC §3: N = 20 000, voxel 5 mm, M = 1024 seeds).
//!
//! `cargo bench -p multigrasp-geometry --bench kernels`

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use multigrasp_geometry::Point;
use multigrasp_geometry::camera::CameraIntrinsics;
use multigrasp_geometry::cylinder::{CylinderQuery, cylinder_query};
use multigrasp_geometry::depth::{DepthConfig, Intrinsics, depth_to_cloud, sample_indices};
use multigrasp_geometry::fps::farthest_point_sampling;
use multigrasp_geometry::instances::{ClusterConfig, euclidean_clusters};
use multigrasp_geometry::kernel_map::CoordinatePyramid;
use multigrasp_geometry::nalgebra::{Matrix3, Point3};
use multigrasp_geometry::neighbors::{KdTree, NearQueries};
use multigrasp_geometry::normals::{NeighbourhoodSearch, NormalConfig, estimate_normals, estimate_normals_at};
use multigrasp_geometry::range_image::{FittedGrid, RangeImage};
use multigrasp_geometry::synthetic::tabletop_scene;
use multigrasp_geometry::voxel::Voxelization;

const N: usize = 20_000;
const SEEDS: usize = 1024;
const VOXEL_M: f32 = 0.005;
const NOISE_M: f64 = 0.0005;
/// MinkUNet14: strides 1, 2, 4, 8, 16.
const LEVELS: usize = 5;

fn cloud() -> Vec<Point> {
    match tabletop_scene(N, NOISE_M, 1) {
        Ok(s) => s.points,
        Err(e) => panic!("scene generation failed: {e}"),
    }
}

/// Voxelisation plus every kernel map of MinkUNet14's forward pass.
fn unet_maps(points: &[Point]) -> usize {
    let vox = Voxelization::new(points, VOXEL_M).unwrap_or_else(|e| panic!("{e}"));
    let pyramid = CoordinatePyramid::new(vox.coords(), LEVELS).unwrap_or_else(|e| panic!("{e}"));
    let mut pairs = 0;
    let base = pyramid.level(0).map(|l| l.submanifold_map(5));
    if let Some(Ok(stem)) = base {
        pairs += stem.num_pairs();
    }
    for l in 0..LEVELS {
        if let Some(Ok(m)) = pyramid.level(l).map(|s| s.submanifold_map(3)) {
            pairs += m.num_pairs();
        }
        if let Some(down) = pyramid.down_map(l) {
            pairs += down.transposed().num_pairs();
        }
    }
    pairs
}

fn benches(c: &mut Criterion) {
    let pts = cloud();
    let tree = KdTree::new(&pts).unwrap_or_else(|e| panic!("{e}"));
    let seeds: Vec<Point> =
        farthest_point_sampling(&pts, SEEDS).unwrap_or_else(|e| panic!("{e}")).iter().map(|&i| pts[i as usize]).collect();

    c.bench_function("voxelize_20k", |b| b.iter(|| Voxelization::new(black_box(&pts), VOXEL_M)));
    c.bench_function("voxelize_and_unet_kernel_maps_20k", |b| b.iter(|| unet_maps(black_box(&pts))));
    c.bench_function("fps_1024_of_20k", |b| b.iter(|| farthest_point_sampling(black_box(&pts), SEEDS)));
    c.bench_function("kdtree_build_20k", |b| b.iter(|| KdTree::new(black_box(&pts))));
    c.bench_function("knn16_20k_queries", |b| b.iter(|| tree.knn_batch(black_box(&pts), 16)));
    c.bench_function("radius_0.015_20k_queries", |b| b.iter(|| tree.radius_batch(black_box(&pts), 0.015)));
    let radius = NormalConfig { search: NeighbourhoodSearch::Radius { radius_m: 0.015 }, ..Default::default() };
    let hybrid = NormalConfig { search: NeighbourhoodSearch::Hybrid { radius_m: 0.015, max_nn: 30 }, ..Default::default() };
    c.bench_function("normals_radius_0.015_20k", |b| b.iter(|| estimate_normals(black_box(&pts), &tree, &radius)));
    c.bench_function("normals_hybrid_0.015_30_20k", |b| b.iter(|| estimate_normals(black_box(&pts), &tree, &hybrid)));
    c.bench_function("normals_radius_0.015_1024_queries", |b| b.iter(|| estimate_normals_at(black_box(&pts), &tree, &seeds, &radius)));
    let rots = vec![Matrix3::identity(); SEEDS];
    let seed_tree = KdTree::new(&seeds).unwrap_or_else(|e| panic!("{e}"));
    let cyl = CylinderQuery::default();
    c.bench_function("cylinder_1024_seeds_on_1024", |b| b.iter(|| cylinder_query(black_box(&seeds), &seed_tree, &seeds, &rots, &cyl)));
    c.bench_function("cylinder_1024_seeds_on_20k", |b| b.iter(|| cylinder_query(black_box(&pts), &tree, &seeds, &rots, &cyl)));
    c.bench_function("euclidean_clusters_20k", |b| b.iter(|| euclidean_clusters(black_box(&pts), &ClusterConfig::default())));

    let k = Intrinsics { width: 1280, height: 720, fx: 927.17, fy: 927.37, cx: 651.32, cy: 349.62 };
    let depth: Vec<u16> = (0..k.num_pixels()).map(|i| 500 + (i % 997) as u16).collect();
    c.bench_function("depth_to_cloud_1280x720", |b| b.iter(|| depth_to_cloud(black_box(&depth), &k, &DepthConfig::default())));
    c.bench_function("sample_20k_of_900k", |b| b.iter(|| sample_indices(black_box(921_600), N, 7)));

    // The free-space check's z-buffer of a 1280×720 frame strided to 300 000 points: with the
    // camera's intrinsics, and fitted to the bare cloud.
    let camera = CameraIntrinsics { width: 1280, height: 720, fx: 927.17, fy: 927.37, cx: 651.32, cy: 349.62 };
    let (frame, _) = depth_to_cloud(&depth, &k, &DepthConfig::default()).unwrap_or_else(|e| panic!("{e}")).valid_points();
    let stride = frame.len() as f64 / 300_000.0;
    let frame: Vec<Point> = (0..300_000.min(frame.len())).map(|i| frame[(i as f64 * stride) as usize]).collect();
    // For the comparison in the same run: the same buffer by a plain per-point loop over
    // the camera's projection (what the vectorised binning replaces).
    let plain = |points: &[Point]| {
        let mut depth = vec![f32::INFINITY; (camera.width * camera.height) as usize];
        for p in points {
            if let Some((u, v)) = camera.project(&Point3::new(p[0], p[1], p[2])) {
                let (u, v) = (u + 0.5, v + 0.5);
                if u >= 0.0 && v >= 0.0 && u < camera.width as f32 && v < camera.height as f32 {
                    let (u, v) = (u as usize, v as usize);
                    let d = &mut depth[v * camera.width as usize + u];
                    *d = d.min(p[2]);
                }
            }
        }
        depth
    };
    c.bench_function("range_image_intrinsics_300k", |b| b.iter(|| RangeImage::from_points(black_box(&frame), camera)));
    c.bench_function("range_image_intrinsics_300k_plain_loop", |b| b.iter(|| plain(black_box(&frame))));
    // The seed-patch count of the support check: 80 seeds of a frame, a 1 cm radius, the
    // whole 300 000-point frame searched.
    let seeds: Vec<Point> = (0..80).map(|i| frame[i * frame.len() / 80]).collect();
    c.bench_function("near_queries_80_seeds_300k", |b| {
        b.iter(|| {
            let near = NearQueries::new(black_box(&seeds), 0.01).unwrap_or_else(|e| panic!("{e}"));
            let mut n = 0u32;
            near.visit(&frame, 0, |_, _, _| n += 1);
            n
        })
    });
    // The comparison in the same run: every seed against every point.
    c.bench_function("near_queries_80_seeds_300k_brute_force", |b| {
        b.iter(|| {
            let mut n = 0u32;
            for c in black_box(&frame) {
                for q in &seeds {
                    let (dx, dy, dz) = (c[0] - q[0], c[1] - q[1], c[2] - q[2]);
                    n += (dx * dx + dy * dy + dz * dz <= 0.01 * 0.01) as u32;
                }
            }
            n
        })
    });
    c.bench_function("range_image_fitted_300k", |b| b.iter(|| RangeImage::fitted(black_box(&frame), &FittedGrid::default())));
}

criterion_group! {
    name = kernels;
    config = Criterion::default().sample_size(20).measurement_time(Duration::from_secs(2)).warm_up_time(Duration::from_millis(500));
    targets = benches
}
criterion_main!(kernels);
