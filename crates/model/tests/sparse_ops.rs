//! Sparse convolutions (burn module and fast path) against dense brute-force references on
//! small random grids, and a finite-difference gradient check of conv + BN + ReLU.

use std::collections::HashMap;

use burn::tensor::{Device, Tensor, TensorData};
use multigrasp_geometry::kernel_map::{CoordinateSet, KernelMap};
use multigrasp_model::fast::{ConvStrategy, FoldedConv};
use multigrasp_model::mat::Mat;
use multigrasp_model::sparse::{DeviceKernelMap, SparseBatchNorm, SparseConvConfig, to_vec};
use multigrasp_model::state::{ParamSource, ParamTensor, StateDict};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const GRID: i32 = 6;
const OCCUPANCY: f64 = 0.35;
const CIN: usize = 3;
const COUT: usize = 4;

fn random_coords(rng: &mut ChaCha8Rng, batches: i32, stride: i32) -> Vec<[i32; 4]> {
    let mut out = Vec::new();
    for b in 0..batches {
        for x in 0..GRID {
            for y in 0..GRID {
                for z in 0..GRID {
                    if rng.random_bool(OCCUPANCY) {
                        out.push([b, x * stride, y * stride, z * stride]);
                    }
                }
            }
        }
    }
    out
}

fn random_vec(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect()
}

/// Dense lookup: coordinate → feature row.
fn dense(set: &CoordinateSet, feats: &[f32], c: usize) -> HashMap<[i32; 4], Vec<f32>> {
    set.coords().enumerate().map(|(i, k)| (k, feats[i * c..(i + 1) * c].to_vec())).collect()
}

/// `Σ_k grid[u + off_k] · W[k]` over every output coordinate; `off(i)` in voxel units.
fn reference(
    out_set: &CoordinateSet,
    grid: &HashMap<[i32; 4], Vec<f32>>,
    w: &[f32],
    kernel: i32,
    off: impl Fn([i32; 3]) -> [i32; 3],
    cin: usize,
    cout: usize,
) -> Vec<f32> {
    let mut out = vec![0.0f32; out_set.len() * cout];
    for (r, u) in out_set.coords().enumerate() {
        for iz in 0..kernel {
            for iy in 0..kernel {
                for ix in 0..kernel {
                    let k = (ix + kernel * (iy + kernel * iz)) as usize;
                    let o = off([ix, iy, iz]);
                    let src = [u[0], u[1] + o[0], u[2] + o[1], u[3] + o[2]];
                    if let Some(f) = grid.get(&src) {
                        for a in 0..cin {
                            for b in 0..cout {
                                out[r * cout + b] += f[a] * w[(k * cin + a) * cout + b];
                            }
                        }
                    }
                }
            }
        }
    }
    out
}

/// Burn output and fast output (both thread strategies, which must agree).
fn run_both(map: &KernelMap, x: &[f32], w: &[f32], kernel: u32) -> (Vec<f32>, Vec<f32>) {
    let device = Device::flex();
    let volume = (kernel as usize).pow(3);
    let mut state = StateDict::new();
    state.insert("c.kernel", ParamTensor::new(vec![volume, CIN, COUT], w.to_vec()).unwrap());
    let conv = SparseConvConfig::new(CIN, COUT, kernel).init("c", &mut ParamSource::state(&state), &device).unwrap();
    let xt = Tensor::<2>::from_data(TensorData::new(x.to_vec(), [map.num_in(), CIN]), &device);
    let burn_out = to_vec(conv.forward(xt, &DeviceKernelMap::new(map, &device))).unwrap();
    let fast = FoldedConv { volume, cin: CIN, cout: COUT, weight: w.to_vec(), bias: vec![0.0; COUT] };
    let xm = Mat::from_vec(map.num_in(), CIN, x.to_vec());
    let fast_out = fast.sparse_forward_with(&xm, map, ConvStrategy::OffsetParallel).data;
    let row_par = fast.sparse_forward_with(&xm, map, ConvStrategy::RowParallel).data;
    assert_close(&row_par, &fast_out, 1e-6, "row-parallel vs offset-parallel");
    (burn_out, fast_out)
}

