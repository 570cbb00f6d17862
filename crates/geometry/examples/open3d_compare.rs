//! Times our normals and FPS on a synthetic scene and writes the scene (with its analytic
//! normals) as PLY, so `scripts/compare_open3d.py` can time Open3D on the very same file.
//!
//! `cargo run --release -p multigrasp-geometry --example open3d_compare -- OUT_DIR NOISE_M [POINTS] [REPEATS]`
//! prints one JSON object on stdout.

use std::path::PathBuf;
use std::time::Instant;

use multigrasp_geometry::fps::farthest_point_sampling;
use multigrasp_geometry::io::write_ply_file;
use multigrasp_geometry::neighbors::KdTree;
use multigrasp_geometry::normals::{NeighbourhoodSearch, NormalConfig, NormalEstimate, estimate_normals};
use multigrasp_geometry::synthetic::tabletop_scene;
use multigrasp_geometry::{GeometryError, Point};

const RADIUS_M: f32 = 0.015;
const MAX_NN: usize = 30;
const FPS_SAMPLES: usize = 1024;

/// Median wall time in milliseconds of `repeats` runs of `f`.
fn median_ms<T>(repeats: usize, mut f: impl FnMut() -> T) -> f64 {
    let mut times: Vec<f64> = (0..repeats)
        .map(|_| {
            let t = Instant::now();
            std::hint::black_box(f());
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

/// Mean unsigned angle (degrees) between estimates and truth, as Open3D's are unoriented.
fn mean_error_deg(est: &[NormalEstimate], truth: &[Point]) -> f64 {
    let sum: f64 = est
        .iter()
        .zip(truth)
        .map(|(e, t)| {
            let dot: f32 = (0..3).map(|a| e.normal[a] * t[a]).sum();
            (dot.abs().min(1.0) as f64).acos().to_degrees()
        })
        .sum();
    sum / est.len() as f64
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let usage = "usage: open3d_compare OUT_DIR NOISE_M [POINTS] [REPEATS]";
    let out_dir = PathBuf::from(args.get(1).ok_or(usage)?);
    let noise: f64 = args.get(2).ok_or(usage)?.parse()?;
    let n: usize = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(20_000);
    let repeats: usize = args.get(4).map(|s| s.parse()).transpose()?.unwrap_or(15);

    let scene = tabletop_scene(n, noise, 1)?;
    let path = out_dir.join(format!("scene_{noise}.ply"));
    write_ply_file(&path, &scene.points, Some(&scene.normals))?;

    let pts = &scene.points;
    let radius = NormalConfig { search: NeighbourhoodSearch::Radius { radius_m: RADIUS_M }, ..Default::default() };
    let hybrid = NormalConfig { search: NeighbourhoodSearch::Hybrid { radius_m: RADIUS_M, max_nn: MAX_NN }, ..Default::default() };
    // The tree build is part of the normals cost, as in Open3D's estimate_normals.
    let run = |cfg: &NormalConfig| -> Result<Vec<NormalEstimate>, GeometryError> {
        let tree = KdTree::new(pts)?;
        estimate_normals(pts, &tree, cfg)
    };
    let radius_est = run(&radius)?;
    let hybrid_est = run(&hybrid)?;
    let t_radius = median_ms(repeats, || run(&radius));
    let t_hybrid = median_ms(repeats, || run(&hybrid));
    let t_fps = median_ms(repeats, || farthest_point_sampling(pts, FPS_SAMPLES));
    println!(
        "{{\"ply\": \"{}\", \"points\": {n}, \"noise_m\": {noise}, \"threads\": {}, \"normals_radius_ms\": {t_radius:.3}, \"normals_radius_err_deg\": {:.4}, \"normals_hybrid_ms\": {t_hybrid:.3}, \"normals_hybrid_err_deg\": {:.4}, \"fps_ms\": {t_fps:.3}}}",
        path.display(),
        rayon::current_num_threads(),
        mean_error_deg(&radius_est, &scene.normals),
        mean_error_deg(&hybrid_est, &scene.normals),
    );
    Ok(())
}
