//! The five families' bases, projections and lookup tables (built once per [`crate::Extractor`]).
//!
//! Constants follow KDES 2.0 (Bo, Ren, Fox) where it defines them and the task brief elsewhere;
//! each is documented at its definition.

use crate::DescriptorError;
use crate::basis::{Basis, GridBasis2, KronProjection, Table, grid1, grid2};

/// Orientation kernel width (KDES 2.0 `gradkdes`: γ_o = 5).
pub const GAMMA_O: f64 = 5.0;
/// Position kernel width (γ_s = 3 for gradient and LBP).
pub const GAMMA_S: f64 = 3.0;
/// Binary-pattern kernel width (γ_b = 3).
pub const GAMMA_B: f64 = 3.0;
/// Normal-angle kernel width of the spin descriptor (γ = 3 on the unit-circle embedding).
pub const GAMMA_N: f64 = 3.0;
/// Spin-coordinate kernel width, per m² (γ = 300: a kernel about 6 cm wide).
pub const GAMMA_SPIN: f64 = 300.0;
/// Size (distance) kernel width, per m² (γ = 30).
pub const GAMMA_SIZE: f64 = 30.0;
/// Projected dimension of gradient, LBP and spin patch descriptors (KDES 2.0 `kdesdim`).
pub const KDES_DIM: usize = 200;
/// Projected dimension of the size patch descriptor.
pub const SIZE_DIM: usize = 50;
/// KDES 2.0 `contrast`: a patch's gradient weights are divided by `max(‖m‖, 0.8)`, so
/// near-flat patches keep small weights instead of amplified noise.
pub const GRAD_CONTRAST: f32 = 0.8;
/// The same for the LBP standard-deviation weights (KDES 2.0 ε_s = 0.2).
pub const LBP_CONTRAST: f32 = 0.2;
/// Orientation table resolution. Nearest-bin lookup: the angle error is at most π/1024 ≈ 0.18°
/// (far below a depth sensor's gradient-orientation noise); `tests::orientation_table_error`
/// measures the resulting row error (worst 6.7e-3 relative). 1,024 rows (800 KB) stay in L2;
/// the 4,096-row table read from memory made the gradient family 40 % slower.
pub const ANGLE_BINS: usize = 1024;
/// Normal-angle table resolution over the cosine in [-1, 1].
pub const NORMAL_BINS: usize = 1024;
/// Spin support: points farther than this (radius or height) from the centre are ignored.
pub const SPIN_SUPPORT_M: f64 = 0.06;
/// Spin table resolution (metres, nearest bin: ≤ 0.75 mm error, small against the 6 cm kernel).
pub const SPIN_BIN_M: f64 = 0.0015;
/// Size table resolution (metres, nearest bin) and range (farther distances use the last bin;
/// the kernel of the 1 m basis edge is below 1e-3 there).
pub const SIZE_BIN_M: f64 = 0.001;
pub const SIZE_MAX_M: f64 = 1.5;

pub(crate) fn spin_bins() -> (usize, usize) {
    let na = (SPIN_SUPPORT_M / SPIN_BIN_M).round() as usize + 1;
    (na, 2 * (na - 1) + 1)
}

/// Centre value of angle bin `i`.
pub(crate) fn angle_of_bin(i: usize) -> f64 {
    -std::f64::consts::PI + (i as f64 + 0.5) * std::f64::consts::TAU / ANGLE_BINS as f64
}

/// `atan2(y, x)` in f32 from an odd degree-13 polynomial of `atan` on `[0, 1]` (coefficients
/// fitted by weighted least squares for the smallest maximum error) and octant symmetries:
/// at most 5e-7 rad from the exact angle (`tests::fast_atan2_matches_f64`), 1/12,000 of an
/// orientation bin. Branch-free, so the per-pixel loop
/// vectorises, where libm's `atan2f` is a call per pixel; written out, so every platform
/// computes the same bits. `atan2(0, 0)` is 0.
#[inline(always)]
pub(crate) fn atan2(y: f32, x: f32) -> f32 {
    const C: [f32; 7] = [
        9.999_961e-1,
        -3.331_737e-1,
        1.980_781_5e-1,
        -1.323_333_9e-1,
        7.962_361e-2,
        -3.360_416e-2,
        6.811_772e-3,
    ];
    let (ax, ay) = (x.abs(), y.abs());
    let (mn, mx) = (ax.min(ay), ax.max(ay));
    let t = if mx > 0.0 { mn / mx } else { 0.0 };
    let s = t * t;
    let mut p = C[6];
    for c in C[..6].iter().rev() {
        p = p * s + c;
    }
    let mut r = p * t;
    r = if ay > ax {
        std::f32::consts::FRAC_PI_2 - r
    } else {
        r
    };
    r = if x < 0.0 { std::f32::consts::PI - r } else { r };
    if y < 0.0 { -r } else { r }
}

#[inline(always)]
pub(crate) fn angle_bin(theta: f32) -> u16 {
    let t = (theta as f64 + std::f64::consts::PI) / std::f64::consts::TAU;
    // Through i32, not isize: AVX2 converts f64 to i32 in vectors, not to i64.
    ((t * ANGLE_BINS as f64).floor() as i32).clamp(0, ANGLE_BINS as i32 - 1) as u16
}

#[inline(always)]
pub(crate) fn normal_bin(cos: f32) -> usize {
    let t = (cos.clamp(-1.0, 1.0) as f64 + 1.0) * 0.5;
    ((t * NORMAL_BINS as f64).floor() as i32).clamp(0, NORMAL_BINS as i32 - 1) as usize
}

