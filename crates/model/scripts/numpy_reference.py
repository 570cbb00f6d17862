#!/usr/bin/env python3
"""Numpy (not torch) reference of a tiny MultiGraspNet backbone + point heads with GSNet's
state-dict names and MinkowskiEngine's kernel layout (SPEC §3), for the import test
`tests/numpy_reference.rs`.

Conventions reproduced independently of the Rust code:
  * voxel coordinates floor(xyz / 0.005) (in float64), one voxel per occupied cell;
  * stride-s coordinates are multiples of s; the stride-2s parent of u is floor(u / 2s) * 2s;
  * kernel tensor [K^3, in, out] (1x1: [in, out]), offset index k = ix + K*(iy + K*iz);
    odd K: offset (i - K//2) * s; even K: offset i * s; out[u] += in[u + offset_k] @ W[k];
  * a transposed conv uses the strided pairs swapped: fine[u] += coarse[parent(u)] @ W[k(u)];
  * MinkowskiBatchNorm (eval) = (x - mean) / sqrt(var + 1e-5) * weight + bias;
  * MinkUNet14D forward as in MinkowskiEngine's minkunet.py (cat(up, skip), BasicBlock).

Usage (numpy + safetensors from PyPI, in a venv):
  python3 -m venv /var/tmp/mg-model-venv && /var/tmp/mg-model-venv/bin/pip install numpy safetensors
  /var/tmp/mg-model-venv/bin/python crates/model/scripts/numpy_reference.py crates/model/tests/fixtures
Writes tiny_weights.safetensors (f16 weights, the values used below) and
tiny_expected.safetensors (points, per-point backbone features and head logits, f32).
"""
import sys
from pathlib import Path

import numpy as np
from safetensors.numpy import save_file

VOXEL = np.float64(np.float32(0.005))
INIT_DIM = 8
PLANES = [8, 8, 16, 32, 24, 24, 24, 24]  # MinkUNet14D widths x 0.125, rounded to multiples of 8
OUT = 16                                  # backbone.out_channels of the tiny config
GRASPABLE_ROWS, SELECTOR_ROWS = 4, 3
EPS = 1e-5
rng = np.random.default_rng(20261213)
W = {}


def param(name, shape, scale):
    # f16-representable values, so the f16 file holds exactly what is computed with.
    W[name] = (rng.uniform(-scale, scale, size=shape)).astype(np.float16)
    return W[name].astype(np.float64)


def conv(name, cin, cout, k):
    vol = k ** 3
    shape = (cin, cout) if vol == 1 else (vol, cin, cout)
    w = param(f"{name}.kernel", shape, np.sqrt(6.0 / (vol * cin)))
    return w.reshape(vol, cin, cout)


def bn(name, c):
    return (param(f"{name}.bn.weight", (c,), 1.0) * 0.5 + 1.0,
            param(f"{name}.bn.bias", (c,), 0.5),
            param(f"{name}.bn.running_mean", (c,), 0.5),
            np.abs(param(f"{name}.bn.running_var", (c,), 1.0)) + 0.5)


def fix_bn(name, vals):
    # Store exactly the transformed BN values that the forward uses.
    for suffix, v in zip(("weight", "bias", "running_mean", "running_var"), vals):
        W[f"{name}.bn.{suffix}"] = v.astype(np.float16)
    return tuple(W[f"{name}.bn.{s}"].astype(np.float64) for s in ("weight", "bias", "running_mean", "running_var"))


def bn_apply(x, p):
    g, b, m, v = p
    return (x - m) / np.sqrt(v + EPS) * g + b


def relu(x):
    return np.maximum(x, 0.0)


class Level:
    def __init__(self, coords, stride):
        self.coords = [tuple(c) for c in coords]
        self.index = {c: i for i, c in enumerate(self.coords)}
        self.stride = stride


def submanifold(level, x, w, k):
    out = np.zeros((len(level.coords), w.shape[2]))
    h = k // 2
    s = level.stride
    for r, (b, cx, cy, cz) in enumerate(level.coords):
        for iz in range(k):
            for iy in range(k):
                for ix in range(k):
                    j = level.index.get((b, cx + (ix - h) * s, cy + (iy - h) * s, cz + (iz - h) * s))
                    if j is not None:
                        out[r] += x[j] @ w[ix + k * (iy + k * iz)]
    return out


