//! Kernel bases and their kernel-PCA projections (the finite-dimensional kernel descriptors).
//!
//! Every KDES family here has a joint kernel that is a product `k_A(x, x') k_B(y, y')` of two
//! Gaussian kernels on two attributes of a pixel (orientation x position, pattern x position,
//! normal angle x spin coordinates, distance x nothing). The joint basis kernel matrix over the
//! grid basis is therefore the Kronecker product `K_A ⊗ K_B`, whose eigenpairs are
//! `(λ_a μ_b, u_a ⊗ v_b)`. The KDES projection keeps the top `D` of them by eigenvalue and
//! scales each by `(λ_a μ_b)^(-1/2)` (Bo et al. 2010, eq. 11: `α^T K α = 1`), so
//!
//! `F_k(P) = (λ_a μ_b)^(-1/2) Σ_z w_z (u_a · φ_A(x_z)) (v_b · φ_B(y_z))`, with `(a, b) = pair k`.
//!
//! That is the same vector the 2,500x2,500 (or 6,400x6,400) eigendecomposition would give (up to
//! the order and sign of eigenvectors with tied eigenvalues), computed in milliseconds. The two
//! projected factors are tabulated ([`Table`]) so a pixel costs `2 D` multiply-adds.

use crate::DescriptorError;

/// Gaussian kernel `exp(-γ |a - b|²)`.
pub(crate) fn gauss(gamma: f64, a: &[f64], b: &[f64]) -> f64 {
    let d2: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum();
    (-gamma * d2).exp()
}

/// Eigendecomposition of a symmetric matrix, eigenvalues in decreasing order; each eigenvector's
/// largest-magnitude component is made positive so the result does not depend on the solver's
/// sign choice.
#[derive(Clone)]
pub(crate) struct Eig {
    pub vals: Vec<f64>,
    /// `vecs[i]` is the eigenvector of `vals[i]`.
    pub vecs: Vec<Vec<f64>>,
}

pub(crate) fn sym_eig(n: usize, f: impl Fn(usize, usize) -> f64) -> Result<Eig, DescriptorError> {
    let m = faer::Mat::<f64>::from_fn(n, n, f);
    let e = m
        .self_adjoint_eigen(faer::Side::Lower)
        .map_err(|e| DescriptorError::Numeric(format!("eigendecomposition failed: {e:?}")))?;
    let s = e.S().column_vector();
    let u = e.U();
    let mut vals = Vec::with_capacity(n);
    let mut vecs = Vec::with_capacity(n);
    for idx in (0..n).rev() {
        vals.push(s[idx]);
        let mut v: Vec<f64> = (0..n).map(|r| u[(r, idx)]).collect();
        let mut best = 0usize;
        for (i, x) in v.iter().enumerate() {
            if x.abs() > v[best].abs() + 1e-12 {
                best = i;
            }
        }
        if v.get(best).copied().unwrap_or(0.0) < 0.0 {
            v.iter_mut().for_each(|x| *x = -*x);
        }
        vecs.push(v);
    }
    if vals.iter().any(|v| !v.is_finite()) {
        return Err(DescriptorError::Numeric("non-finite eigenvalue".into()));
    }
    Ok(vals_vecs(vals, vecs))
}

fn vals_vecs(vals: Vec<f64>, vecs: Vec<Vec<f64>>) -> Eig {
    Eig { vals, vecs }
}

/// A finite set of basis points with a Gaussian kernel, and the eigendecomposition of its
/// kernel matrix.
#[derive(Clone)]
pub(crate) struct Basis {
    pub points: Vec<Vec<f64>>,
    pub gamma: f64,
    pub eig: Eig,
}

impl Basis {
    pub fn new(points: Vec<Vec<f64>>, gamma: f64) -> Result<Self, DescriptorError> {
        let n = points.len();
        let eig = sym_eig(n, |i, j| gauss(gamma, &points[i], &points[j]))?;
        Ok(Self { points, gamma, eig })
    }

