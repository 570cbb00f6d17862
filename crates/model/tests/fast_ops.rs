//! The trainer's fast sparse convolution (`fast_ops`): forward and both gradients against
//! burn's composed operation and against central differences of an f64 brute-force loss, on
//! every kind of kernel map the U-Net uses (submanifold 3 and 5, strided down, transposed up).

use std::sync::Arc;

use burn::tensor::{Device, Tensor, TensorData};
use multigrasp_geometry::kernel_map::{CoordinatePyramid, CoordinateSet, KernelMap};
use multigrasp_model::fast_ops::fast_sparse_conv;
use multigrasp_model::sparse::{BackboneOps, DeviceKernelMap, SparseBatchNorm, SparseConvConfig, to_vec};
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
    finite_differences_with(f, at, 1e-3)
}

/// Central differences with step `eps`.
fn finite_differences_with(f: impl Fn(&[f64]) -> f64, at: &[f32], eps: f64) -> Vec<f64> {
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

/// `v` widened to f64, for the f64 references.
fn to64(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&a| a as f64).collect()
}

fn assert_grads_close(got: &[f32], want: &[f64], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let scale = want.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-6);
    for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
        assert!((g as f64 - w).abs() <= GRAD_TOLERANCE * scale, "{what}[{i}]: {g} vs {w} (scale {scale})");
    }
}

/// Output, input gradient and kernel gradient of `Σ R ⊙ conv(x)` with the given operation.
fn run(map: &KernelMap, ops: BackboneOps, x: &[f32], w: &[f32], r: &[f32]) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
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
        let (y_fast, gx_fast, gw_fast) = run(&map, BackboneOps::Fast, &x, &w, &r);
        let (y_ref, gx_ref, gw_ref) = run(&map, BackboneOps::Composed, &x, &w, &r);

        let y_ref64: Vec<f64> = y_ref.iter().map(|&v| v as f64).collect();
        assert_grads_close(&y_fast, &y_ref64, &format!("{name}: forward"));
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
    let (y_ref, _, _) = run(&map, BackboneOps::Composed, &x, &w, &r);
    let y_ref64: Vec<f64> = y_ref.iter().map(|&v| v as f64).collect();
    assert_grads_close(&to_vec(y).unwrap(), &y_ref64, "untracked forward");

    let device = plain.autodiff();
    let xt = Tensor::<2>::from_data(TensorData::new(x, [map.num_in(), CIN]), &device);
    let wt = Tensor::<3>::from_data(TensorData::new(w, [27, CIN, COUT]), &device).require_grad();
    let grads = fast_sparse_conv(xt.clone(), wt.clone(), shared).sum().backward();
    assert!(xt.grad(&grads).is_none(), "a constant input has no gradient");
    assert_eq!(to_vec(wt.grad(&grads).unwrap()).unwrap().len(), 27 * CIN * COUT);
}

/// A batch norm in training mode with scale `gamma`, shift `beta` and running statistics
/// (0.5, 2.0) per channel.
fn batch_norm(gamma: &[f32], beta: &[f32], device: &Device) -> SparseBatchNorm {
    let c = gamma.len();
    let mut state = StateDict::new();
    state.insert("n.bn.weight", ParamTensor::new(vec![c], gamma.to_vec()).unwrap());
    state.insert("n.bn.bias", ParamTensor::new(vec![c], beta.to_vec()).unwrap());
    state.insert("n.bn.running_mean", ParamTensor::new(vec![c], vec![0.5; c]).unwrap());
    state.insert("n.bn.running_var", ParamTensor::new(vec![c], vec![2.0; c]).unwrap());
    SparseBatchNorm::init(c, "n", &mut ParamSource::state(&state), device).unwrap()
}