def parent(c, s):
    b, x, y, z = c
    p = tuple(v // (2 * s) * (2 * s) for v in (x, y, z))
    d = tuple((v - q) // s for v, q in zip((x, y, z), p))
    return (b,) + p, d[0] + 2 * (d[1] + 2 * d[2])


def strided(fine, coarse, x, w):
    out = np.zeros((len(coarse.coords), w.shape[2]))
    for i, c in enumerate(fine.coords):
        p, k = parent(c, fine.stride)
        out[coarse.index[p]] += x[i] @ w[k]
    return out


def transposed(coarse, fine, x, w):
    out = np.zeros((len(fine.coords), w.shape[2]))
    for i, c in enumerate(fine.coords):
        p, k = parent(c, fine.stride)
        out[i] += x[coarse.index[p]] @ w[k]
    return out


def block(name, level, x, cin, cout):
    w1 = conv(f"{name}.conv1", cin, cout, 3); n1 = fix_bn(f"{name}.norm1", bn(f"{name}.norm1", cout))
    w2 = conv(f"{name}.conv2", cout, cout, 3); n2 = fix_bn(f"{name}.norm2", bn(f"{name}.norm2", cout))
    if cin != cout:
        wd = conv(f"{name}.downsample.0", cin, cout, 1)
        nd = fix_bn(f"{name}.downsample.1", bn(f"{name}.downsample.1", cout))
        res = bn_apply(x @ wd[0], nd)
    else:
        res = x
    h = relu(bn_apply(submanifold(level, x, w1, 3), n1))
    h = bn_apply(submanifold(level, h, w2, 3), n2)
    return relu(h + res)


def main(out_dir):
    out_dir = Path(out_dir)
    # A small table-top patch: a plane and a box, jittered inside their voxels.
    cells = set()
    for x in range(14):
        for y in range(14):
            cells.add((x, y, 0))
    for x in range(4, 9):
        for y in range(5, 10):
            for z in range(1, 6):
                if x in (4, 8) or y in (5, 9) or z == 5:
                    cells.add((x, y, z))
    cells = sorted(cells)
    pts = []
    for c in cells:
        for _ in range(rng.integers(1, 3)):
            pts.append((np.array(c) + 0.5 + rng.uniform(-0.3, 0.3, 3)) * VOXEL + np.array([-0.02, 0.01, 0.55]))
    pts = np.array(pts, dtype=np.float32)
    rng.shuffle(pts)
    vox = np.floor(pts.astype(np.float64) * (1.0 / VOXEL)).astype(np.int64)
    keys = {}
    p2v = np.zeros(len(pts), dtype=np.int64)
    for i, v in enumerate(map(tuple, vox)):
        p2v[i] = keys.setdefault((0,) + v, len(keys))
    levels = [Level(list(keys.keys()), 1)]
    for _ in range(4):
        prev = levels[-1]
        coarse = sorted({parent(c, prev.stride)[0] for c in prev.coords})
        levels.append(Level(coarse, prev.stride * 2))

    x = np.ones((len(levels[0].coords), 3))
    h = relu(bn_apply(submanifold(levels[0], x, conv("backbone.conv0p1s1", 3, INIT_DIM, 5), 5),
                      fix_bn("backbone.bn0", bn("backbone.bn0", INIT_DIM))))
    skips = [h]
    names = [("conv1p1s2", "bn1"), ("conv2p2s2", "bn2"), ("conv3p4s2", "bn3"), ("conv4p8s2", "bn4")]
    for i, (cn, bnn) in enumerate(names):
        c = INIT_DIM if i == 0 else PLANES[i - 1]
        w = conv(f"backbone.{cn}", c, c, 2)
        h = relu(bn_apply(strided(levels[i], levels[i + 1], h, w), fix_bn(f"backbone.{bnn}", bn(f"backbone.{bnn}", c))))
        h = block(f"backbone.block{i + 1}.0", levels[i + 1], h, c, PLANES[i])
        if i < 3:
            skips.append(h)
    ups = [("convtr4p16s2", "bntr4"), ("convtr5p8s2", "bntr5"), ("convtr6p4s2", "bntr6"), ("convtr7p2s2", "bntr7")]
    skip_c = [PLANES[2], PLANES[1], PLANES[0], INIT_DIM]
    for j, (cn, bnn) in enumerate(ups):
        lvl = 3 - j
        cin = PLANES[3] if j == 0 else PLANES[3 + j]
        cout = PLANES[4 + j]
        w = conv(f"backbone.{cn}", cin, cout, 2)
        h = relu(bn_apply(transposed(levels[lvl + 1], levels[lvl], h, w), fix_bn(f"backbone.{bnn}", bn(f"backbone.{bnn}", cout))))
        h = np.concatenate([h, skips[lvl]], axis=1)
        h = block(f"backbone.block{j + 5}.0", levels[lvl], h, cout + skip_c[j], cout)
    wf = conv("backbone.final", PLANES[7], OUT, 1)
    bf = param("backbone.final.bias", (1, OUT), 0.1)
    feats = h @ wf[0] + bf
    gw = param("graspable.conv_graspable.weight", (GRASPABLE_ROWS, OUT, 1), 0.25)
    gb = param("graspable.conv_graspable.bias", (GRASPABLE_ROWS,), 0.25)
    sw = param("selector.conv_selector.weight", (SELECTOR_ROWS, OUT, 1), 0.25)
    sb = param("selector.conv_selector.bias", (SELECTOR_ROWS,), 0.25)
    graspable = feats @ gw[:, :, 0].T + gb
    selector = feats @ sw[:, :, 0].T + sb

    save_file({k: np.ascontiguousarray(v) for k, v in W.items()}, str(out_dir / "tiny_weights.safetensors"))
    save_file({
        "points": pts,
        "features": feats[p2v].astype(np.float32),
        "graspable": graspable[p2v].astype(np.float32),
        "selector": selector[p2v].astype(np.float32),
        "level_sizes": np.array([len(l.coords) for l in levels], dtype=np.int64),
    }, str(out_dir / "tiny_expected.safetensors"))
    print(f"{len(pts)} points, voxels per level {[len(l.coords) for l in levels]}, "
          f"{sum(v.size for v in W.values())} weights")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "crates/model/tests/fixtures")