    /// A one-point basis with a constant kernel: the neutral factor of a one-attribute family.
    pub fn trivial() -> Self {
        Self {
            points: vec![vec![0.0]],
            gamma: 0.0,
            eig: Eig {
                vals: vec![1.0],
                vecs: vec![vec![1.0]],
            },
        }
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// `φ(x)`: the kernel between `x` and every basis point.
    pub fn phi(&self, x: &[f64]) -> Vec<f64> {
        self.points
            .iter()
            .map(|p| gauss(self.gamma, p, x))
            .collect()
    }
}

/// A grid basis `ga × gb` (row-major, first coordinate slowest) with a Gaussian kernel. Its
/// kernel matrix is `K_a ⊗ K_b` for the 1-D bases `ga` and `gb`, so its eigenpairs are built as
/// Kronecker products `(μ_i ν_j, u_i ⊗ v_j)` of the 1-D ones: every eigenvector is separable,
/// which lets the dense families sum a patch row by row (see
/// [`crate::extract::dense_family`]) and keeps the spin tables small. A general solver on the
/// 2-D matrix may return any rotation within tied eigenspaces (`μ_i μ_j = μ_j μ_i` on a square
/// grid), which is not separable; both span the same subspaces, so the kernel the projection
/// approximates is unchanged.
pub(crate) struct GridBasis2 {
    pub basis: Basis,
    pub first: Basis,
    pub second: Basis,
    /// `factors[e] = (i, j)`: eigenvector `e` of `basis` is `u_i ⊗ v_j`.
    pub factors: Vec<(usize, usize)>,
}

impl GridBasis2 {
    pub fn new(ga: &[f64], gb: &[f64], gamma: f64) -> Result<Self, DescriptorError> {
        let one = |g: &[f64]| Basis::new(g.iter().map(|&x| vec![x]).collect(), gamma);
        let (first, second) = (one(ga)?, one(gb)?);
        let mut all: Vec<(f64, usize, usize)> = Vec::with_capacity(first.len() * second.len());
        for (i, a) in first.eig.vals.iter().enumerate() {
            for (j, b) in second.eig.vals.iter().enumerate() {
                all.push((a * b, i, j));
            }
        }
        // Decreasing eigenvalue; ties by index so the order is deterministic.
        all.sort_by(|x, y| y.0.total_cmp(&x.0).then(x.1.cmp(&y.1)).then(x.2.cmp(&y.2)));
        let mut vals = Vec::with_capacity(all.len());
        let mut vecs = Vec::with_capacity(all.len());
        let mut factors = Vec::with_capacity(all.len());
        for &(l, i, j) in &all {
            let (u, v) = (&first.eig.vecs[i], &second.eig.vecs[j]);
            vals.push(l);
            vecs.push(
                u.iter()
                    .flat_map(|x| v.iter().map(move |y| x * y))
                    .collect(),
            );
            factors.push((i, j));
        }
        let basis = Basis {
            points: grid2(ga, gb),
            gamma,
            eig: Eig { vals, vecs },
        };
        Ok(Self {
            basis,
            first,
            second,
            factors,
        })
    }
}

/// Regular grid of `n` values on `[lo, hi]` (both ends included).
pub(crate) fn grid1(n: usize, lo: f64, hi: f64) -> Vec<f64> {
    if n <= 1 {
        return vec![lo];
    }
    (0..n)
        .map(|i| lo + (hi - lo) * i as f64 / (n - 1) as f64)
        .collect()
}

/// `a x b` grid points (row-major, first coordinate slowest).
pub(crate) fn grid2(a: &[f64], b: &[f64]) -> Vec<Vec<f64>> {
    let mut out = Vec::with_capacity(a.len() * b.len());
    for &x in a {
        for &y in b {
            out.push(vec![x, y]);
        }
    }
    out
}

/// The top-`D` Kronecker eigenpairs of `K_A ⊗ K_B`.
pub(crate) struct KronProjection {
    pub a: Basis,
    /// Read by tests only (run time uses tables).
    #[cfg_attr(not(test), allow(dead_code))]
    pub b: Basis,
    /// `(a index, b index, (λ_a μ_b)^(-1/2))`, by decreasing `λ_a μ_b`.
    pub pairs: Vec<(usize, usize, f64)>,
}

/// Eigenvalue products below this fraction of the largest are never kept: their
/// `(λμ)^(-1/2)` scaling would amplify rounding noise.
const MIN_REL_EIG: f64 = 1e-9;

impl KronProjection {
    pub fn new(a: Basis, b: Basis, dim: usize) -> Result<Self, DescriptorError> {
        let mut all: Vec<(f64, usize, usize)> = Vec::with_capacity(a.len() * b.len());
        for (i, la) in a.eig.vals.iter().enumerate() {
            for (j, lb) in b.eig.vals.iter().enumerate() {
                all.push((la * lb, i, j));
            }
        }
        // Decreasing eigenvalue; ties by index so the choice is deterministic.
        all.sort_by(|x, y| y.0.total_cmp(&x.0).then(x.1.cmp(&y.1)).then(x.2.cmp(&y.2)));
        let top = all.first().map(|x| x.0).unwrap_or(0.0);
        if top <= 0.0 || all.len() < dim {
            return Err(DescriptorError::Config(format!(
                "basis of {} points cannot give {dim} dimensions",
                all.len()
            )));
        }
        let pairs: Vec<_> = all
            .iter()
            .take(dim)
            .map(|&(l, i, j)| {
                let c = if l > top * MIN_REL_EIG {
                    1.0 / l.sqrt()
                } else {
                    0.0
                };
                (i, j, c)
            })
            .collect();
        Ok(Self { a, b, pairs })
    }