/// `Σ R ⊙ bn(x)` with batch statistics, in f64.
fn bn_loss_f64(x: &[f64], gamma: &[f64], beta: &[f64], r: &[f32], c: usize, eps: f64) -> f64 {
    let n = x.len() / c;
    let mut total = 0.0;
    for j in 0..c {
        let mean = (0..n).map(|i| x[i * c + j]).sum::<f64>() / n as f64;
        let var = (0..n).map(|i| (x[i * c + j] - mean).powi(2)).sum::<f64>() / n as f64;
        for i in 0..n {
            total += r[i * c + j] as f64 * ((x[i * c + j] - mean) / (var + eps).sqrt() * gamma[j] + beta[j]);
        }
    }
    total
}

/// The fast batch norm (training mode) against burn's and against central differences, and
/// its running statistics against burn's.
#[test]
fn fast_batch_norm_matches_burn_and_finite_differences() {
    let (rows, c) = (300, 6);
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    // Channels of different scales and offsets, as activations have.
    let x: Vec<f32> = (0..rows * c).map(|i| rng.random_range(-1.0f32..1.0) * (1 + i % c) as f32 + (i % c) as f32).collect();
    let r = random_vec(&mut rng, rows * c);
    let gamma0 = random_vec(&mut rng, c);
    let beta0 = random_vec(&mut rng, c);
    let device = Device::flex().autodiff();
    let run = |ops: BackboneOps| {
        let bn = batch_norm(&gamma0, &beta0, &device);
        let xt = Tensor::<2>::from_data(TensorData::new(x.clone(), [rows, c]), &device).require_grad();
        let rt = Tensor::<2>::from_data(TensorData::new(r.clone(), [rows, c]), &device);
        let y = bn.forward_with(xt.clone(), ops);
        let grads = (y.clone() * rt).sum().backward();
        let g = |t: Tensor<1>| to_vec(t.grad(&grads).unwrap()).unwrap();
        let gx = to_vec(xt.grad(&grads).unwrap()).unwrap();
        let (gg, gb) = (g(bn.bn.gamma.val()), g(bn.bn.beta.val()));
        let running = (to_vec(bn.bn.running_mean.value()).unwrap(), to_vec(bn.bn.running_var.value()).unwrap());
        (to_vec(y).unwrap(), gx, gg, gb, running)
    };
    let fast = run(BackboneOps::Fast);
    let composed = run(BackboneOps::Composed);
    assert_grads_close(&fast.0, &to64(&composed.0), "batch norm forward");
    assert_grads_close(&fast.1, &to64(&composed.1), "batch norm dx against burn");
    assert_grads_close(&fast.2, &to64(&composed.2), "batch norm dγ against burn");
    assert_grads_close(&fast.3, &to64(&composed.3), "batch norm dβ against burn");
    assert_grads_close(&fast.4.0, &to64(&composed.4.0), "running mean");
    assert_grads_close(&fast.4.1, &to64(&composed.4.1), "running variance");

    let eps = multigrasp_model::config::BN_EPSILON;
    let (g64, b64, x64) = (to64(&gamma0), to64(&beta0), to64(&x));
    let fd_x = finite_differences(|xv| bn_loss_f64(xv, &g64, &b64, &r, c, eps), &x);
    let fd_g = finite_differences(|gv| bn_loss_f64(&x64, gv, &b64, &r, c, eps), &gamma0);
    let fd_b = finite_differences(|bv| bn_loss_f64(&x64, &g64, bv, &r, c, eps), &beta0);
    assert_grads_close(&fast.1, &fd_x, "batch norm dx against finite differences");
    assert_grads_close(&fast.2, &fd_g, "batch norm dγ against finite differences");
    assert_grads_close(&fast.3, &fd_b, "batch norm dβ against finite differences");
}

/// `Σ R ⊙ max(0, bn(x) + res)` in f64, and the pre-activations (to keep finite differences
/// off the ReLU's kink).
fn bn_relu_loss_f64(x: &[f64], gamma: &[f64], beta: &[f64], res: Option<&[f64]>, r: &[f32], c: usize, eps: f64) -> (f64, Vec<f64>) {
    let n = x.len() / c;
    let mut pre = vec![0.0; x.len()];
    let mut total = 0.0;
    for j in 0..c {
        let mean = (0..n).map(|i| x[i * c + j]).sum::<f64>() / n as f64;
        let var = (0..n).map(|i| (x[i * c + j] - mean).powi(2)).sum::<f64>() / n as f64;
        for i in 0..n {
            let k = i * c + j;
            pre[k] = (x[k] - mean) / (var + eps).sqrt() * gamma[j] + beta[j] + res.map_or(0.0, |res| res[k]);
            total += r[k] as f64 * pre[k].max(0.0);
        }
    }
    (total, pre)
}

