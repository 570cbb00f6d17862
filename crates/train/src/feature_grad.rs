//! The tasks' gradients at the backbone features, kept factored until they are combined.
//!
//! Every task reaches the features through the point heads, which are 1×1 convolutions: a
//! task's gradient there is its gradient at the heads' logits (`rows × K`, K = 7) times the
//! heads' weights (`K × F`). The parallel task also reaches the seeds the refiner reads, a
//! few hundred rows. Norms and inner products for the balance and PCGrad then come from the
//! heads' Gram matrix (`K × K`) and those rows, and only the combined gradient is formed as
//! a `rows × F` matrix, once: forming each task's gradient, measuring it and combining it
//! took about ten passes over `rows × F` per task. The reference path (burn's composed
//! operations, `--no-fast-ops`) keeps the formed gradients ([`FeatureGrad::Dense`]).

use std::collections::BTreeMap;

/// The point heads' weights stacked, `K × F` row-major (row k: the weights of logit k), and
/// their Gram matrix.
pub struct HeadWeights {
    k: usize,
    f: usize,
    w: Vec<f32>,
    /// `W Wᵀ`, `K × K`.
    gram: Vec<f64>,
}

impl HeadWeights {
    /// `w`: `k × f` row-major.
    pub fn new(w: Vec<f32>, k: usize, f: usize) -> Self {
        assert_eq!(w.len(), k * f, "head weights are {k} × {f}");
        let mut gram = vec![0.0f64; k * k];
        for a in 0..k {
            for b in a..k {
                let d = dot64(&w[a * f..(a + 1) * f], &w[b * f..(b + 1) * f]);
                gram[a * k + b] = d;
                gram[b * k + a] = d;
            }
        }
        Self { k, f, w, gram }
    }

    /// Logits per row (K).
    pub fn logits(&self) -> usize {
        self.k
    }

    /// Feature channels (F).
    pub fn channels(&self) -> usize {
        self.f
    }

    /// `d · W` for one row of logit gradients, added onto `out` (F).
    fn add_row(&self, d: &[f32], out: &mut [f32]) {
        for (k, &c) in d.iter().enumerate() {
            if c != 0.0 {
                for (o, &w) in out.iter_mut().zip(&self.w[k * self.f..(k + 1) * self.f]) {
                    *o += c * w;
                }
            }
        }
    }
}

/// Gradient rows outside the heads (the refiner's seeds): unique feature rows, ascending.
pub struct SeedRows {
    rows: Vec<u32>,
    /// `rows.len() × F`.
    values: Vec<f32>,
    /// `values · Wᵀ`, `rows.len() × K`: the rows' inner products with each head's weights.
    proj: Vec<f64>,
}

impl SeedRows {
    /// Gradient `grad` (`rows.len() × F`) at the feature rows `rows`, which may repeat
    /// (two seeds in one voxel): repeated rows are summed.
    pub fn new(rows: &[u32], grad: &[f32], heads: &HeadWeights) -> Self {
        let f = heads.f;
        assert_eq!(grad.len(), rows.len() * f, "seed gradient is {} × {f}", rows.len());
        let mut unique: BTreeMap<u32, Vec<f32>> = BTreeMap::new();
        for (i, &r) in rows.iter().enumerate() {
            let acc = unique.entry(r).or_insert_with(|| vec![0.0; f]);
            for (a, &g) in acc.iter_mut().zip(&grad[i * f..(i + 1) * f]) {
                *a += g;
            }
        }
        let rows: Vec<u32> = unique.keys().copied().collect();
        let values: Vec<f32> = unique.into_values().flatten().collect();
        let proj = values.chunks_exact(f).flat_map(|v| (0..heads.k).map(move |k| dot64(v, &heads.w[k * f..(k + 1) * f]))).collect();
        Self { rows, values, proj }
    }
}

/// One task's gradient at the features.
pub enum FeatureGrad {
    /// `logits · W` plus the seed rows.
    Factored {
        /// `rows × K` row-major.
        logits: Vec<f32>,
        seeds: Option<SeedRows>,
    },
    /// Formed: `rows × F` row-major.
    Dense(Vec<f32>),
}

impl FeatureGrad {
    /// `logits`: the task's gradient at the heads' logits, `rows × K`.
    pub fn factored(logits: Vec<f32>, seeds: Option<SeedRows>, heads: &HeadWeights) -> Self {
        assert_eq!(logits.len() % heads.k, 0, "logit gradient rows have {} columns", heads.k);
        Self::Factored { logits, seeds }
    }

    fn rows(&self, heads: &HeadWeights) -> usize {
        match self {
            Self::Factored { logits, .. } => logits.len() / heads.k,
            Self::Dense(g) => g.len() / heads.f,
        }
    }

    /// The inner product of the two gradients as `rows × F` matrices.
    pub fn dot(&self, other: &Self, heads: &HeadWeights) -> f64 {
        assert_eq!(self.rows(heads), other.rows(heads), "gradients of different frames");
        match (self, other) {
            (Self::Factored { logits: a, seeds: sa }, Self::Factored { logits: b, seeds: sb }) => {
                factored_dot(a, sa.as_ref(), b, sb.as_ref(), heads)
            }
            (Self::Dense(a), Self::Dense(b)) => dot64(a, b),
            (a, b) => dot64(&combine(&[(1.0, a)], heads), &combine(&[(1.0, b)], heads)),
        }
    }