    pub fn dim(&self) -> usize {
        self.pairs.len()
    }

    /// Row of the A-side table for attribute value `x`: `c_k (u_{a_k} · φ_A(x))`.
    pub fn a_row(&self, x: &[f64]) -> Vec<f32> {
        let phi = self.a.phi(x);
        let proj: Vec<f64> = self.a.eig.vecs.iter().map(|u| dot(u, &phi)).collect();
        self.pairs
            .iter()
            .map(|&(i, _, c)| (c * proj[i]) as f32)
            .collect()
    }

    /// Row of the B-side table for attribute value `y`: `v_{b_k} · φ_B(y)` (run time uses the
    /// separable factors of [`Self::b_tables_separable`]; tests check them against this).
    #[cfg(test)]
    pub fn b_row(&self, y: &[f64]) -> Vec<f32> {
        let phi = self.b.phi(y);
        let proj: Vec<f64> = self.b.eig.vecs.iter().map(|v| dot(v, &phi)).collect();
        self.pairs.iter().map(|&(_, j, _)| proj[j] as f32).collect()
    }

    /// The B-side table of a separable grid basis (`self.b` built by [`GridBasis2`]) as two
    /// factors over the 1-D values `ta` (first coordinate) and `tb` (second): `(rows, cols)`
    /// with `b_row([ta[r], tb[c]]) = rows[r] ⊙ cols[c]` up to rounding.
    pub fn b_tables_separable(&self, g: &GridBasis2, ta: &[f64], tb: &[f64]) -> (Table, Table) {
        let side = |one: &Basis, ts: &[f64], first: bool| {
            Table::from_rows(
                self.dim(),
                ts.iter().map(|&t| {
                    let phi = one.phi(&[t]);
                    let p1: Vec<f64> = one.eig.vecs.iter().map(|u| dot(u, &phi)).collect();
                    self.pairs
                        .iter()
                        .map(|&(_, b, _)| {
                            let (i, j) = g.factors[b];
                            p1[if first { i } else { j }] as f32
                        })
                        .collect()
                }),
            )
        };
        (side(&g.first, ta, true), side(&g.second, tb, false))
    }

    /// Tabulates [`Self::a_row`] over attribute values.
    pub fn a_table(&self, xs: impl Iterator<Item = Vec<f64>>) -> Table {
        Table::from_rows(self.dim(), xs.map(|x| self.a_row(&x)))
    }

    /// The literal projection row `k` of the full joint basis (length `|A| |B|`, A slowest):
    /// `c_k (u_a ⊗ v_b)`. Used by tests against the fast path.
    #[cfg(test)]
    pub fn joint_row(&self, k: usize) -> Vec<f64> {
        let (i, j, c) = self.pairs[k];
        let u = &self.a.eig.vecs[i];
        let v = &self.b.eig.vecs[j];
        let mut out = Vec::with_capacity(u.len() * v.len());
        for x in u {
            for y in v {
                out.push(c * x * y);
            }
        }
        out
    }
}

pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Rows of `dim` f32 values.
#[derive(Debug, Clone)]
pub(crate) struct Table {
    pub dim: usize,
    pub data: Vec<f32>,
}

impl Table {
    fn from_rows(dim: usize, rows: impl Iterator<Item = Vec<f32>>) -> Self {
        let mut data = Vec::new();
        for r in rows {
            data.extend_from_slice(&r);
        }
        Self { dim, data }
    }

    #[inline]
    pub fn row(&self, i: usize) -> &[f32] {
        let s = i * self.dim;
        &self.data[s..s + self.dim]
    }

    pub fn rows(&self) -> usize {
        self.data.len().checked_div(self.dim).unwrap_or(0)
    }
}

/// `out += w * a ⊙ b`; the inner loop of every family (auto-vectorised).
#[inline]
pub(crate) fn accumulate(out: &mut [f32], a: &[f32], b: &[f32], w: f32) {
    for ((o, x), y) in out.iter_mut().zip(a).zip(b) {
        *o += w * x * y;
    }
}
