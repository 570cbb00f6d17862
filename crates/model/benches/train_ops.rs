//! The trainer's fast sparse-convolution passes (forward; input gradient, kernel gradient and
//! both in the one pass the trainer runs: `fast_ops`) on a level-0 submanifold map of a
//! 10 000-point table-top frame, beside the
//! inference forward with the same shapes (`FoldedConv`, the rate the training passes can
//! reach), in FLOP per second; and the fused batch norm's forward and gradient.
//!
//! `cargo bench --workspace --bench train_ops`

use criterion::{Criterion, Throughput};
use multigrasp_model::fast::norm::{inverse_std, normalize, normalize_grad, row_moments};
use multigrasp_model::fast::{ConvGrads, FoldedConv, sparse_conv, sparse_conv_backward};
use multigrasp_model::geometry::PreparedBatch;
use multigrasp_model::mat::Mat;
use multigrasp_model::scene::table_top_scene;

/// Points of the default training configuration.
const POINTS: usize = 10_000;
/// Widths of a half-width level-0 block and of a wider decoder block.
const SHAPES: [(usize, usize); 2] = [(32, 32), (96, 96)];

fn pattern(n: usize, period: usize, scale: f32) -> Vec<f32> {
    (0..n).map(|i| ((i % period) as f32 - period as f32 / 2.0) * scale).collect()
}

fn conv_passes(c: &mut Criterion) {
    let frame = table_top_scene(POINTS, 100);
    let batch = PreparedBatch::new(&[&frame], 0.005).expect("prepare");
    let map = &batch.geometry.sub[0];
    for (cin, cout) in SHAPES {
        let weight = pattern(27 * cin * cout, 17, 1e-3);
        let x = pattern(map.num_in() * cin, 13, 0.1);
        let dy = pattern(map.num_out() * cout, 11, 0.1);
        let folded = FoldedConv { volume: 27, cin, cout, weight: weight.clone(), bias: vec![0.0; cout] };
        let xm = Mat::from_vec(map.num_in(), cin, x.clone());
        let mut group = c.benchmark_group(format!("sparse_conv_{cin}x{cout}_k3_level0"));
        group.throughput(Throughput::Elements(2 * (map.num_pairs() * cin * cout) as u64));
        group.bench_function("inference_forward", |b| b.iter(|| folded.sparse_forward(&xm, map)));
        group.bench_function("train_forward", |b| b.iter(|| sparse_conv(&x, &weight, cin, cout, map)));
        for (name, input, kernel) in
            [("train_input_grad", true, false), ("train_weight_grad", false, true), ("train_both_grads", true, true)]
        {
            let want = ConvGrads { input, kernel };
            group.bench_function(name, |b| b.iter(|| sparse_conv_backward(&x, &dy, &weight, cin, cout, map, want)));
        }
        group.finish();
    }
}

fn batch_norm(c: &mut Criterion) {
    let rows = 12_000;
    let ch = 32;
    let x = pattern(rows * ch, 19, 0.1);
    let dy = pattern(rows * ch, 7, 0.1);
    let (gamma, beta) = (vec![1.5f32; ch], vec![0.1f32; ch]);
    let mut group = c.benchmark_group("batch_norm_12000x32");
    group.throughput(Throughput::Elements((rows * ch) as u64));
    group.bench_function("forward", |b| {
        b.iter(|| {
            let (mean, var) = row_moments(&x, ch);
            normalize(&x, &mean, &inverse_std(&var, 1e-5), &gamma, &beta)
        })
    });
    let (mean, var) = row_moments(&x, ch);
    let inv = inverse_std(&var, 1e-5);
    group.bench_function("gradient", |b| b.iter(|| normalize_grad(&x, &dy, &mean, &inv, &gamma)));
    group.finish();
}

fn main() {
    let mut c = Criterion::default().sample_size(10).configure_from_args();
    conv_passes(&mut c);
    batch_norm(&mut c);
    c.final_summary();
}