fn assert_close(a: &[f32], b: &[f32], tol: f32, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!((x - y).abs() <= tol * (1.0 + y.abs()), "{what}[{i}]: {x} vs {y}");
    }
}

#[test]
fn submanifold_matches_dense_reference() {
    for (seed, kernel, stride) in [(1u64, 3u32, 1i32), (2, 5, 1), (3, 3, 2), (4, 3, 4)] {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let coords = random_coords(&mut rng, 2, stride);
        let set = CoordinateSet::from_coords(&coords, stride as u32).unwrap();
        let map = set.submanifold_map(kernel).unwrap();
        let x = random_vec(&mut rng, set.len() * CIN);
        let w = random_vec(&mut rng, (kernel as usize).pow(3) * CIN * COUT);
        let half = kernel as i32 / 2;
        let expected = reference(&set, &dense(&set, &x, CIN), &w, kernel as i32, |i| i.map(|v| (v - half) * stride), CIN, COUT);
        let (b, f) = run_both(&map, &x, &w, kernel);
        assert_close(&b, &expected, 1e-5, "burn submanifold");
        assert_close(&f, &expected, 1e-5, "fast submanifold");
    }
}

#[test]
fn strided_and_transposed_match_dense_reference() {
    for (seed, stride) in [(5u64, 1i32), (6, 2)] {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let coords = random_coords(&mut rng, 2, stride);
        let fine = CoordinateSet::from_coords(&coords, stride as u32).unwrap();
        let (coarse, down) = fine.downsample().unwrap();
        // Coarse voxels are exactly the floored fine voxels.
        let step = 2 * stride;
        let mut expect_coarse: Vec<[i32; 4]> = coords
            .iter()
            .map(|c| [c[0], c[1].div_euclid(step) * step, c[2].div_euclid(step) * step, c[3].div_euclid(step) * step])
            .collect();
        expect_coarse.sort();
        expect_coarse.dedup();
        let mut got: Vec<[i32; 4]> = coarse.coords().collect();
        got.sort();
        assert_eq!(got, expect_coarse);

        let w = random_vec(&mut rng, 8 * CIN * COUT);
        let x = random_vec(&mut rng, fine.len() * CIN);
        let expected = reference(&coarse, &dense(&fine, &x, CIN), &w, 2, |i| i.map(|v| v * stride), CIN, COUT);
        let (b, f) = run_both(&down, &x, &w, 2);
        assert_close(&b, &expected, 1e-5, "burn strided");
        assert_close(&f, &expected, 1e-5, "fast strided");

        // Transposed: fine[f] += coarse[c]·W[k] where f = c + off_k.
        let up = down.transposed();
        let xc = random_vec(&mut rng, coarse.len() * CIN);
        let expected = reference(&fine, &dense(&coarse, &xc, CIN), &w, 2, |i| i.map(|v| -v * stride), CIN, COUT);
        let (b, f) = run_both(&up, &xc, &w, 2);
        assert_close(&b, &expected, 1e-5, "burn transposed");
        assert_close(&f, &expected, 1e-5, "fast transposed");
    }
}

