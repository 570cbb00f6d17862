//! The trainer's fast sparse convolution (`fast_ops`): forward and both gradients against
//! burn's composed operation and against central differences of an f64 brute-force loss, on
//! every kind of kernel map the U-Net uses (submanifold 3 and 5, strided down, transposed up).

use std::sync::Arc;

use burn::tensor::{Device, Tensor, TensorData};
use multigrasp_geometry::kernel_map::{CoordinatePyramid, CoordinateSet, KernelMap};
use multigrasp_model::fast_ops::fast_sparse_conv;
use multigrasp_model::sparse::{ConvOps, DeviceKernelMap, SparseConvConfig, to_vec};
use multigrasp_model::state::{ParamSource, ParamTensor, StateDict};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const CIN: usize = 5;
const COUT: usize = 7;
/// Relative agreement required of every gradient, against the gradient's largest entry.
const GRAD_TOLERANCE: f64 = 1e-4;

fn random_vec(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect()
}

/// A two-frame grid with about a third of its voxels occupied.
fn coords(rng: &mut ChaCha8Rng) -> CoordinateSet {
    let mut out = Vec::new();
    for b in 0..2 {
        for x in 0..8 {
            for y in 0..8 {
                for z in 0..6 {
                    if rng.random_bool(0.35) {
                        out.push([b, x, y, z]);
                    }
                }
            }
        }
    }
    CoordinateSet::from_coords(&out, 1).unwrap()
}

/// The maps of one pyramid, by name.
fn maps(rng: &mut ChaCha8Rng) -> Vec<(&'static str, KernelMap)> {
    let set = coords(rng);
    let pyramid = CoordinatePyramid::new(&set, 2).unwrap();
    let down = pyramid.down_map(0).unwrap().clone();
    vec![
        ("submanifold 3", set.submanifold_map(3).unwrap()),
        ("submanifold 5", set.submanifold_map(5).unwrap()),
        ("down", down.clone()),
        ("up", down.transposed()),
    ]
}

/// `Σ R ⊙ (x ⊛ W)` in f64, straight from the map's pairs.
fn loss_f64(map: &KernelMap, x: &[f64], w: &[f64], r: &[f32]) -> f64 {
    let mut total = 0.0;
    for k in 0..map.volume() {
        let (ins, outs) = map.pairs(k);
        for (&i, &o) in ins.iter().zip(outs) {
            for a in 0..CIN {
                for b in 0..COUT {
                    total += r[o as usize * COUT + b] as f64 * x[i as usize * CIN + a] * w[(k * CIN + a) * COUT + b];
                }
            }
        }
    }
    total
}

/// Central differences of [`loss_f64`] at `at` (the loss is bilinear, so they are exact up to
/// f64 rounding).
fn finite_differences(f: impl Fn(&[f64]) -> f64, at: &[f32]) -> Vec<f64> {
    let eps = 1e-3;
    let base: Vec<f64> = at.iter().map(|&v| v as f64).collect();
    (0..at.len())
        .map(|i| {
            let (mut p, mut m) = (base.clone(), base.clone());
            p[i] += eps;
            m[i] -= eps;
            (f(&p) - f(&m)) / (2.0 * eps)
        })
        .collect()
}

fn assert_grads_close(got: &[f32], want: &[f64], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let scale = want.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-6);
    for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
        assert!((g as f64 - w).abs() <= GRAD_TOLERANCE * scale, "{what}[{i}]: {g} vs {w} (scale {scale})");
    }
}