/// A small difference step, so that few outputs cross the ReLU's kink within it.
const KINK_SAFE_STEP: f64 = 1e-5;

/// The fused batch norm + ReLU (and + residual, a block's end) against burn's composed
/// `relu(bn(x) + res)` and against central differences, with the running statistics.
#[test]
fn fast_batch_norm_relu_matches_burn_and_finite_differences() {
    let (rows, c) = (200, 5);
    let mut rng = ChaCha8Rng::seed_from_u64(33);
    let x: Vec<f32> = (0..rows * c).map(|i| rng.random_range(-1.0f32..1.0) * (1 + i % c) as f32 - (i % c) as f32).collect();
    let res0 = random_vec(&mut rng, rows * c);
    let r = random_vec(&mut rng, rows * c);
    let gamma0 = random_vec(&mut rng, c);
    let beta0 = random_vec(&mut rng, c);
    let device = Device::flex().autodiff();
    for with_residual in [false, true] {
        let run = |ops: BackboneOps| {
            let bn = batch_norm(&gamma0, &beta0, &device);
            let xt = Tensor::<2>::from_data(TensorData::new(x.clone(), [rows, c]), &device).require_grad();
            let rest = Tensor::<2>::from_data(TensorData::new(res0.clone(), [rows, c]), &device).require_grad();
            let rt = Tensor::<2>::from_data(TensorData::new(r.clone(), [rows, c]), &device);
            let y = bn.forward_relu_with(xt.clone(), with_residual.then(|| rest.clone()), ops);
            let grads = (y.clone() * rt).sum().backward();
            let g = |t: Tensor<1>| to_vec(t.grad(&grads).unwrap()).unwrap();
            let gres = rest.grad(&grads).map(|t| to_vec(t).unwrap());
            let running = (to_vec(bn.bn.running_mean.value()).unwrap(), to_vec(bn.bn.running_var.value()).unwrap());
            (to_vec(y).unwrap(), to_vec(xt.grad(&grads).unwrap()).unwrap(), g(bn.bn.gamma.val()), g(bn.bn.beta.val()), gres, running)
        };
        let what = if with_residual { "bn + residual + relu" } else { "bn + relu" };
        let fast = run(BackboneOps::Fast);
        let composed = run(BackboneOps::Composed);
        assert_grads_close(&fast.0, &to64(&composed.0), &format!("{what}: forward"));
        assert_grads_close(&fast.1, &to64(&composed.1), &format!("{what}: dx against burn"));
        assert_grads_close(&fast.2, &to64(&composed.2), &format!("{what}: dγ against burn"));
        assert_grads_close(&fast.3, &to64(&composed.3), &format!("{what}: dβ against burn"));
        assert_eq!(fast.4.is_some(), with_residual, "{what}: residual gradient");
        if let (Some(f), Some(b)) = (&fast.4, &composed.4) {
            assert_grads_close(f, &to64(b), &format!("{what}: d residual against burn"));
        }
        assert_grads_close(&fast.5.0, &to64(&composed.5.0), &format!("{what}: running mean"));
        assert_grads_close(&fast.5.1, &to64(&composed.5.1), &format!("{what}: running variance"));

        let eps = multigrasp_model::config::BN_EPSILON;
        let (g64, b64, x64, res64) = (to64(&gamma0), to64(&beta0), to64(&x), to64(&res0));
        let res = with_residual.then_some(res64.as_slice());
        let loss = |xv: &[f64], gv: &[f64], bv: &[f64], rv: Option<&[f64]>| bn_relu_loss_f64(xv, gv, bv, rv, &r, c, eps).0;
        let (_, pre) = bn_relu_loss_f64(&x64, &g64, &b64, res, &r, c, eps);
        // An input whose own output sits at the kink has no derivative to compare with.
        let smooth = |i: usize| pre[i].abs() > 1e-2;
        let fd_x = finite_differences_with(|xv| loss(xv, &g64, &b64, res), &x, KINK_SAFE_STEP);
        let keep = |got: &[f32], want: &[f64]| -> (Vec<f32>, Vec<f64>) {
            (0..got.len()).filter(|&i| smooth(i)).map(|i| (got[i], want[i])).unzip()
        };
        let (gx, fx) = keep(&fast.1, &fd_x);
        assert!(gx.len() > rows * c * 9 / 10, "{what}: most inputs are off the kink");
        assert_grads_close(&gx, &fx, &format!("{what}: dx against finite differences"));
        let fd_g = finite_differences_with(|gv| loss(&x64, gv, &b64, res), &gamma0, KINK_SAFE_STEP);
        let fd_b = finite_differences_with(|bv| loss(&x64, &g64, bv, res), &beta0, KINK_SAFE_STEP);
        assert_grads_close(&fast.2, &fd_g, &format!("{what}: dγ against finite differences"));
        assert_grads_close(&fast.3, &fd_b, &format!("{what}: dβ against finite differences"));
        if let Some(gres) = &fast.4 {
            let fd_r = finite_differences_with(|rv| loss(&x64, &g64, &b64, Some(rv)), &res0, KINK_SAFE_STEP);
            let (gr, fr) = keep(gres, &fd_r);
            assert_grads_close(&gr, &fr, &format!("{what}: d residual against finite differences"));
        }
    }
}