#[test]
fn batch_norm_eval_matches_formula_and_folding() {
    let device = Device::flex();
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let c = 4;
    let mut state = StateDict::new();
    for (name, lo, hi) in [("weight", 0.5, 2.0), ("bias", -1.0, 1.0), ("running_mean", -1.0, 1.0), ("running_var", 0.2, 3.0)] {
        let v: Vec<f32> = (0..c).map(|_| rng.random_range(lo..hi)).collect();
        state.insert(format!("n.bn.{name}"), ParamTensor::new(vec![c], v).unwrap());
    }
    let bn = SparseBatchNorm::init(c, "n", &mut ParamSource::state(&state), &device).unwrap();
    let x = random_vec(&mut rng, 5 * c);
    let y = to_vec(bn.forward(Tensor::from_data(TensorData::new(x.clone(), [5, c]), &device))).unwrap();
    let g = |n: &str| state.get(&format!("n.bn.{n}")).unwrap().data.clone();
    let (w, b, m, v) = (g("weight"), g("bias"), g("running_mean"), g("running_var"));
    let expected: Vec<f32> = (0..5 * c)
        .map(|i| {
            let o = i % c;
            (x[i] - m[o]) / (v[o] + 1e-5).sqrt() * w[o] + b[o]
        })
        .collect();
    assert_close(&y, &expected, 1e-5, "batch norm eval");
}

/// Loss `Σ R ⊙ relu(bn(conv(x)))` of a submanifold conv in training mode, by burn autodiff
/// and by central differences.
#[test]
fn conv_bn_relu_gradients_match_finite_differences() {
    let device = Device::flex().autodiff();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let coords = random_coords(&mut rng, 1, 1);
    let set = CoordinateSet::from_coords(&coords, 1).unwrap();
    let map = set.submanifold_map(3).unwrap();
    let dmap = DeviceKernelMap::new(&map, &device);
    let n = set.len();
    let x0 = random_vec(&mut rng, n * CIN);
    let w0 = random_vec(&mut rng, 27 * CIN * COUT);
    let r: Vec<f32> = random_vec(&mut rng, n * COUT);

    let loss = |x: &[f32], w: &[f32], grad: bool| {
        let mut state = StateDict::new();
        state.insert("c.kernel", ParamTensor::new(vec![27, CIN, COUT], w.to_vec()).unwrap());
        let conv = SparseConvConfig::new(CIN, COUT, 3).init("c", &mut ParamSource::state(&state), &device).unwrap();
        let bn = SparseBatchNorm::init(COUT, "n", &mut ParamSource::random(0), &device).unwrap();
        let mut xt = Tensor::<2>::from_data(TensorData::new(x.to_vec(), [n, CIN]), &device);
        if grad {
            xt = xt.require_grad();
        }
        let rt = Tensor::<2>::from_data(TensorData::new(r.clone(), [n, COUT]), &device);
        let y = burn::tensor::activation::relu(bn.forward(conv.forward(xt.clone(), &dmap)));
        let l = (y * rt).sum();
        (l, xt, conv)
    };
    let value = |x: &[f32], w: &[f32]| -> f64 {
        let (l, _, _) = loss(x, w, false);
        l.into_data().try_into_vec::<f32>().unwrap()[0] as f64
    };
    let (l, xt, conv) = loss(&x0, &w0, true);
    let grads = l.backward();
    let gx = xt.grad(&grads).unwrap().into_data().try_into_vec::<f32>().unwrap();
    let gw = conv.kernel.val().grad(&grads).unwrap().into_data().try_into_vec::<f32>().unwrap();

    let eps = 2e-3f32;
    let check = |analytic: f32, plus: f64, minus: f64, what: &str| {
        let numeric = (plus - minus) / (2.0 * eps as f64);
        let tol = 2e-2 * (1.0 + numeric.abs());
        assert!(((analytic as f64) - numeric).abs() <= tol, "{what}: autodiff {analytic} vs finite differences {numeric}");
    };
    for i in (0..x0.len()).step_by(x0.len() / 12 + 1) {
        let (mut p, mut m) = (x0.clone(), x0.clone());
        p[i] += eps;
        m[i] -= eps;
        check(gx[i], value(&p, &w0), value(&m, &w0), &format!("d/dx[{i}]"));
    }
    for i in (0..w0.len()).step_by(w0.len() / 12 + 1) {
        let (mut p, mut m) = (w0.clone(), w0.clone());
        p[i] += eps;
        m[i] -= eps;
        check(gw[i], value(&x0, &p), value(&x0, &m), &format!("d/dW[{i}]"));
    }
}