    /// The L2 norm of the gradient as a `rows × F` matrix.
    pub fn norm(&self, heads: &HeadWeights) -> f64 {
        self.dot(self, heads).max(0.0).sqrt()
    }
}

/// `⟨a·W + seeds_a, b·W + seeds_b⟩` through the heads' Gram matrix.
fn factored_dot(a: &[f32], seeds_a: Option<&SeedRows>, b: &[f32], seeds_b: Option<&SeedRows>, heads: &HeadWeights) -> f64 {
    let k = heads.k;
    let mut sum = 0.0f64;
    for (ra, rb) in a.chunks_exact(k).zip(b.chunks_exact(k)) {
        for (i, &ai) in ra.iter().enumerate() {
            if ai != 0.0 {
                let gb: f64 = rb.iter().enumerate().map(|(j, &bj)| heads.gram[i * k + j] * f64::from(bj)).sum();
                sum += f64::from(ai) * gb;
            }
        }
    }
    // A seed row against the other gradient's logits · W: its projections onto the heads.
    let cross = |s: &SeedRows, dense: &[f32]| -> f64 {
        s.rows
            .iter()
            .zip(s.proj.chunks_exact(k))
            .map(|(&r, p)| {
                let d = &dense[r as usize * k..(r as usize + 1) * k];
                d.iter().zip(p).map(|(&x, &y)| f64::from(x) * y).sum::<f64>()
            })
            .sum()
    };
    if let Some(s) = seeds_a {
        sum += cross(s, b);
    }
    if let Some(s) = seeds_b {
        sum += cross(s, a);
    }
    if let (Some(sa), Some(sb)) = (seeds_a, seeds_b) {
        sum += seed_dot(sa, sb, heads.f);
    }
    sum
}

/// `Σ c_t g_t` as a `rows × F` row-major matrix: the one place a gradient at the features is
/// formed.
pub fn combine(terms: &[(f32, &FeatureGrad)], heads: &HeadWeights) -> Vec<f32> {
    let (k, f) = (heads.k, heads.f);
    let rows = terms.first().map_or(0, |(_, g)| g.rows(heads));
    let mut d = vec![0.0f32; rows * k];
    let mut out = vec![0.0f32; rows * f];
    for (c, g) in terms {
        assert_eq!(g.rows(heads), rows, "gradients of different frames");
        match g {
            FeatureGrad::Factored { logits, .. } => d.iter_mut().zip(logits).for_each(|(x, &y)| *x += c * y),
            FeatureGrad::Dense(g) => out.iter_mut().zip(g).for_each(|(x, &y)| *x += c * y),
        }
    }
    if terms.iter().any(|(_, g)| matches!(g, FeatureGrad::Factored { .. })) {
        for (o, di) in out.chunks_exact_mut(f).zip(d.chunks_exact(k)) {
            heads.add_row(di, o);
        }
    }
    for (c, g) in terms {
        if let FeatureGrad::Factored { seeds: Some(s), .. } = g {
            for (&r, v) in s.rows.iter().zip(s.values.chunks_exact(f)) {
                for (o, &x) in out[r as usize * f..(r as usize + 1) * f].iter_mut().zip(v) {
                    *o += c * x;
                }
            }
        }
    }
    out
}

fn dot64(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(&x, &y)| f64::from(x) * f64::from(y)).sum()
}

