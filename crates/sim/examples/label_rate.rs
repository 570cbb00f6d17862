//! Time and disk size of the object labels (the labelling `dataset generate` does once per
//! library) on every `EVERY`-th object of a world's library, per family, with the totals the
//! whole library would take at that rate, and a checksum of the labels (FNV-1a over scores,
//! width and seal bits) so two builds can be shown to label alike.
//!
//! `cargo run --release -p multigrasp-sim --example label_rate -- standard|wide EVERY`

use multigrasp_sim::dataset::DatasetConfig;
use multigrasp_sim::labels::compute_object_labels;
use multigrasp_sim::objects::{ObjectLibrary, World};
use std::collections::BTreeMap;
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    if a.len() != 2 {
        return Err("usage: label_rate standard|wide EVERY".into());
    }
    let world = <World as clap::ValueEnum>::from_str(&a[0], true)?;
    let every: usize = a[1].parse()?;
    if every == 0 {
        return Err("EVERY must be at least 1".into());
    }
    let config = DatasetConfig::of(world);
    let start = Instant::now();
    let lib = ObjectLibrary::new(config.library.clone())?;
    let build_s = start.elapsed().as_secs_f64();
    // Per family: objects timed, seconds, bytes unpacked (scores u8, widths f32, vacuum rows).
    let mut by_family: BTreeMap<String, (usize, f64, u64)> = BTreeMap::new();
    let mut checksum = Fnv(0xcbf2_9ce4_8422_2325);
    for o in lib.objects.iter().step_by(every) {
        let t = Instant::now();
        let l = compute_object_labels(o, &config.labels);
        let secs = t.elapsed().as_secs_f64();
        checksum.bytes(&l.scores);
        l.widths.iter().chain(&l.seal).for_each(|x| checksum.bytes(&x.to_bits().to_le_bytes()));
        let bytes = (l.scores.len() + 4 * l.widths.len() + 28 * l.vacuum_points.len()) as u64;
        let e = by_family.entry(format!("{:?}", o.family)).or_default();
        *e = (e.0 + 1, e.1 + secs, e.2 + bytes);
    }
    let threads = rayon::current_num_threads();
    println!(
        "world {world:?}: {} objects, library built in {build_s:.1} s; labels on {threads} threads, every {every}th object",
        lib.objects.len()
    );
    println!("{:<16} {:>7} {:>10} {:>18}", "family", "objects", "s/object", "MB/object unpacked");
    let (mut n, mut secs, mut bytes) = (0, 0.0, 0);
    for (family, (k, s, b)) in &by_family {
        println!("{family:<16} {k:>7} {:>10.2} {:>18.1}", s / *k as f64, *b as f64 / *k as f64 / 1e6);
        (n, secs, bytes) = (n + k, secs + s, bytes + b);
    }
    let per_object = secs / n as f64;
    let per_bytes = bytes as f64 / n as f64;
    println!(
        "all {n} timed: {per_object:.2} s/object, {:.1} MB/object -> the {} objects: {:.1} min, {:.1} GB",
        per_bytes / 1e6,
        lib.objects.len(),
        per_object * lib.objects.len() as f64 / 60.0,
        per_bytes * lib.objects.len() as f64 / 1e9
    );
    println!("label checksum {:016x}", checksum.0);
    Ok(())
}

struct Fnv(u64);

impl Fnv {
    fn bytes(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0 ^ u64::from(b)).wrapping_mul(0x100_0000_01b3);
        }
    }
}
