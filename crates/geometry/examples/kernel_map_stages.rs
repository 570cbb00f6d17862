//! Stage timings of the `voxelize_and_unet_kernel_maps_20k` pipeline (mean of 200 runs), plus
//! per-level k3 and downsampling times: where the criterion figure goes.
//!
//! `cargo run --release -p multigrasp-geometry --example kernel_map_stages`

use std::time::Instant;

use multigrasp_geometry::kernel_map::CoordinatePyramid;
use multigrasp_geometry::synthetic::tabletop_scene;
use multigrasp_geometry::voxel::Voxelization;

const REPS: usize = 200;

fn main() -> Result<(), multigrasp_geometry::GeometryError> {
    let pts = tabletop_scene(20_000, 0.0005, 1)?.points;
    let mut t = [0f64; 6];
    let mut pairs = 0;
    for _ in 0..REPS {
        let a = Instant::now();
        let vox = Voxelization::new(&pts, 0.005)?;
        let b = Instant::now();
        let pyr = CoordinatePyramid::new(vox.coords(), 5)?;
        let c = Instant::now();
        // Level 0 of the pyramid is the base set.
        let stem = vox.coords().submanifold_map(5)?;
        let d = Instant::now();
        let mut sub = Vec::new();
        for l in 0..pyr.num_levels() {
            if let Some(level) = pyr.level(l) {
                sub.push(level.submanifold_map(3)?);
            }
        }
        let e = Instant::now();
        let up: Vec<_> = (0..4).filter_map(|l| pyr.down_map(l).map(|m| m.transposed())).collect();
        let f = Instant::now();
        pairs = stem.num_pairs() + sub.iter().map(|m| m.num_pairs()).sum::<usize>();
        drop((stem, sub, up, pyr, vox));
        let g = Instant::now();
        for (i, (x, y)) in [(a, b), (b, c), (c, d), (d, e), (e, f), (f, g)].iter().enumerate() {
            t[i] += (*y - *x).as_secs_f64();
        }
    }
    let ms = |secs: f64| secs / REPS as f64 * 1e3;
    let names = ["voxelize", "pyramid", "k5", "k3x5", "transposed x4", "drop"];
    for (n, v) in names.iter().zip(t) {
        println!("{n:>14}: {:.3} ms", ms(v));
    }
    println!("total {:.3} ms, pairs {pairs}", ms(t.iter().sum()));

    let vox = Voxelization::new(&pts, 0.005)?;
    let pyr = CoordinatePyramid::new(vox.coords(), 5)?;
    for l in 0..pyr.num_levels() {
        let Some(set) = pyr.level(l) else { continue };
        let a = Instant::now();
        let mut n = 0;
        for _ in 0..REPS {
            n = set.submanifold_map(3)?.num_pairs();
        }
        let b = Instant::now();
        for _ in 0..REPS {
            set.downsample()?;
        }
        let c = Instant::now();
        println!(
            "level {l}: {} voxels, k3 {:.3} ms ({n} pairs), downsample {:.3} ms",
            set.len(),
            ms((b - a).as_secs_f64()),
            ms((c - b).as_secs_f64())
        );
    }
    Ok(())
}