/// Output, input gradient and kernel gradient of `Σ R ⊙ conv(x)` with the given operation.
fn run(map: &KernelMap, ops: ConvOps, x: &[f32], w: &[f32], r: &[f32]) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let device = Device::flex().autodiff();
    let volume = map.volume();
    let kernel_size = (volume as f64).cbrt().round() as u32;
    let mut state = StateDict::new();
    state.insert("c.kernel", ParamTensor::new(vec![volume, CIN, COUT], w.to_vec()).unwrap());
    let conv = SparseConvConfig::new(CIN, COUT, kernel_size).init("c", &mut ParamSource::state(&state), &device).unwrap();
    let dmap = DeviceKernelMap::with_ops(&Arc::new(map.clone()), &device, ops);
    let xt = Tensor::<2>::from_data(TensorData::new(x.to_vec(), [map.num_in(), CIN]), &device).require_grad();
    let rt = Tensor::<2>::from_data(TensorData::new(r.to_vec(), [map.num_out(), COUT]), &device);
    let y = conv.forward(xt.clone(), &dmap);
    let grads = (y.clone() * rt).sum().backward();
    let gx = to_vec(xt.grad(&grads).unwrap()).unwrap();
    let gw = to_vec(conv.kernel.val().grad(&grads).unwrap()).unwrap();
    (to_vec(y).unwrap(), gx, gw)
}

#[test]
fn fast_conv_matches_composed_and_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for (name, map) in maps(&mut rng) {
        assert!(map.num_pairs() > 0, "{name}: empty map");
        let x = random_vec(&mut rng, map.num_in() * CIN);
        let w = random_vec(&mut rng, map.volume() * CIN * COUT);
        let r = random_vec(&mut rng, map.num_out() * COUT);
        let (y_fast, gx_fast, gw_fast) = run(&map, ConvOps::Fast, &x, &w, &r);
        let (y_ref, gx_ref, gw_ref) = run(&map, ConvOps::Composed, &x, &w, &r);

        let y_ref64: Vec<f64> = y_ref.iter().map(|&v| v as f64).collect();
        assert_grads_close(&y_fast, &y_ref64, &format!("{name}: forward"));
        let to64 = |v: &[f32]| v.iter().map(|&a| a as f64).collect::<Vec<_>>();
        assert_grads_close(&gx_fast, &to64(&gx_ref), &format!("{name}: dx against burn"));
        assert_grads_close(&gw_fast, &to64(&gw_ref), &format!("{name}: dW against burn"));

        let w64 = to64(&w);
        let x64 = to64(&x);
        let fd_x = finite_differences(|xv| loss_f64(&map, xv, &w64, &r), &x);
        let fd_w = finite_differences(|wv| loss_f64(&map, &x64, wv, &r), &w);
        assert_grads_close(&gx_fast, &fd_x, &format!("{name}: dx against finite differences"));
        assert_grads_close(&gw_fast, &fd_w, &format!("{name}: dW against finite differences"));
    }
}

/// Without autodiff the operation is a plain forward, and a tensor that does not require a
/// gradient gets none.
#[test]
fn fast_conv_runs_untracked_and_on_constant_inputs() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let map = coords(&mut rng).submanifold_map(3).unwrap();
    let x = random_vec(&mut rng, map.num_in() * CIN);
    let w = random_vec(&mut rng, map.volume() * CIN * COUT);
    let plain = Device::flex();
    let shared = Arc::new(map.clone());
    let y = fast_sparse_conv(
        Tensor::from_data(TensorData::new(x.clone(), [map.num_in(), CIN]), &plain),
        Tensor::from_data(TensorData::new(w.clone(), [27, CIN, COUT]), &plain),
        shared.clone(),
    );
    let r = vec![1.0f32; map.num_out() * COUT];
    let (y_ref, _, _) = run(&map, ConvOps::Composed, &x, &w, &r);
    let y_ref64: Vec<f64> = y_ref.iter().map(|&v| v as f64).collect();
    assert_grads_close(&to_vec(y).unwrap(), &y_ref64, "untracked forward");

    let device = plain.autodiff();
    let xt = Tensor::<2>::from_data(TensorData::new(x, [map.num_in(), CIN]), &device);
    let wt = Tensor::<3>::from_data(TensorData::new(w, [27, CIN, COUT]), &device).require_grad();
    let grads = fast_sparse_conv(xt.clone(), wt.clone(), shared).sum().backward();
    assert!(xt.grad(&grads).is_none(), "a constant input has no gradient");
    assert_eq!(to_vec(wt.grad(&grads).unwrap()).unwrap().len(), 27 * CIN * COUT);
}