/// Inner product of two sets of seed rows (both ascending).
fn seed_dot(a: &SeedRows, b: &SeedRows, f: usize) -> f64 {
    let (mut i, mut j, mut sum) = (0, 0, 0.0);
    while i < a.rows.len() && j < b.rows.len() {
        match a.rows[i].cmp(&b.rows[j]) {
            std::cmp::Ordering::Less => i += 1,
            std::cmp::Ordering::Greater => j += 1,
            std::cmp::Ordering::Equal => {
                sum += dot64(&a.values[i * f..(i + 1) * f], &b.values[j * f..(j + 1) * f]);
                i += 1;
                j += 1;
            }
        }
    }
    sum
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The gradient formed densely, the way the factored form stands for it.
    fn dense(g: &FeatureGrad, heads: &HeadWeights) -> Vec<f32> {
        combine(&[(1.0, g)], heads)
    }

    fn dense_dot(a: &[f32], b: &[f32]) -> f64 {
        dot64(a, b)
    }

    fn case(rows: usize, k: usize, f: usize, seed_rows: &[u32], values: &[f32]) -> (HeadWeights, Vec<FeatureGrad>) {
        let v = |i: usize, salt: usize| values[(i * 7 + salt * 13) % values.len()];
        let heads = HeadWeights::new((0..k * f).map(|i| v(i, 0)).collect(), k, f);
        let seed_grad: Vec<f32> = (0..seed_rows.len() * f).map(|i| v(i, 3)).collect();
        let grads = vec![
            FeatureGrad::factored((0..rows * k).map(|i| v(i, 1)).collect(), Some(SeedRows::new(seed_rows, &seed_grad, &heads)), &heads),
            FeatureGrad::factored((0..rows * k).map(|i| v(i, 2)).collect(), None, &heads),
            FeatureGrad::factored(
                (0..rows * k).map(|i| v(i, 4)).collect(),
                Some(SeedRows::new(&seed_rows[..seed_rows.len() / 2], &seed_grad[..seed_rows.len() / 2 * f], &heads)),
                &heads,
            ),
        ];
        (heads, grads)
    }

    proptest! {
        /// Inner products, norms and the combination against the gradients formed densely,
        /// with repeated seed rows and seed rows shared between two gradients.
        #[test]
        fn factored_gradients_match_the_dense_ones(
            rows in 1usize..12,
            k in 1usize..8,
            f in 1usize..20,
            seeds in proptest::collection::vec(0u32..12, 0..10),
            values in proptest::collection::vec(-2.0f32..2.0, 16..64),
            c in proptest::collection::vec(-3.0f32..3.0, 3),
        ) {
            let seeds: Vec<u32> = seeds.into_iter().map(|r| r % rows as u32).collect();
            let (heads, g) = case(rows, k, f, &seeds, &values);
            let d: Vec<Vec<f32>> = g.iter().map(|x| dense(x, &heads)).collect();
            // Each seed row is the sum of its repeats, on top of logits · W.
            let mut want = vec![0.0f32; rows * f];
            for r in 0..rows {
                for j in 0..f {
                    let FeatureGrad::Factored { logits, .. } = &g[0] else { unreachable!() };
                    want[r * f + j] = (0..k).map(|i| logits[r * k + i] * heads.w[i * f + j]).sum();
                }
            }
            let seed_grad: Vec<f32> = (0..seeds.len() * f).map(|i| values[(i * 7 + 39) % values.len()]).collect();
            for (i, &r) in seeds.iter().enumerate() {
                for j in 0..f {
                    want[r as usize * f + j] += seed_grad[i * f + j];
                }
            }
            for (a, b) in d[0].iter().zip(&want) {
                prop_assert!((a - b).abs() <= 1e-4 * (1.0 + b.abs()), "{a} vs {b}");
            }
            for a in 0..3 {
                for b in 0..3 {
                    let (got, exp) = (g[a].dot(&g[b], &heads), dense_dot(&d[a], &d[b]));
                    prop_assert!((got - exp).abs() <= 1e-4 * (1.0 + exp.abs()), "{a}·{b}: {got} vs {exp}");
                }
                let n = dense_dot(&d[a], &d[a]).sqrt();
                prop_assert!((g[a].norm(&heads) - n).abs() <= 1e-4 * (1.0 + n));
            }
            let mixed = combine(&[(c[0], &g[0]), (c[1], &g[1]), (c[2], &g[2])], &heads);
            // The formed gradients give the same combination and inner products.
            let formed: Vec<FeatureGrad> = d.iter().map(|x| FeatureGrad::Dense(x.clone())).collect();
            let formed_mixed = combine(&[(c[0], &formed[0]), (c[1], &formed[1]), (c[2], &formed[2])], &heads);
            for (i, (m, fm)) in mixed.iter().zip(&formed_mixed).enumerate() {
                let exp = c[0] * d[0][i] + c[1] * d[1][i] + c[2] * d[2][i];
                prop_assert!((m - exp).abs() <= 1e-4 * (1.0 + exp.abs()), "{m} vs {exp}");
                prop_assert!((fm - exp).abs() <= 1e-4 * (1.0 + exp.abs()), "{fm} vs {exp}");
            }
            let (got, exp) = (formed[0].dot(&g[1], &heads), g[0].dot(&g[1], &heads));
            prop_assert!((got - exp).abs() <= 1e-4 * (1.0 + exp.abs()), "mixed forms: {got} vs {exp}");
        }
    }

    #[test]
    fn a_hand_computed_case() {
        // W = [[1, 0], [1, 1]]: logits (1, 2) → 1·(1, 0) + 2·(1, 1) = (3, 2); the seed row
        // adds (0.5, −1) twice (repeated) on row 0 → (4, 0). Norm² = 16; with g2 = logits
        // (0, 1) on row 0 → (1, 1): dot 4.
        let heads = HeadWeights::new(vec![1.0, 0.0, 1.0, 1.0], 2, 2);
        let seeds = SeedRows::new(&[0, 0], &[0.5, -1.0, 0.5, -1.0], &heads);
        let g1 = FeatureGrad::factored(vec![1.0, 2.0], Some(seeds), &heads);
        let g2 = FeatureGrad::factored(vec![0.0, 1.0], None, &heads);
        assert_eq!(combine(&[(1.0, &g1)], &heads), vec![4.0, 0.0]);
        assert!((g1.norm(&heads) - 4.0).abs() < 1e-12);
        assert!((g1.dot(&g2, &heads) - 4.0).abs() < 1e-12);
        assert_eq!(combine(&[(1.0, &g1), (-2.0, &g2)], &heads), vec![2.0, -2.0]);
    }
}