fn cos_of_normal_bin(i: usize) -> f64 {
    -1.0 + 2.0 * (i as f64 + 0.5) / NORMAL_BINS as f64
}

/// Embedding of a normal-normal cosine on the unit half-circle (cos, sin of the angle).
pub(crate) fn normal_feature(c: f64) -> Vec<f64> {
    let c = c.clamp(-1.0, 1.0);
    vec![c, (1.0 - c * c).max(0.0).sqrt()]
}

/// Patch-position attribute of pixel `(r, c)` of a `ps`-pixel patch (KDES: `(0..ps)/ps`).
pub(crate) fn position(ps: usize, r: usize, c: usize) -> Vec<f64> {
    vec![r as f64 / ps as f64, c as f64 / ps as f64]
}

/// 8-bit pattern as a binary vector.
pub(crate) fn pattern_bits(p: usize) -> Vec<f64> {
    (0..8).map(|b| ((p >> b) & 1) as f64).collect()
}

pub(crate) struct Kernels {
    /// The projections themselves are only read by tests (run time uses the tables).
    #[cfg_attr(not(test), allow(dead_code))]
    pub grad: KronProjection,
    pub grad_angle: Table,
    #[cfg_attr(not(test), allow(dead_code))]
    pub lbp: KronProjection,
    pub lbp_pattern: Table,
    /// Position tables of the dense families as separable factors: the position row of
    /// pixel `(r, c)` of a patch is `*_rows[r] ⊙ *_cols[c]` (one row per patch row or column),
    /// separately for gradient and LBP because their pair selections differ.
    pub grad_rows: Table,
    pub grad_cols: Table,
    pub lbp_rows: Table,
    pub lbp_cols: Table,
    pub spin: KronProjection,
    pub spin_normal: Table,
    /// Spin-coordinate table as separable factors: the row of `(alpha bin, beta bin)` is
    /// `spin_alpha[ia] ⊙ spin_beta[ib]` (122 rows instead of 3,321: they stay in L1/L2).
    pub spin_alpha: Table,
    pub spin_beta: Table,
    pub size: KronProjection,
    pub size_dist: Table,
}

impl Kernels {
    pub fn new(patch_size: usize) -> Result<Self, DescriptorError> {
        let g10 = grid1(10, -1.0, 1.0);
        let g5 = grid1(5, 0.0, 1.0);
        let pos_grid = GridBasis2::new(&g5, &g5, GAMMA_S)?;
        let pos_basis = || pos_grid.basis.clone();
        // Patch-position attribute along one axis.
        let ts: Vec<f64> = (0..patch_size)
            .map(|i| position(patch_size, i, 0)[0])
            .collect();

        let grad = KronProjection::new(
            Basis::new(grid2(&g10, &g10), GAMMA_O)?,
            pos_basis(),
            KDES_DIM,
        )?;
        let grad_angle = grad.a_table((0..ANGLE_BINS).map(|i| {
            let t = angle_of_bin(i);
            vec![t.cos(), t.sin()]
        }));
        let (grad_rows, grad_cols) = grad.b_tables_separable(&pos_grid, &ts, &ts);

        let lbp = KronProjection::new(
            Basis::new((0..256).map(pattern_bits).collect(), GAMMA_B)?,
            pos_basis(),
            KDES_DIM,
        )?;
        let lbp_pattern = lbp.a_table((0..256).map(pattern_bits));
        let (lbp_rows, lbp_cols) = lbp.b_tables_separable(&pos_grid, &ts, &ts);

        let angles = grid1(8, 0.0, std::f64::consts::PI);
        let normal_points: Vec<Vec<f64>> = angles.iter().map(|t| vec![t.cos(), t.sin()]).collect();
        let alphas = grid1(5, 0.0, 0.05);
        let betas = grid1(10, -0.05, 0.05);
        let spin_grid = GridBasis2::new(&alphas, &betas, GAMMA_SPIN)?;
        let spin = KronProjection::new(
            Basis::new(normal_points, GAMMA_N)?,
            spin_grid.basis.clone(),
            KDES_DIM,
        )?;
        let spin_normal =
            spin.a_table((0..NORMAL_BINS).map(|i| normal_feature(cos_of_normal_bin(i))));
        let (na, nb) = spin_bins();
        let ta: Vec<f64> = (0..na).map(|i| i as f64 * SPIN_BIN_M).collect();
        let tb: Vec<f64> = (0..nb)
            .map(|i| -SPIN_SUPPORT_M + i as f64 * SPIN_BIN_M)
            .collect();
        let (spin_alpha, spin_beta) = spin.b_tables_separable(&spin_grid, &ta, &tb);

        let size = KronProjection::new(
            Basis::new(
                grid1(100, 0.0, 1.0).into_iter().map(|d| vec![d]).collect(),
                GAMMA_SIZE,
            )?,
            Basis::trivial(),
            SIZE_DIM,
        )?;
        let nd = (SIZE_MAX_M / SIZE_BIN_M).round() as usize + 1;
        let size_dist = size.a_table((0..nd).map(|i| vec![i as f64 * SIZE_BIN_M]));

        Ok(Self {
            grad,
            grad_angle,
            lbp,
            lbp_pattern,
            grad_rows,
            grad_cols,
            lbp_rows,
            lbp_cols,
            spin,
            spin_normal,
            spin_alpha,
            spin_beta,
            size,
            size_dist,
        })
    }
}