/// The crop MLP's training form (first layer split by linearity, fused norms) against the
/// grouped rows through burn's composed layers: output and the gradients at the seed
/// features, the local coordinates and the first layer's weight.
#[test]
fn crop_split_by_linearity_matches_the_grouped_rows() {
    use multigrasp_model::parallel_refiner::CloudCrop;
    use multigrasp_model::state::ParamSource;
    let (seeds, samples, c) = (6, 4, 9);
    let mut rng = ChaCha8Rng::seed_from_u64(41);
    let feats = random_vec(&mut rng, seeds * c);
    let xyz = random_vec(&mut rng, seeds * samples * 3);
    // Each seed's samples are consecutive rows, as the grouping lays them out.
    let members: Vec<u32> = (0..seeds * samples).map(|j| (j / samples) as u32).collect();
    let r = random_vec(&mut rng, seeds * 256);
    let device = Device::flex().autodiff();
    let run = |ops: BackboneOps| {
        let crop = CloudCrop::init(c, samples, &mut ParamSource::random(3), &device).unwrap();
        let ft = Tensor::<2>::from_data(TensorData::new(feats.clone(), [seeds, c]), &device).require_grad();
        let xt = Tensor::<2>::from_data(TensorData::new(xyz.clone(), [seeds * samples, 3]), &device).require_grad();
        let rt = Tensor::<2>::from_data(TensorData::new(r.clone(), [seeds, 256]), &device);
        let y = crop.forward_seeds(ft.clone(), xt.clone(), &members, ops);
        let grads = (y.clone() * rt).sum().backward();
        let g = |t: Tensor<2>| to_vec(t.grad(&grads).unwrap()).unwrap();
        (to_vec(y).unwrap(), g(ft), g(xt), g(crop.layer0.conv.weight.val()), g(crop.layer1.conv.weight.val()))
    };
    let fast = run(BackboneOps::Fast);
    let composed = run(BackboneOps::Composed);
    assert_grads_close(&fast.0, &to64(&composed.0), "crop forward");
    assert_grads_close(&fast.1, &to64(&composed.1), "crop d seed features");
    assert_grads_close(&fast.2, &to64(&composed.2), "crop d local xyz");
    assert_grads_close(&fast.3, &to64(&composed.3), "crop d layer-0 weight");
    assert_grads_close(&fast.4, &to64(&composed.4), "crop d layer-1 weight");
}
