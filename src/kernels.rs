//! Vectorised kernels of the policy's query path: a polynomial `exp`, the two passes of a sum
//! of squared-exponential bumps under a Gaussian, the GP kernel vector with its input
//! gradient for groups of GPs (one GP per lane), their two triangular solves and the
//! nearest-point scan.
//!
//! Data are laid out by column (structure of arrays): column `j` of `k` holds coordinate `j` of
//! every point, padded with zeros to a multiple of [`LANES`]. The loops run over blocks of
//! [`LANES`] points with one accumulator per lane, written so the compiler vectorises them, and
//! are compiled for the best instruction set found at run time (`pulp`'s dispatch: AVX2 + FMA
//! on x86-64 when present, NEON on aarch64, plain code elsewhere); the kernels with `exp` and
//! the moment pass also have explicit AVX-512 and AVX2 versions, chosen at run time (the
//! compiler does not vectorise the polynomial `exp` well by itself). The same binary runs on
//! any x86-64 and aarch64. Results agree with plain scalar code to rounding (tests:
//! `tests/kernels.rs` and the unit tests here); nothing allocates.

use std::sync::OnceLock;

/// Points per block (one vector of 8 `f64`, or two or four narrower ones).
pub const LANES: usize = 8;

type Block = [f64; LANES];

/// `n` rounded up to a whole number of blocks.
pub fn padded_len(n: usize) -> usize {
    n.div_ceil(LANES) * LANES
}

/// The column layout of `rows` (row-major, `k` values per row): `k` columns of
/// [`padded_len`]`(n)` values each, zero past the last row.
pub fn to_columns(rows: &[f64], k: usize) -> Vec<f64> {
    let n = rows.len().checked_div(k).unwrap_or(0);
    let np = padded_len(n);
    let mut cols = vec![0.0; k * np];
    for (i, row) in rows.chunks_exact(k).enumerate() {
        for (j, v) in row.iter().enumerate() {
            cols[j * np + i] = *v;
        }
    }
    cols
}

/// The instruction set chosen once per process.
fn arch() -> pulp::Arch {
    static ARCH: OnceLock<pulp::Arch> = OnceLock::new();
    *ARCH.get_or_init(pulp::Arch::new)
}

/// Whether the explicit AVX2 + FMA kernels can run on this CPU (checked once).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn has_avx2_fma() -> bool {
    if !level_allows(1) {
        return false;
    }
    static HAS: OnceLock<bool> = OnceLock::new();
    *HAS.get_or_init(|| pulp::x86::V3::try_new().is_some())
}

/// Tests only: the highest implementation the kernels may use (0 = the best found, 1 = not
/// AVX-512, 2 = only the portable code), so every implementation can be checked on one CPU.
#[cfg(test)]
static MAX_LEVEL: std::sync::atomic::AtomicU8 = std::sync::atomic::AtomicU8::new(0);

#[cfg(test)]
fn level_allows(level: u8) -> bool {
    MAX_LEVEL.load(std::sync::atomic::Ordering::Relaxed) <= level
}

#[cfg(not(test))]
#[inline(always)]
fn level_allows(_level: u8) -> bool {
    true
}

/// Whether the explicit AVX-512 kernels can run on this CPU (checked once).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn has_avx512() -> bool {
    if !level_allows(0) {
        return false;
    }
    static HAS: OnceLock<bool> = OnceLock::new();
    *HAS.get_or_init(|| {
        std::arch::is_x86_feature_detected!("avx512f") && std::arch::is_x86_feature_detected!("fma")
    })
}

/// Runs `f` compiled for the instruction set found at run time.
#[inline(always)]
fn dispatch<R>(f: impl FnOnce() -> R) -> R {
    arch().dispatch(f)
}

/// `ln 2` split so that `k · LN2_HI` is exact for `|k| < 2^11`, for the range reduction of `exp`.
const LN2_HI: f64 = 6.931_471_803_691_238e-1;
const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
/// 1.5 · 2^52: adding it rounds to an integer held in the low mantissa bits.
const SHIFT: f64 = 6_755_399_441_055_744.0;
/// Taylor coefficients `1 / i!` of `exp`, `i = 0..=12`.
const EXP_C: [f64; 13] = [
    1.0,
    1.0,
    1.0 / 2.0,
    1.0 / 6.0,
    1.0 / 24.0,
    1.0 / 120.0,
    1.0 / 720.0,
    1.0 / 5_040.0,
    1.0 / 40_320.0,
    1.0 / 362_880.0,
    1.0 / 3_628_800.0,
    1.0 / 39_916_800.0,
    1.0 / 479_001_600.0,
];

/// `exp(x)` lane by lane, to about 2 ulp; 0 below −708 (where `exp` leaves the normal range),
/// NaN for NaN. Range reduction `x = k ln 2 + r`, `|r| ≤ ln 2 / 2`, and a degree-12 Taylor
/// polynomial (its truncation error is below 2e-16 relative).
#[inline(always)]
pub fn exp_block(x: Block) -> Block {
    let mut out = [0.0; LANES];
    for l in 0..LANES {
        let xl = x[l];
        // clamp passes NaN through.
        let xc = xl.clamp(-708.0, 709.0);
        let t = xc.mul_add(std::f64::consts::LOG2_E, SHIFT);
        let k = t - SHIFT;
        let r = (-k).mul_add(LN2_LO, (-k).mul_add(LN2_HI, xc));
        let mut p = EXP_C[12];
        for c in EXP_C[..12].iter().rev() {
            p = p.mul_add(r, *c);
        }
        // 2^k from the integer in t's low bits: (k + 1023) << 52.
        let scale = f64::from_bits(t.to_bits().wrapping_add(1023) << 52);
        out[l] = if xl < -708.0 { 0.0 } else { p * scale };
    }
    out
}

/// `exp(x)` by [`exp_block`] for one value (tests and tails).
pub fn exp(x: f64) -> f64 {
    exp_block([x; LANES])[0]
}

#[inline(always)]
fn load(s: &[f64], at: usize) -> Block {
    let mut b = [0.0; LANES];
    b.copy_from_slice(&s[at..at + LANES]);
    b
}

/// A block of `s` from `at`, zero past `s`'s end.
#[inline(always)]
fn load_partial(s: &[f64], at: usize) -> Block {
    let mut b = [0.0; LANES];
    let end = s.len().min(at + LANES);
    if at < end {
        b[..end - at].copy_from_slice(&s[at..end]);
    }
    b
}

/// Kernel values of a sum of SE bumps under a Gaussian, and their weighted totals.
///
/// For `n` centres in column layout `cols` (`k` columns of `padded_len(n)`), writes
/// `q_i = exp(−½ Σ_j p_j (c_ij − m_j)²)` into `q` (length `padded_len(n)`, zero past `n`) and
/// returns `[Σ b_i q_i, Σ v_i q_i, Σ q_i]` (`b` padded, `v` of length `n` or empty).
pub fn se_kernel_pass(
    cols: &[f64],
    n: usize,
    m: &[f64],
    p: &[f64],
    b: &[f64],
    v: &[f64],
    q: &mut [f64],
) -> [f64; 3] {
    let np = padded_len(n);
    assert!(
        cols.len() >= m.len() * np && b.len() >= np && q.len() >= np && p.len() >= m.len(),
        "se_kernel_pass: buffers shorter than the padded length"
    );
    assert!(v.is_empty() || v.len() >= n);
    #[cfg(target_arch = "x86_64")]
    if has_avx512() {
        // SAFETY: the CPU has AVX-512F and FMA (checked above); the lengths are checked above.
        return unsafe { avx512::se_kernel_pass(cols, n, m, p, b, v, q) };
    }
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        // SAFETY: the CPU has AVX2 and FMA (checked above); the lengths are checked above.
        return unsafe { avx2::se_kernel_pass(cols, n, m, p, b, v, q) };
    }
    dispatch(
        #[inline(always)]
        || se_kernel_pass_body(cols, n, m, p, b, v, q),
    )
}

#[inline(always)]
fn se_kernel_pass_body(
    cols: &[f64],
    n: usize,
    m: &[f64],
    p: &[f64],
    b: &[f64],
    v: &[f64],
    q: &mut [f64],
) -> [f64; 3] {
    let np = padded_len(n);
    let k = m.len();
    debug_assert!(cols.len() >= k * np && b.len() >= np && q.len() >= np && p.len() >= k);
    let (mut tb, mut tv, mut tq) = ([0.0; LANES], [0.0; LANES], [0.0; LANES]);
    let with_v = !v.is_empty();
    for at in (0..np).step_by(LANES) {
        let mut r = [0.0; LANES];
        for j in 0..k {
            let c = load(&cols[j * np..], at);
            let (mj, pj) = (m[j], p[j]);
            for l in 0..LANES {
                let d = c[l] - mj;
                r[l] = (d * d).mul_add(pj, r[l]);
            }
        }
        for x in r.iter_mut() {
            *x *= -0.5;
        }
        let mut e = exp_block(r);
        if at + LANES > n {
            for (l, x) in e.iter_mut().enumerate() {
                if at + l >= n {
                    *x = 0.0;
                }
            }
        }
        let bb = load(b, at);
        let vb = if !with_v {
            [0.0; LANES]
        } else if at + LANES <= n {
            load(v, at)
        } else {
            load_partial(&v[..n], at)
        };
        for l in 0..LANES {
            tb[l] = bb[l].mul_add(e[l], tb[l]);
            tv[l] = vb[l].mul_add(e[l], tv[l]);
            tq[l] += e[l];
        }
        q[at..at + LANES].copy_from_slice(&e);
    }
    [sum_lanes(tb), sum_lanes(tv), sum_lanes(tq)]
}

/// The moments of combined weights `u_i = (α_b b_i + α_v v_i + α_1) q_i` (with `q` from
/// [`se_kernel_pass`]): writes `first[j] = Σ_i u_i (c_ij − m_j)` and
/// `second[j] = Σ_i u_i (c_ij − m_j)²` for the `m.len()` dimensions. `q` is overwritten by `u`.
#[allow(clippy::too_many_arguments)]
pub fn se_moment_pass(
    cols: &[f64],
    n: usize,
    m: &[f64],
    b: &[f64],
    v: &[f64],
    alpha: [f64; 3],
    q: &mut [f64],
    first: &mut [f64],
    second: &mut [f64],
) {
    let np = padded_len(n);
    assert!(
        cols.len() >= m.len() * np
            && b.len() >= np
            && q.len() >= np
            && first.len() >= m.len()
            && second.len() >= m.len(),
        "se_moment_pass: buffers shorter than the padded length"
    );
    assert!(v.is_empty() || v.len() >= n);
    #[cfg(target_arch = "x86_64")]
    if has_avx512() {
        // SAFETY: the CPU has AVX-512F and FMA (checked above); the lengths are checked above.
        return unsafe { avx512::se_moment_pass(cols, n, m, b, v, alpha, q, first, second) };
    }
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        // SAFETY: the CPU has AVX2 and FMA (checked above); the lengths are checked above.
        return unsafe { avx2::se_moment_pass(cols, n, m, b, v, alpha, q, first, second) };
    }
    dispatch(
        #[inline(always)]
        || se_moment_pass_body(cols, n, m, b, v, alpha, q, first, second),
    )
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn se_moment_pass_body(
    cols: &[f64],
    n: usize,
    m: &[f64],
    b: &[f64],
    v: &[f64],
    alpha: [f64; 3],
    q: &mut [f64],
    first: &mut [f64],
    second: &mut [f64],
) {
    let np = padded_len(n);
    let [ab, av, a1] = alpha;
    let with_v = !v.is_empty() && av != 0.0;
    for at in (0..np).step_by(LANES) {
        let bb = load(b, at);
        let vb = if !with_v {
            [0.0; LANES]
        } else if at + LANES <= n {
            load(v, at)
        } else {
            load_partial(&v[..n], at)
        };
        let qb = load(q, at);
        let mut u = [0.0; LANES];
        for l in 0..LANES {
            u[l] = ab.mul_add(bb[l], av.mul_add(vb[l], a1)) * qb[l];
        }
        q[at..at + LANES].copy_from_slice(&u);
    }
    for j in 0..m.len() {
        let col = &cols[j * np..(j + 1) * np];
        let mj = m[j];
        let (mut f, mut g) = ([0.0; LANES], [0.0; LANES]);
        for at in (0..np).step_by(LANES) {
            let c = load(col, at);
            let u = load(q, at);
            for l in 0..LANES {
                let d = c[l] - mj;
                let ud = u[l] * d;
                f[l] += ud;
                g[l] = ud.mul_add(d, g[l]);
            }
        }
        first[j] = sum_lanes(f);
        second[j] = sum_lanes(g);
    }
}

/// Sum of the lanes, in a fixed order.
#[inline(always)]
fn sum_lanes(x: Block) -> f64 {
    let a = [x[0] + x[4], x[1] + x[5], x[2] + x[6], x[3] + x[7]];
    (a[0] + a[2]) + (a[1] + a[3])
}

/// One value per GP of a group of up to [`LANES`] GPs that share their training inputs (one GP
/// per lane), aligned to a cache line.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[repr(C, align(64))]
pub struct Lanes(pub [f64; LANES]);

impl Lanes {
    /// Every lane `v`.
    pub const fn splat(v: f64) -> Self {
        Self([v; LANES])
    }
}

/// Offset of row `i` in a packed lower-triangular matrix (`i (i + 1) / 2`).
#[inline(always)]
pub fn packed_row(i: usize) -> usize {
    i * (i + 1) / 2
}

/// The part of the squared distances behind [`lanes_kernel_vectors`] that the first
/// `x.len()` inputs make (a query's fixed state): writes `r_i = Σ_{d < x.len()} (x_d − X_id)² /
/// ℓ_d²` lane by lane into `partial[i]`, by the same operations in the same order as that
/// function, which continues from it over the other inputs to the same bits.
pub fn lanes_partial_distances(
    cols: &[f64],
    n: usize,
    x: &[f64],
    inv_len2: &[Lanes],
    partial: &mut [Lanes],
) {
    let np = padded_len(n);
    assert!(
        cols.len() >= x.len() * np && inv_len2.len() >= x.len() && partial.len() >= n,
        "lanes_partial_distances: buffers shorter than the training set"
    );
    dispatch(
        #[inline(always)]
        || {
            for (i, p) in partial[..n].iter_mut().enumerate() {
                let mut r = [0.0; LANES];
                for (j, (xj, w)) in x.iter().zip(inv_len2).enumerate() {
                    let d = xj - cols[j * np + i];
                    let dd = d * d;
                    for l in 0..LANES {
                        r[l] = dd.mul_add(w.0[l], r[l]);
                    }
                }
                *p = Lanes(r);
            }
        },
    )
}

/// The kernel vectors of a group of GPs with the same `n` training inputs (column layout
/// `cols`, `x.len()` columns of `padded_len(n)`): writes
/// `k_i = σf² exp(−½ Σ_d (x_d − X_id)² / ℓ_d²)` lane by lane into `kv[i]` and returns
/// `Σ_i k_i α_i` per lane (`inv_len2[d]`, `signal_var`, `alpha[i]` hold one value per GP).
/// With `from > 0` the sums start from `partial[i]`, the first `from` inputs' part as
/// [`lanes_partial_distances`] wrote it, and run over the inputs `from..` only.
#[allow(clippy::too_many_arguments)]
pub fn lanes_kernel_vectors(
    cols: &[f64],
    n: usize,
    x: &[f64],
    from: usize,
    partial: &[Lanes],
    inv_len2: &[Lanes],
    signal_var: &Lanes,
    alpha: &[Lanes],
    kv: &mut [Lanes],
) -> Lanes {
    let np = padded_len(n);
    assert!(
        cols.len() >= x.len() * np
            && inv_len2.len() >= x.len()
            && alpha.len() >= n
            && kv.len() >= n
            && from <= x.len()
            && (from == 0 || partial.len() >= n),
        "lanes_kernel_vectors: buffers shorter than the training set"
    );
    #[cfg(target_arch = "x86_64")]
    if has_avx512() {
        // SAFETY: the CPU has AVX-512F and FMA (checked above); the lengths are checked above.
        return unsafe {
            avx512::lanes_kernel_vectors(cols, n, x, from, partial, inv_len2, signal_var, alpha, kv)
        };
    }
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        // SAFETY: the CPU has AVX2 and FMA (checked above); the lengths are checked above.
        return unsafe {
            avx2::lanes_kernel_vectors(cols, n, x, from, partial, inv_len2, signal_var, alpha, kv)
        };
    }
    dispatch(
        #[inline(always)]
        || {
            let mut mean = [0.0; LANES];
            for i in 0..n {
                let mut r = if from > 0 { partial[i].0 } else { [0.0; LANES] };
                for (j, (xj, w)) in x.iter().zip(inv_len2).enumerate().skip(from) {
                    let d = xj - cols[j * np + i];
                    let dd = d * d;
                    for l in 0..LANES {
                        r[l] = dd.mul_add(w.0[l], r[l]);
                    }
                }
                for v in r.iter_mut() {
                    *v *= -0.5;
                }
                let e = exp_block(r);
                let mut k = [0.0; LANES];
                for l in 0..LANES {
                    k[l] = signal_var.0[l] * e[l];
                    mean[l] = k[l].mul_add(alpha[i].0[l], mean[l]);
                }
                kv[i] = Lanes(k);
            }
            Lanes(mean)
        },
    )
}

/// `out = L⁻¹ b` lane by lane, by forward substitution: `out_i = (b_i − acc_i) / L_ii`, then
/// `acc_j += L_ji out_i` for `j > i` (the sums run in the same order as row-wise substitution).
/// `factor` holds the lower-triangular `L` packed by row ([`packed_row`]), `inv_diag` the
/// `1 / L_ii`; `acc` is scratch. Returns `|out|²` per lane.
pub fn lanes_lower_solve(
    factor: &[Lanes],
    inv_diag: &[Lanes],
    n: usize,
    b: &[Lanes],
    acc: &mut [Lanes],
    out: &mut [Lanes],
) -> Lanes {
    assert!(
        factor.len() >= packed_row(n)
            && inv_diag.len() >= n
            && b.len() >= n
            && acc.len() >= n
            && out.len() >= n,
        "lanes_lower_solve: buffers shorter than the training set"
    );
    #[cfg(target_arch = "x86_64")]
    if has_avx512() {
        // SAFETY: the CPU has AVX-512F and FMA (checked above); the lengths are checked above.
        return unsafe { avx512::lanes_lower_solve(factor, inv_diag, n, b, acc, out) };
    }
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        // SAFETY: the CPU has AVX2 and FMA (checked above); the lengths are checked above.
        return unsafe { avx2::lanes_lower_solve(factor, inv_diag, n, b, out) };
    }
    dispatch(
        #[inline(always)]
        || lanes_lower_solve_body(factor, inv_diag, n, b, acc, out),
    )
}

#[inline(always)]
fn lanes_lower_solve_body(
    factor: &[Lanes],
    inv_diag: &[Lanes],
    n: usize,
    b: &[Lanes],
    acc: &mut [Lanes],
    out: &mut [Lanes],
) -> Lanes {
    acc[..n].iter_mut().for_each(|a| *a = Lanes::default());
    let mut sq = [0.0; LANES];
    for i in 0..n {
        let mut x = [0.0; LANES];
        for l in 0..LANES {
            x[l] = (b[i].0[l] - acc[i].0[l]) * inv_diag[i].0[l];
            sq[l] = x[l].mul_add(x[l], sq[l]);
        }
        out[i] = Lanes(x);
        for j in i + 1..n {
            let lji = &factor[packed_row(j) + i].0;
            let a = &mut acc[j].0;
            for l in 0..LANES {
                a[l] = lji[l].mul_add(x[l], a[l]);
            }
        }
    }
    Lanes(sq)
}

/// `out = L⁻ᵀ v` lane by lane, by back substitution: `out_i = (v_i − acc_i) / L_ii` for
/// `i = n−1..0`, then `acc_j += L_ij out_i` for `j < i`; otherwise as [`lanes_lower_solve`].
pub fn lanes_lower_transposed_solve(
    factor: &[Lanes],
    inv_diag: &[Lanes],
    n: usize,
    v: &[Lanes],
    acc: &mut [Lanes],
    out: &mut [Lanes],
) {
    assert!(
        factor.len() >= packed_row(n)
            && inv_diag.len() >= n
            && v.len() >= n
            && acc.len() >= n
            && out.len() >= n,
        "lanes_lower_transposed_solve: buffers shorter than the training set"
    );
    #[cfg(target_arch = "x86_64")]
    if has_avx512() {
        // SAFETY: the CPU has AVX-512F and FMA (checked above); the lengths are checked above.
        unsafe { avx512::lanes_lower_transposed_solve(factor, inv_diag, n, v, acc, out) };
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        // SAFETY: the CPU has AVX2 and FMA (checked above); the lengths are checked above.
        unsafe { avx2::lanes_lower_transposed_solve(factor, inv_diag, n, v, acc, out) };
        return;
    }
    dispatch(
        #[inline(always)]
        || lanes_lower_transposed_solve_body(factor, inv_diag, n, v, acc, out),
    )
}

#[inline(always)]
fn lanes_lower_transposed_solve_body(
    factor: &[Lanes],
    inv_diag: &[Lanes],
    n: usize,
    v: &[Lanes],
    acc: &mut [Lanes],
    out: &mut [Lanes],
) {
    acc[..n].iter_mut().for_each(|a| *a = Lanes::default());
    for i in (0..n).rev() {
        let mut x = [0.0; LANES];
        for l in 0..LANES {
            x[l] = (v[i].0[l] - acc[i].0[l]) * inv_diag[i].0[l];
        }
        out[i] = Lanes(x);
        let row = &factor[packed_row(i)..packed_row(i) + i];
        for (a, lij) in acc[..i].iter_mut().zip(row) {
            for l in 0..LANES {
                a.0[l] = lij.0[l].mul_add(x[l], a.0[l]);
            }
        }
    }
}

/// `(Σ_i k_i α_i (x − X_i), Σ_i k_i w_i (x − X_i))` lane by lane over one input column `col`
/// of `n` training inputs: the sums behind a group of GPs' input gradients. `w` weighs the
/// first `w.len()` points (at most `n`; the variance subset comes first), the rest count as
/// zero.
pub fn lanes_gradient_sums(
    col: &[f64],
    n: usize,
    x: f64,
    k: &[Lanes],
    alpha: &[Lanes],
    w: &[Lanes],
) -> (Lanes, Lanes) {
    assert!(
        col.len() >= n && k.len() >= n && alpha.len() >= n,
        "lanes_gradient_sums: buffers shorter than the training set"
    );
    #[cfg(target_arch = "x86_64")]
    if has_avx512() {
        // SAFETY: the CPU has AVX-512F and FMA (checked above); the lengths are checked above.
        return unsafe { avx512::lanes_gradient_sums(col, n, x, k, alpha, w) };
    }
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        // SAFETY: the CPU has AVX2 and FMA (checked above); the lengths are checked above.
        return unsafe { avx2::lanes_gradient_sums(col, n, x, k, alpha, w) };
    }
    dispatch(
        #[inline(always)]
        || lanes_gradient_sums_body(col, n, x, k, alpha, w),
    )
}

#[inline(always)]
fn lanes_gradient_sums_body(
    col: &[f64],
    n: usize,
    x: f64,
    k: &[Lanes],
    alpha: &[Lanes],
    w: &[Lanes],
) -> (Lanes, Lanes) {
    let (mut sa, mut sw) = ([0.0; LANES], [0.0; LANES]);
    for i in 0..n {
        let d = x - col[i];
        for l in 0..LANES {
            let kd = k[i].0[l] * d;
            sa[l] = kd.mul_add(alpha[i].0[l], sa[l]);
            if let Some(wi) = w.get(i) {
                sw[l] = kd.mul_add(wi.0[l], sw[l]);
            }
        }
    }
    (Lanes(sa), Lanes(sw))
}

/// Index of the point nearest to `s` in the metric `Σ_j ((s_j − c_ij) · ℓ_j⁻¹)²`, for `n ≥ 1`
/// points in column layout: the first of equally near points, as a scan in index order finds
/// (the distances are computed with the same operations as that scan, so the answer is the
/// same).
pub fn nearest(cols: &[f64], n: usize, s: &[f64], inv_lengthscales: &[f64]) -> usize {
    let np = padded_len(n);
    assert!(
        cols.len() >= s.len() * np && inv_lengthscales.len() >= s.len(),
        "nearest: buffers shorter than the padded length"
    );
    #[cfg(target_arch = "x86_64")]
    if has_avx512() {
        // SAFETY: the CPU has AVX-512F and FMA (checked above); the lengths are checked above.
        return unsafe { avx512::nearest(cols, n, s, inv_lengthscales) };
    }
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        // SAFETY: the CPU has AVX2 and FMA (checked above); the lengths are checked above.
        return unsafe { avx2::nearest(cols, n, s, inv_lengthscales) };
    }
    dispatch(
        #[inline(always)]
        || {
            let np = padded_len(n);
            let mut best = [f64::INFINITY; LANES];
            let mut best_i = [0usize; LANES];
            for at in (0..np).step_by(LANES) {
                let mut r = [0.0; LANES];
                for (j, (sj, lj)) in s.iter().zip(inv_lengthscales).enumerate() {
                    let c = load(&cols[j * np..], at);
                    for l in 0..LANES {
                        let d = (sj - c[l]) * lj;
                        r[l] += d * d;
                    }
                }
                for l in 0..LANES {
                    if r[l] < best[l] && at + l < n {
                        best[l] = r[l];
                        best_i[l] = at + l;
                    }
                }
            }
            let mut out = (f64::INFINITY, usize::MAX);
            for l in 0..LANES {
                if best[l] < out.0 || (best[l] == out.0 && best_i[l] < out.1) {
                    out = (best[l], best_i[l]);
                }
            }
            if out.1 == usize::MAX {
                0
            } else {
                out.1
            }
        },
    )
}

/// The kernels that need `exp`, in explicit AVX2 + FMA (the compiler does not vectorise the
/// polynomial `exp` of the portable code): the same algorithm as [`exp_block`], four lanes at
/// a time; and the triangular solves and gradient sums of the GP groups, one block of
/// [`LANES`] as two registers, the forward solve by rows so that it reads the packed factor in
/// order and keeps its sums in registers.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{packed_row, padded_len, Lanes, EXP_C, LN2_HI, LN2_LO, SHIFT};
    use std::arch::x86_64::*;

    /// A block of eight lanes as two registers.
    #[derive(Clone, Copy)]
    struct Pair(__m256d, __m256d);

    impl Pair {
        #[inline]
        #[target_feature(enable = "avx2,fma")]
        fn zero() -> Self {
            Self(_mm256_setzero_pd(), _mm256_setzero_pd())
        }

        /// Safety: `p` points to eight readable `f64`.
        #[inline]
        #[target_feature(enable = "avx2,fma")]
        unsafe fn load(p: *const f64) -> Self {
            // SAFETY: the caller's.
            unsafe { Self(_mm256_loadu_pd(p), _mm256_loadu_pd(p.add(4))) }
        }

        /// Safety: `p` points to eight writable `f64`.
        #[inline]
        #[target_feature(enable = "avx2,fma")]
        unsafe fn store(self, p: *mut f64) {
            // SAFETY: the caller's.
            unsafe {
                _mm256_storeu_pd(p, self.0);
                _mm256_storeu_pd(p.add(4), self.1);
            }
        }

        /// `a · b + self`.
        #[inline]
        #[target_feature(enable = "avx2,fma")]
        fn fmadd(self, a: Self, b: Self) -> Self {
            Self(
                _mm256_fmadd_pd(a.0, b.0, self.0),
                _mm256_fmadd_pd(a.1, b.1, self.1),
            )
        }

        /// `self · b`, `b` one value in every lane.
        #[inline]
        #[target_feature(enable = "avx2,fma")]
        fn mul_scalar(self, b: __m256d) -> Self {
            Self(_mm256_mul_pd(self.0, b), _mm256_mul_pd(self.1, b))
        }

        #[inline]
        #[target_feature(enable = "avx2,fma")]
        fn add(self, b: Self) -> Self {
            Self(_mm256_add_pd(self.0, b.0), _mm256_add_pd(self.1, b.1))
        }

        /// `(self − b) · c`.
        #[inline]
        #[target_feature(enable = "avx2,fma")]
        fn sub_mul(self, b: Self, c: Self) -> Self {
            Self(
                _mm256_mul_pd(_mm256_sub_pd(self.0, b.0), c.0),
                _mm256_mul_pd(_mm256_sub_pd(self.1, b.1), c.1),
            )
        }

        #[inline]
        #[target_feature(enable = "avx2,fma")]
        fn lanes(self) -> Lanes {
            let mut out = Lanes::default();
            // SAFETY: a block holds eight f64.
            unsafe { self.store(out.0.as_mut_ptr()) };
            out
        }
    }

    /// [`super::lanes_lower_solve`] by rows: `out_i = (b_i − Σ_{j<i} L_ij out_j) / L_ii`, each
    /// sum over the row of the packed factor in two interleaved parts. Safety: AVX2 and FMA
    /// present; `factor` holds `packed_row(n)` blocks, `inv_diag`, `b` and `out` at least `n`.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn lanes_lower_solve(
        factor: &[Lanes],
        inv_diag: &[Lanes],
        n: usize,
        b: &[Lanes],
        out: &mut [Lanes],
    ) -> Lanes {
        let f = factor.as_ptr().cast::<f64>();
        let o = out.as_mut_ptr().cast::<f64>();
        let mut sq = Pair::zero();
        for i in 0..n {
            let row = packed_row(i);
            let (mut even, mut odd) = (Pair::zero(), Pair::zero());
            let mut j = 0;
            // SAFETY: row + j < packed_row(n) for j < i < n; out[j] for j < i is written.
            unsafe {
                while j + 1 < i {
                    even = even.fmadd(Pair::load(f.add(8 * (row + j))), Pair::load(o.add(8 * j)));
                    odd = odd.fmadd(
                        Pair::load(f.add(8 * (row + j + 1))),
                        Pair::load(o.add(8 * (j + 1))),
                    );
                    j += 2;
                }
                if j < i {
                    even = even.fmadd(Pair::load(f.add(8 * (row + j))), Pair::load(o.add(8 * j)));
                }
                let x = Pair::load(b[i].0.as_ptr())
                    .sub_mul(even.add(odd), Pair::load(inv_diag[i].0.as_ptr()));
                sq = sq.fmadd(x, x);
                x.store(o.add(8 * i));
            }
        }
        sq.lanes()
    }

    /// [`super::lanes_lower_transposed_solve`], two rows of the factor at a time (each pass
    /// over `acc` takes the updates of both). Safety: as [`lanes_lower_solve`] with `v` for
    /// `b`, and `acc` at least `n`.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn lanes_lower_transposed_solve(
        factor: &[Lanes],
        inv_diag: &[Lanes],
        n: usize,
        v: &[Lanes],
        acc: &mut [Lanes],
        out: &mut [Lanes],
    ) {
        acc[..n].iter_mut().for_each(|a| *a = Lanes::default());
        let f = factor.as_ptr().cast::<f64>();
        let a = acc.as_mut_ptr().cast::<f64>();
        let mut i = n;
        // SAFETY: every index below is below n (blocks of acc, out, v, inv_diag) or below
        // packed_row(n) (blocks of the factor).
        unsafe {
            while i >= 2 {
                let (hi, lo) = (i - 1, i - 2);
                let x_hi = Pair::load(v[hi].0.as_ptr()).sub_mul(
                    Pair::load(a.add(8 * hi)),
                    Pair::load(inv_diag[hi].0.as_ptr()),
                );
                let (row_hi, row_lo) = (packed_row(hi), packed_row(lo));
                // acc_lo += L_hi,lo x_hi, then x_lo from it.
                let acc_lo =
                    Pair::load(a.add(8 * lo)).fmadd(Pair::load(f.add(8 * (row_hi + lo))), x_hi);
                let x_lo = Pair::load(v[lo].0.as_ptr())
                    .sub_mul(acc_lo, Pair::load(inv_diag[lo].0.as_ptr()));
                x_hi.store(out[hi].0.as_mut_ptr());
                x_lo.store(out[lo].0.as_mut_ptr());
                for j in 0..lo {
                    let p = a.add(8 * j);
                    Pair::load(p)
                        .fmadd(Pair::load(f.add(8 * (row_hi + j))), x_hi)
                        .fmadd(Pair::load(f.add(8 * (row_lo + j))), x_lo)
                        .store(p);
                }
                i -= 2;
            }
            if i == 1 {
                let x = Pair::load(v[0].0.as_ptr())
                    .sub_mul(Pair::load(a), Pair::load(inv_diag[0].0.as_ptr()));
                x.store(out[0].0.as_mut_ptr());
            }
        }
    }

    /// [`super::lanes_gradient_sums`]. Safety: AVX2 and FMA present; `col`, `k` and `alpha`
    /// hold at least `n` values.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn lanes_gradient_sums(
        col: &[f64],
        n: usize,
        x: f64,
        k: &[Lanes],
        alpha: &[Lanes],
        w: &[Lanes],
    ) -> (Lanes, Lanes) {
        let (mut sa, mut sw) = (Pair::zero(), Pair::zero());
        for i in 0..n {
            let d = _mm256_set1_pd(x - col[i]);
            // SAFETY: i < n and every block holds eight f64.
            unsafe {
                let kd = Pair::load(k[i].0.as_ptr()).mul_scalar(d);
                sa = sa.fmadd(kd, Pair::load(alpha[i].0.as_ptr()));
                if let Some(wi) = w.get(i) {
                    sw = sw.fmadd(kd, Pair::load(wi.0.as_ptr()));
                }
            }
        }
        (sa.lanes(), sw.lanes())
    }

    /// [`super::exp_block`] on four lanes for arguments `≤ 0` (or NaN), the same to the bit:
    /// every kernel value is `exp(−½ · squared distance)`, so no clamp above is needed, and the
    /// one below is a `max` (`max(lo, x)` passes a NaN `x` through).
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn exp4_nonpositive(x: __m256d) -> __m256d {
        let lo = _mm256_set1_pd(-708.0);
        let shift = _mm256_set1_pd(SHIFT);
        let under = _mm256_cmp_pd::<_CMP_LT_OQ>(x, lo);
        let xc = _mm256_max_pd(lo, x);
        let t = _mm256_fmadd_pd(xc, _mm256_set1_pd(std::f64::consts::LOG2_E), shift);
        let k = _mm256_sub_pd(t, shift);
        let r = _mm256_fnmadd_pd(k, _mm256_set1_pd(LN2_HI), xc);
        let r = _mm256_fnmadd_pd(k, _mm256_set1_pd(LN2_LO), r);
        let mut p = _mm256_set1_pd(EXP_C[12]);
        for c in EXP_C[..12].iter().rev() {
            p = _mm256_fmadd_pd(p, r, _mm256_set1_pd(*c));
        }
        let bits = _mm256_slli_epi64::<52>(_mm256_add_epi64(
            _mm256_castpd_si256(t),
            _mm256_set1_epi64x(1023),
        ));
        let y = _mm256_mul_pd(p, _mm256_castsi256_pd(bits));
        _mm256_blendv_pd(y, _mm256_setzero_pd(), under)
    }

    /// [`exp4_nonpositive`] on two registers at once: one broadcast of each constant serves
    /// both, and the two polynomial chains overlap.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn exp4_nonpositive_pair(x: __m256d, y: __m256d) -> (__m256d, __m256d) {
        let lo = _mm256_set1_pd(-708.0);
        let shift = _mm256_set1_pd(SHIFT);
        let (ux, uy) = (
            _mm256_cmp_pd::<_CMP_LT_OQ>(x, lo),
            _mm256_cmp_pd::<_CMP_LT_OQ>(y, lo),
        );
        let (xc, yc) = (_mm256_max_pd(lo, x), _mm256_max_pd(lo, y));
        let log2e = _mm256_set1_pd(std::f64::consts::LOG2_E);
        let (tx, ty) = (
            _mm256_fmadd_pd(xc, log2e, shift),
            _mm256_fmadd_pd(yc, log2e, shift),
        );
        let (kx, ky) = (_mm256_sub_pd(tx, shift), _mm256_sub_pd(ty, shift));
        let (hi, lo2) = (_mm256_set1_pd(LN2_HI), _mm256_set1_pd(LN2_LO));
        let (rx, ry) = (_mm256_fnmadd_pd(kx, hi, xc), _mm256_fnmadd_pd(ky, hi, yc));
        let (rx, ry) = (_mm256_fnmadd_pd(kx, lo2, rx), _mm256_fnmadd_pd(ky, lo2, ry));
        let (mut px, mut py) = (_mm256_set1_pd(EXP_C[12]), _mm256_set1_pd(EXP_C[12]));
        for c in EXP_C[..12].iter().rev() {
            let c = _mm256_set1_pd(*c);
            px = _mm256_fmadd_pd(px, rx, c);
            py = _mm256_fmadd_pd(py, ry, c);
        }
        let one = _mm256_set1_epi64x(1023);
        let (bx, by) = (
            _mm256_slli_epi64::<52>(_mm256_add_epi64(_mm256_castpd_si256(tx), one)),
            _mm256_slli_epi64::<52>(_mm256_add_epi64(_mm256_castpd_si256(ty), one)),
        );
        let zero = _mm256_setzero_pd();
        (
            _mm256_blendv_pd(_mm256_mul_pd(px, _mm256_castsi256_pd(bx)), zero, ux),
            _mm256_blendv_pd(_mm256_mul_pd(py, _mm256_castsi256_pd(by)), zero, uy),
        )
    }

    /// Lanes `at..at + 4` that are below `n`, as a blend mask.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn live(at: usize, n: usize) -> __m256d {
        let idx = _mm256_setr_pd(0.0, 1.0, 2.0, 3.0);
        let left = _mm256_set1_pd(n as f64 - at as f64);
        _mm256_cmp_pd::<_CMP_LT_OQ>(idx, left)
    }

    /// `v[at..at + 4]`, zero past `n` (`v` holds at least `n` values; the last block of four
    /// may start past the last value, when `n` mod 8 <= 4).
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn load_upto(v: &[f64], at: usize, n: usize) -> __m256d {
        if at + 4 <= n {
            // SAFETY: at + 4 <= n <= v.len().
            unsafe { _mm256_loadu_pd(v.as_ptr().add(at)) }
        } else {
            let mut tail = [0.0; 4];
            let live = n.saturating_sub(at);
            tail[..live].copy_from_slice(&v[at.min(n)..n]);
            // SAFETY: tail holds four values.
            unsafe { _mm256_loadu_pd(tail.as_ptr()) }
        }
    }

    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn hsum(x: __m256d) -> f64 {
        let mut a = [0.0; 4];
        // SAFETY: `a` holds four f64.
        unsafe { _mm256_storeu_pd(a.as_mut_ptr(), x) };
        (a[0] + a[2]) + (a[1] + a[3])
    }

    /// [`super::nearest`], eight points (a padded block) per step as two registers with their
    /// own running minima (the same operations per distance, no FMA, so the same answer; ties
    /// go to the lowest index, as in a scan). Safety: AVX2 present; `cols` holds `s.len()`
    /// columns of `padded_len(n)`.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn nearest(cols: &[f64], n: usize, s: &[f64], inv_l: &[f64]) -> usize {
        let np = padded_len(n);
        let mut best = [_mm256_set1_pd(f64::INFINITY); 2];
        let mut best_i = [_mm256_setzero_pd(); 2];
        let mut idx = [
            _mm256_setr_pd(0.0, 1.0, 2.0, 3.0),
            _mm256_setr_pd(4.0, 5.0, 6.0, 7.0),
        ];
        let step = _mm256_set1_pd(8.0);
        for at in (0..np).step_by(8) {
            let mut r = [_mm256_setzero_pd(); 2];
            for (j, (sj, lj)) in s.iter().zip(inv_l).enumerate() {
                let (sj, lj) = (_mm256_set1_pd(*sj), _mm256_set1_pd(*lj));
                for (h, r) in r.iter_mut().enumerate() {
                    // SAFETY: at + 8 <= np and column j has np values.
                    let c = unsafe { _mm256_loadu_pd(cols.as_ptr().add(j * np + at + 4 * h)) };
                    let d = _mm256_mul_pd(_mm256_sub_pd(sj, c), lj);
                    *r = _mm256_add_pd(*r, _mm256_mul_pd(d, d));
                }
            }
            for h in 0..2 {
                let closer = _mm256_and_pd(
                    _mm256_cmp_pd::<_CMP_LT_OQ>(r[h], best[h]),
                    live(at + 4 * h, n),
                );
                best[h] = _mm256_blendv_pd(best[h], r[h], closer);
                best_i[h] = _mm256_blendv_pd(best_i[h], idx[h], closer);
                idx[h] = _mm256_add_pd(idx[h], step);
            }
        }
        let (mut b, mut bi) = ([0.0; 8], [0.0; 8]);
        // SAFETY: both arrays hold eight f64.
        unsafe {
            for h in 0..2 {
                _mm256_storeu_pd(b.as_mut_ptr().add(4 * h), best[h]);
                _mm256_storeu_pd(bi.as_mut_ptr().add(4 * h), best_i[h]);
            }
        }
        let mut out = (f64::INFINITY, f64::INFINITY);
        for l in 0..8 {
            if b[l] < out.0 || (b[l] == out.0 && bi[l] < out.1) {
                out = (b[l], bi[l]);
            }
        }
        if out.1.is_finite() {
            out.1 as usize
        } else {
            0
        }
    }

    /// [`super::se_kernel_pass`], eight centres (a padded block) per step as two registers
    /// that share the broadcasts of `m` and `p`; the totals add the two in order, as four
    /// centres at a time would. Safety: AVX2 and FMA present; `cols` holds `m.len()` columns
    /// of `padded_len(n)`, `b` and `q` at least `padded_len(n)` values, `v` empty or `n`.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn se_kernel_pass(
        cols: &[f64],
        n: usize,
        m: &[f64],
        p: &[f64],
        b: &[f64],
        v: &[f64],
        q: &mut [f64],
    ) -> [f64; 3] {
        let np = padded_len(n);
        let k = m.len();
        let half = _mm256_set1_pd(-0.5);
        let (mut tb, mut tv, mut tq) = (
            _mm256_setzero_pd(),
            _mm256_setzero_pd(),
            _mm256_setzero_pd(),
        );
        for at in (0..np).step_by(8) {
            let (mut r0, mut r1) = (_mm256_setzero_pd(), _mm256_setzero_pd());
            for j in 0..k {
                // SAFETY: at + 8 <= np and column j has np values.
                let (c0, c1) = unsafe {
                    let c = cols.as_ptr().add(j * np + at);
                    (_mm256_loadu_pd(c), _mm256_loadu_pd(c.add(4)))
                };
                let (mj, pj) = (_mm256_set1_pd(m[j]), _mm256_set1_pd(p[j]));
                let (d0, d1) = (_mm256_sub_pd(c0, mj), _mm256_sub_pd(c1, mj));
                r0 = _mm256_fmadd_pd(_mm256_mul_pd(d0, d0), pj, r0);
                r1 = _mm256_fmadd_pd(_mm256_mul_pd(d1, d1), pj, r1);
            }
            let (mut e0, mut e1) =
                exp4_nonpositive_pair(_mm256_mul_pd(r0, half), _mm256_mul_pd(r1, half));
            if at + 8 > n {
                e0 = _mm256_and_pd(e0, live(at, n));
                e1 = _mm256_and_pd(e1, live(at + 4, n));
            }
            // SAFETY: b and q hold np values.
            let (b0, b1) = unsafe {
                (
                    _mm256_loadu_pd(b.as_ptr().add(at)),
                    _mm256_loadu_pd(b.as_ptr().add(at + 4)),
                )
            };
            tb = _mm256_fmadd_pd(b1, e1, _mm256_fmadd_pd(b0, e0, tb));
            tq = _mm256_add_pd(_mm256_add_pd(tq, e0), e1);
            if !v.is_empty() {
                tv = _mm256_fmadd_pd(load_upto(v, at, n), e0, tv);
                tv = _mm256_fmadd_pd(load_upto(v, at + 4, n), e1, tv);
            }
            // SAFETY: q holds np values.
            unsafe {
                _mm256_storeu_pd(q.as_mut_ptr().add(at), e0);
                _mm256_storeu_pd(q.as_mut_ptr().add(at + 4), e1);
            }
        }
        [hsum(tb), hsum(tv), hsum(tq)]
    }

    /// [`super::se_moment_pass`], four centres at a time. Safety: AVX2 and FMA present; `cols`
    /// holds `m.len()` columns of `padded_len(n)`, `b` and `q` at least `padded_len(n)` values,
    /// `v` empty or `n`, `first` and `second` at least `m.len()`.
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn se_moment_pass(
        cols: &[f64],
        n: usize,
        m: &[f64],
        b: &[f64],
        v: &[f64],
        alpha: [f64; 3],
        q: &mut [f64],
        first: &mut [f64],
        second: &mut [f64],
    ) {
        let np = padded_len(n);
        let [ab, av, a1] = alpha;
        let (ab4, av4, a14) = (_mm256_set1_pd(ab), _mm256_set1_pd(av), _mm256_set1_pd(a1));
        let with_v = !v.is_empty() && av != 0.0;
        // The combined weight `u` of four centres, from `b`, `v` and the kernel values in `q`.
        let qp = q.as_mut_ptr();
        let weight = |at: usize| -> __m256d {
            // SAFETY: b and q hold np values, at + 4 <= np.
            let (bb, qb) = unsafe {
                (
                    _mm256_loadu_pd(b.as_ptr().add(at)),
                    _mm256_loadu_pd(qp.add(at)),
                )
            };
            let vb = if with_v {
                load_upto(v, at, n)
            } else {
                _mm256_setzero_pd()
            };
            _mm256_mul_pd(_mm256_fmadd_pd(ab4, bb, _mm256_fmadd_pd(av4, vb, a14)), qb)
        };
        // Dimensions three at a time: each dimension's two sums are chains of dependent adds
        // across all centres, so three dimensions' chains side by side keep the core busy
        // (each chain's order is that of one dimension alone). The first group computes `u`
        // and stores it over `q`; the others read it back.
        let k = m.len();
        let mut j0 = 0;
        while j0 < k {
            let group = (k - j0).min(3);
            let idx = |t: usize| j0 + t.min(group - 1);
            let mj = [
                _mm256_set1_pd(m[idx(0)]),
                _mm256_set1_pd(m[idx(1)]),
                _mm256_set1_pd(m[idx(2)]),
            ];
            let (mut f, mut g) = ([_mm256_setzero_pd(); 3], [_mm256_setzero_pd(); 3]);
            for at in (0..np).step_by(4) {
                let u = if j0 == 0 {
                    let u = weight(at);
                    // SAFETY: q holds np values.
                    unsafe { _mm256_storeu_pd(qp.add(at), u) };
                    u
                } else {
                    // SAFETY: q holds np values, at + 4 <= np.
                    unsafe { _mm256_loadu_pd(qp.add(at)) }
                };
                for t in 0..3 {
                    // Past the group's end the last dimension is summed again and dropped.
                    // SAFETY: column idx(t) holds np values, at + 4 <= np.
                    let c = unsafe { _mm256_loadu_pd(cols.as_ptr().add(idx(t) * np + at)) };
                    let d = _mm256_sub_pd(c, mj[t]);
                    let ud = _mm256_mul_pd(u, d);
                    f[t] = _mm256_add_pd(f[t], ud);
                    g[t] = _mm256_fmadd_pd(ud, d, g[t]);
                }
            }
            for t in 0..group {
                first[j0 + t] = hsum(f[t]);
                second[j0 + t] = hsum(g[t]);
            }
            j0 += group;
        }
    }

    /// [`super::lanes_kernel_vectors`], one block as two halves of four lanes. Safety: AVX2
    /// and FMA present; `cols` holds `x.len()` columns of `padded_len(n)`, `inv_len2` `x.len()`
    /// blocks, `alpha` and `kv` at least `n`.
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn lanes_kernel_vectors(
        cols: &[f64],
        n: usize,
        x: &[f64],
        from: usize,
        partial: &[Lanes],
        inv_len2: &[Lanes],
        signal_var: &Lanes,
        alpha: &[Lanes],
        kv: &mut [Lanes],
    ) -> Lanes {
        let np = padded_len(n);
        let half = _mm256_set1_pd(-0.5);
        let mut out = Lanes::default();
        // Unused lanes have no signal. With lanes 6 and 7 unused (a model of 5 or 6 GPs, as the
        // robot's), lanes 4 and 5 of two training points share one register; with 4 to 7
        // unused, they are zero. Each used lane's operations are those of the plain loop, so
        // the results are the same to the bit.
        let upper = &signal_var.0[4..];
        let halves = if upper.iter().all(|v| *v == 0.0) {
            for k in &mut kv[..n] {
                k.0[4..].fill(0.0);
            }
            1
        } else if upper[2] == 0.0 && upper[3] == 0.0 {
            // SAFETY: as the caller's; lanes 4 and 5 of every block are read and written.
            unsafe {
                lanes_four_and_five(
                    cols, n, x, from, partial, inv_len2, signal_var, alpha, kv, &mut out,
                )
            };
            1
        } else {
            2
        };
        for h in 0..halves {
            let o = 4 * h;
            // SAFETY: every block holds eight values, o + 4 <= 8.
            let sv = unsafe { _mm256_loadu_pd(signal_var.0.as_ptr().add(o)) };
            let mut mean = _mm256_setzero_pd();
            for i in 0..n {
                let mut r = if from > 0 {
                    // SAFETY: i < n <= partial.len() (checked by the caller); o + 4 <= 8.
                    unsafe { _mm256_loadu_pd(partial[i].0.as_ptr().add(o)) }
                } else {
                    _mm256_setzero_pd()
                };
                for (j, (xj, w)) in x.iter().zip(inv_len2).enumerate().skip(from) {
                    let d = xj - cols[j * np + i];
                    let w = unsafe { _mm256_loadu_pd(w.0.as_ptr().add(o)) };
                    r = _mm256_fmadd_pd(_mm256_set1_pd(d * d), w, r);
                }
                let e = _mm256_mul_pd(sv, exp4_nonpositive(_mm256_mul_pd(r, half)));
                let a = unsafe { _mm256_loadu_pd(alpha[i].0.as_ptr().add(o)) };
                mean = _mm256_fmadd_pd(e, a, mean);
                unsafe { _mm256_storeu_pd(kv[i].0.as_mut_ptr().add(o), e) };
            }
            unsafe { _mm256_storeu_pd(out.0.as_mut_ptr().add(o), mean) };
        }
        out
    }

    /// Lanes 4 and 5 of [`lanes_kernel_vectors`] (6 and 7 unused, set to zero), two training
    /// points per register: `[i: 4, 5; i + 1: 4, 5]`, with the operations of the plain loop
    /// lane by lane, then the means in the same order. Safety: as [`lanes_kernel_vectors`].
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn lanes_four_and_five(
        cols: &[f64],
        n: usize,
        x: &[f64],
        from: usize,
        partial: &[Lanes],
        inv_len2: &[Lanes],
        signal_var: &Lanes,
        alpha: &[Lanes],
        kv: &mut [Lanes],
        out: &mut Lanes,
    ) {
        let np = padded_len(n);
        let half = _mm256_set1_pd(-0.5);
        // SAFETY: every block holds eight values; lanes 4 and 5 are two of them.
        let pair = |l: &Lanes| unsafe { _mm256_broadcast_pd(&*l.0.as_ptr().add(4).cast()) };
        let sv = pair(signal_var);
        for i in (0..n).step_by(2) {
            let next = (i + 1).min(n - 1);
            let mut r = if from > 0 {
                let (p0, p1) = (&partial[i].0, &partial[next].0);
                _mm256_setr_pd(p0[4], p0[5], p1[4], p1[5])
            } else {
                _mm256_setzero_pd()
            };
            for (j, (xj, w)) in x.iter().zip(inv_len2).enumerate().skip(from) {
                let (d0, d1) = (xj - cols[j * np + i], xj - cols[j * np + next]);
                let dd = _mm256_setr_pd(d0 * d0, d0 * d0, d1 * d1, d1 * d1);
                r = _mm256_fmadd_pd(dd, pair(w), r);
            }
            let e = _mm256_mul_pd(sv, exp4_nonpositive(_mm256_mul_pd(r, half)));
            // SAFETY: i, next < n <= kv.len(); lanes 4..6 of a block are two f64.
            unsafe {
                _mm_storeu_pd(kv[i].0.as_mut_ptr().add(4), _mm256_castpd256_pd128(e));
                if next > i {
                    _mm_storeu_pd(
                        kv[next].0.as_mut_ptr().add(4),
                        _mm256_extractf128_pd::<1>(e),
                    );
                }
            }
        }
        let mut mean = _mm_setzero_pd();
        for (k, a) in kv[..n].iter_mut().zip(alpha) {
            k.0[6..].fill(0.0);
            // SAFETY: lanes 4..6 of a block are two f64.
            unsafe {
                let (kk, aa) = (
                    _mm_loadu_pd(k.0.as_ptr().add(4)),
                    _mm_loadu_pd(a.0.as_ptr().add(4)),
                );
                mean = _mm_fmadd_pd(kk, aa, mean);
            }
        }
        // SAFETY: lanes 4..6 of a block are two f64.
        unsafe { _mm_storeu_pd(out.0.as_mut_ptr().add(4), mean) };
    }
}

/// The SE-sum passes and the GP kernel vector in explicit AVX-512 (eight lanes, one block per
/// register): the same algorithms as the portable code.
#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::{padded_len, Lanes, EXP_C, LANES, LN2_HI, LN2_LO, SHIFT};
    use std::arch::x86_64::*;

    /// [`super::exp_block`] on eight lanes.
    #[inline]
    #[target_feature(enable = "avx512f,fma")]
    fn exp8(x: __m512d) -> __m512d {
        let lo = _mm512_set1_pd(-708.0);
        let hi = _mm512_set1_pd(709.0);
        let shift = _mm512_set1_pd(SHIFT);
        // NaN: the comparisons are false and the NaN passes through the blends.
        let under = _mm512_cmp_pd_mask::<_CMP_LT_OQ>(x, lo);
        let xc = _mm512_mask_blend_pd(under, x, lo);
        let over = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(xc, hi);
        let xc = _mm512_mask_blend_pd(over, xc, hi);
        let t = _mm512_fmadd_pd(xc, _mm512_set1_pd(std::f64::consts::LOG2_E), shift);
        let k = _mm512_sub_pd(t, shift);
        let r = _mm512_fnmadd_pd(k, _mm512_set1_pd(LN2_HI), xc);
        let r = _mm512_fnmadd_pd(k, _mm512_set1_pd(LN2_LO), r);
        let mut p = _mm512_set1_pd(EXP_C[12]);
        for c in EXP_C[..12].iter().rev() {
            p = _mm512_fmadd_pd(p, r, _mm512_set1_pd(*c));
        }
        let bits = _mm512_slli_epi64::<52>(_mm512_add_epi64(
            _mm512_castpd_si512(t),
            _mm512_set1_epi64(1023),
        ));
        let y = _mm512_mul_pd(p, _mm512_castsi512_pd(bits));
        _mm512_mask_blend_pd(under, y, _mm512_setzero_pd())
    }

    /// The lanes of the block at `at` that are below `n`.
    #[inline(always)]
    fn live(at: usize, n: usize) -> __mmask8 {
        if at + LANES <= n {
            0xff
        } else {
            ((1u16 << (n - at)) - 1) as u8
        }
    }

    /// [`super::se_kernel_pass`]. Safety: AVX-512F and FMA present; `cols` holds `m.len()`
    /// columns of `padded_len(n)`, `b` and `q` at least `padded_len(n)` values, `v` empty or `n`.
    #[target_feature(enable = "avx512f,fma")]
    pub(super) unsafe fn se_kernel_pass(
        cols: &[f64],
        n: usize,
        m: &[f64],
        p: &[f64],
        b: &[f64],
        v: &[f64],
        q: &mut [f64],
    ) -> [f64; 3] {
        let np = padded_len(n);
        let k = m.len();
        let half = _mm512_set1_pd(-0.5);
        let (mut tb, mut tv, mut tq) = (
            _mm512_setzero_pd(),
            _mm512_setzero_pd(),
            _mm512_setzero_pd(),
        );
        for at in (0..np).step_by(LANES) {
            let mut r = _mm512_setzero_pd();
            for j in 0..k {
                // SAFETY: at + 8 <= np and column j has np values.
                let c = unsafe { _mm512_loadu_pd(cols.as_ptr().add(j * np + at)) };
                let d = _mm512_sub_pd(c, _mm512_set1_pd(m[j]));
                r = _mm512_fmadd_pd(_mm512_mul_pd(d, d), _mm512_set1_pd(p[j]), r);
            }
            let live = live(at, n);
            let e = _mm512_maskz_mov_pd(live, exp8(_mm512_mul_pd(r, half)));
            // SAFETY: b and q hold np values; the masked load reads v only below n.
            let bb = unsafe { _mm512_loadu_pd(b.as_ptr().add(at)) };
            tb = _mm512_fmadd_pd(bb, e, tb);
            tq = _mm512_add_pd(tq, e);
            if !v.is_empty() {
                let vb = unsafe { _mm512_maskz_loadu_pd(live, v.as_ptr().add(at)) };
                tv = _mm512_fmadd_pd(vb, e, tv);
            }
            unsafe { _mm512_storeu_pd(q.as_mut_ptr().add(at), e) };
        }
        [
            _mm512_reduce_add_pd(tb),
            _mm512_reduce_add_pd(tv),
            _mm512_reduce_add_pd(tq),
        ]
    }

    /// [`super::se_moment_pass`]. Safety: as [`se_kernel_pass`], and `first`, `second` hold
    /// `m.len()` values.
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx512f,fma")]
    pub(super) unsafe fn se_moment_pass(
        cols: &[f64],
        n: usize,
        m: &[f64],
        b: &[f64],
        v: &[f64],
        alpha: [f64; 3],
        q: &mut [f64],
        first: &mut [f64],
        second: &mut [f64],
    ) {
        let np = padded_len(n);
        let [ab, av, a1] = alpha;
        let (ab, av, a1) = (_mm512_set1_pd(ab), _mm512_set1_pd(av), _mm512_set1_pd(a1));
        let with_v = !v.is_empty();
        for at in (0..np).step_by(LANES) {
            // SAFETY: b and q hold np values; the masked load reads v only below n.
            let bb = unsafe { _mm512_loadu_pd(b.as_ptr().add(at)) };
            let vb = if with_v {
                unsafe { _mm512_maskz_loadu_pd(live(at, n), v.as_ptr().add(at)) }
            } else {
                _mm512_setzero_pd()
            };
            let qb = unsafe { _mm512_loadu_pd(q.as_ptr().add(at)) };
            let u = _mm512_mul_pd(_mm512_fmadd_pd(ab, bb, _mm512_fmadd_pd(av, vb, a1)), qb);
            unsafe { _mm512_storeu_pd(q.as_mut_ptr().add(at), u) };
        }
        for j in 0..m.len() {
            let mj = _mm512_set1_pd(m[j]);
            let (mut f, mut g) = (_mm512_setzero_pd(), _mm512_setzero_pd());
            for at in (0..np).step_by(LANES) {
                // SAFETY: column j and q hold np values.
                let c = unsafe { _mm512_loadu_pd(cols.as_ptr().add(j * np + at)) };
                let u = unsafe { _mm512_loadu_pd(q.as_ptr().add(at)) };
                let d = _mm512_sub_pd(c, mj);
                let ud = _mm512_mul_pd(u, d);
                f = _mm512_add_pd(f, ud);
                g = _mm512_fmadd_pd(ud, d, g);
            }
            first[j] = _mm512_reduce_add_pd(f);
            second[j] = _mm512_reduce_add_pd(g);
        }
    }

    /// [`super::lanes_lower_solve`]. Safety: AVX-512F and FMA present; `factor` holds
    /// `packed_row(n)` blocks, `inv_diag`, `b`, `acc` and `out` at least `n`.
    #[target_feature(enable = "avx512f,fma")]
    pub(super) unsafe fn lanes_lower_solve(
        factor: &[Lanes],
        inv_diag: &[Lanes],
        n: usize,
        b: &[Lanes],
        acc: &mut [Lanes],
        out: &mut [Lanes],
    ) -> Lanes {
        let (f, a, o) = (factor.as_ptr(), acc.as_mut_ptr(), out.as_mut_ptr());
        let mut sq = _mm512_setzero_pd();
        for i in 0..n {
            // SAFETY: i < n and every block is 64-byte aligned.
            let x = unsafe {
                let s = if i == 0 {
                    _mm512_load_pd(b[i].0.as_ptr())
                } else {
                    _mm512_sub_pd(
                        _mm512_load_pd(b[i].0.as_ptr()),
                        _mm512_load_pd((*a.add(i)).0.as_ptr()),
                    )
                };
                _mm512_mul_pd(s, _mm512_load_pd(inv_diag[i].0.as_ptr()))
            };
            sq = _mm512_fmadd_pd(x, x, sq);
            // SAFETY: i < n <= out.len().
            unsafe { _mm512_store_pd((*o.add(i)).0.as_mut_ptr(), x) };
            for j in i + 1..n {
                // SAFETY: packed_row(j) + i < packed_row(n) and j < n; the first update of
                // acc[j] (at i = 0) writes instead of adding.
                unsafe {
                    let l = _mm512_load_pd((*f.add(super::packed_row(j) + i)).0.as_ptr());
                    let p = (*a.add(j)).0.as_mut_ptr();
                    let v = if i == 0 {
                        _mm512_mul_pd(l, x)
                    } else {
                        _mm512_fmadd_pd(l, x, _mm512_load_pd(p))
                    };
                    _mm512_store_pd(p, v);
                }
            }
        }
        let mut r = Lanes::default();
        // SAFETY: r is a 64-byte aligned block.
        unsafe { _mm512_store_pd(r.0.as_mut_ptr(), sq) };
        r
    }

    /// [`super::lanes_lower_transposed_solve`]. Safety: as [`lanes_lower_solve`] with `v` for `b`.
    #[target_feature(enable = "avx512f,fma")]
    pub(super) unsafe fn lanes_lower_transposed_solve(
        factor: &[Lanes],
        inv_diag: &[Lanes],
        n: usize,
        v: &[Lanes],
        acc: &mut [Lanes],
        out: &mut [Lanes],
    ) {
        let (f, a, o) = (factor.as_ptr(), acc.as_mut_ptr(), out.as_mut_ptr());
        for i in (0..n).rev() {
            // SAFETY: i < n and every block is 64-byte aligned.
            let x = unsafe {
                let s = if i == n - 1 {
                    _mm512_load_pd(v[i].0.as_ptr())
                } else {
                    _mm512_sub_pd(
                        _mm512_load_pd(v[i].0.as_ptr()),
                        _mm512_load_pd((*a.add(i)).0.as_ptr()),
                    )
                };
                _mm512_mul_pd(s, _mm512_load_pd(inv_diag[i].0.as_ptr()))
            };
            // SAFETY: i < n <= out.len().
            unsafe { _mm512_store_pd((*o.add(i)).0.as_mut_ptr(), x) };
            let row = super::packed_row(i);
            for j in 0..i {
                // SAFETY: row + j < packed_row(n) and j < n; the first update of acc[j] (at
                // i = n − 1) writes instead of adding.
                unsafe {
                    let l = _mm512_load_pd((*f.add(row + j)).0.as_ptr());
                    let p = (*a.add(j)).0.as_mut_ptr();
                    let u = if i == n - 1 {
                        _mm512_mul_pd(l, x)
                    } else {
                        _mm512_fmadd_pd(l, x, _mm512_load_pd(p))
                    };
                    _mm512_store_pd(p, u);
                }
            }
        }
    }

    /// [`super::lanes_gradient_sums`]. Safety: AVX-512F and FMA present; `col`, `k` and
    /// `alpha` hold at least `n` values.
    #[target_feature(enable = "avx512f,fma")]
    pub(super) unsafe fn lanes_gradient_sums(
        col: &[f64],
        n: usize,
        x: f64,
        k: &[Lanes],
        alpha: &[Lanes],
        w: &[Lanes],
    ) -> (Lanes, Lanes) {
        let (mut sa, mut sw) = (_mm512_setzero_pd(), _mm512_setzero_pd());
        for i in 0..n {
            let d = _mm512_set1_pd(x - col[i]);
            // SAFETY: i < n and every block is 64-byte aligned.
            unsafe {
                let kd = _mm512_mul_pd(_mm512_load_pd(k[i].0.as_ptr()), d);
                sa = _mm512_fmadd_pd(kd, _mm512_load_pd(alpha[i].0.as_ptr()), sa);
                if let Some(wi) = w.get(i) {
                    sw = _mm512_fmadd_pd(kd, _mm512_load_pd(wi.0.as_ptr()), sw);
                }
            }
        }
        let (mut a, mut b) = (Lanes::default(), Lanes::default());
        // SAFETY: both are 64-byte aligned blocks.
        unsafe {
            _mm512_store_pd(a.0.as_mut_ptr(), sa);
            _mm512_store_pd(b.0.as_mut_ptr(), sw);
        }
        (a, b)
    }

    /// [`super::nearest`] (the same operations per distance, no FMA, so the same answer).
    /// Safety: AVX-512F present; `cols` holds `s.len()` columns of `padded_len(n)`.
    #[target_feature(enable = "avx512f,fma")]
    pub(super) unsafe fn nearest(cols: &[f64], n: usize, s: &[f64], inv_l: &[f64]) -> usize {
        let np = padded_len(n);
        let mut best = _mm512_set1_pd(f64::INFINITY);
        let mut best_i = _mm512_setzero_pd();
        let mut idx = _mm512_setr_pd(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0);
        let step = _mm512_set1_pd(LANES as f64);
        for at in (0..np).step_by(LANES) {
            let mut r = _mm512_setzero_pd();
            for (j, (sj, lj)) in s.iter().zip(inv_l).enumerate() {
                // SAFETY: at + 8 <= np and column j has np values.
                let c = unsafe { _mm512_loadu_pd(cols.as_ptr().add(j * np + at)) };
                let d = _mm512_mul_pd(_mm512_sub_pd(_mm512_set1_pd(*sj), c), _mm512_set1_pd(*lj));
                r = _mm512_add_pd(r, _mm512_mul_pd(d, d));
            }
            let closer = _mm512_cmp_pd_mask::<_CMP_LT_OQ>(r, best) & live(at, n);
            best = _mm512_mask_blend_pd(closer, best, r);
            best_i = _mm512_mask_blend_pd(closer, best_i, idx);
            idx = _mm512_add_pd(idx, step);
        }
        let (mut b, mut bi) = ([0.0; LANES], [0.0; LANES]);
        // SAFETY: both arrays hold eight f64.
        unsafe {
            _mm512_storeu_pd(b.as_mut_ptr(), best);
            _mm512_storeu_pd(bi.as_mut_ptr(), best_i);
        }
        let mut out = (f64::INFINITY, f64::INFINITY);
        for l in 0..LANES {
            if b[l] < out.0 || (b[l] == out.0 && bi[l] < out.1) {
                out = (b[l], bi[l]);
            }
        }
        if out.1.is_finite() {
            out.1 as usize
        } else {
            0
        }
    }

    /// [`super::lanes_kernel_vectors`]. Safety: AVX-512F and FMA present; `cols` holds
    /// `x.len()` columns of `padded_len(n)`, `inv_len2` `x.len()` blocks, `alpha` and `kv` at
    /// least `n`.
    #[allow(clippy::too_many_arguments)]
    #[target_feature(enable = "avx512f,fma")]
    pub(super) unsafe fn lanes_kernel_vectors(
        cols: &[f64],
        n: usize,
        x: &[f64],
        from: usize,
        partial: &[Lanes],
        inv_len2: &[Lanes],
        signal_var: &Lanes,
        alpha: &[Lanes],
        kv: &mut [Lanes],
    ) -> Lanes {
        let np = padded_len(n);
        let half = _mm512_set1_pd(-0.5);
        // SAFETY (all loads and stores): blocks are 64-byte aligned; i < n.
        let sv = unsafe { _mm512_load_pd(signal_var.0.as_ptr()) };
        let mut mean = _mm512_setzero_pd();
        for i in 0..n {
            let mut r = if from > 0 {
                unsafe { _mm512_load_pd(partial[i].0.as_ptr()) }
            } else {
                _mm512_setzero_pd()
            };
            for (j, (xj, w)) in x.iter().zip(inv_len2).enumerate().skip(from) {
                let d = xj - cols[j * np + i];
                let w = unsafe { _mm512_load_pd(w.0.as_ptr()) };
                r = _mm512_fmadd_pd(_mm512_set1_pd(d * d), w, r);
            }
            let e = _mm512_mul_pd(sv, exp8(_mm512_mul_pd(r, half)));
            let a = unsafe { _mm512_load_pd(alpha[i].0.as_ptr()) };
            mean = _mm512_fmadd_pd(e, a, mean);
            unsafe { _mm512_store_pd(kv[i].0.as_mut_ptr(), e) };
        }
        let mut out = Lanes::default();
        unsafe { _mm512_store_pd(out.0.as_mut_ptr(), mean) };
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_matches_std_to_a_few_ulp() {
        let mut worst = 0.0f64;
        let mut x = -708.0;
        while x < 709.0 {
            let (got, want) = (exp(x), x.exp());
            worst = worst.max(((got - want) / want).abs());
            x += 0.0137;
        }
        assert!(worst < 5e-16, "worst relative error {worst}");
        assert_eq!(exp(0.0), 1.0);
        assert_eq!(exp(-800.0), 0.0);
        assert!(exp(f64::NAN).is_nan());
        assert!(exp(f64::NEG_INFINITY) == 0.0);
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_avx2_exp_matches_the_portable_one() {
        if !has_avx2_fma() {
            return;
        }
        let xs = [-800.0, -708.5, -700.0, -3.3, -0.2, -1e-9, 0.0];
        let (cols, b) = (vec![0.0; LANES], vec![1.0; LANES]);
        for x in xs {
            // One centre at 0, mean 1, p = −2x: q = exp(x).
            let mut q = vec![0.0; LANES];
            let [t, _, _] = se_kernel_pass(&cols, 1, &[1.0], &[-2.0 * x], &b, &[], &mut q);
            let want = exp_block([x; LANES])[0];
            assert!(
                t == want || (t - want).abs() <= 4e-16 * want,
                "exp({x}): {t} vs {want}"
            );
        }
    }

    /// Every implementation (portable, AVX2, AVX-512, whichever this CPU has) gives the same
    /// results to rounding on the same inputs.
    #[test]
    fn every_implementation_agrees() {
        // Every remainder mod 8: the AVX2 path runs blocks of four, whose last one may start
        // past the last centre.
        for n in [45, 44, 41, 40, 33, 17, 9, 1] {
            implementations_agree_at(n);
        }
    }

    fn implementations_agree_at(n: usize) {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(17 + n as u64);
        let k = 6;
        let np = padded_len(n);
        let rows: Vec<f64> = (0..n * k).map(|_| rng.random_range(-1.0..1.0)).collect();
        let cols = to_columns(&rows, k);
        let mut b: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        b.resize(np, 0.0);
        let v: Vec<f64> = (0..n).map(|_| rng.random_range(0.0..3.0)).collect();
        let m: Vec<f64> = (0..k).map(|_| rng.random_range(-0.5..0.5)).collect();
        let p: Vec<f64> = (0..k).map(|_| rng.random_range(0.5..4.0)).collect();
        // Eight lower-triangular factors (one per lane), packed by row, diagonal away from zero.
        let mut tri = vec![Lanes::default(); packed_row(n)];
        let mut inv_diag = vec![Lanes::default(); n];
        for i in 0..n {
            for j in 0..=i {
                for l in 0..LANES {
                    tri[packed_row(i) + j].0[l] = if i == j {
                        2.0 + rng.random_range(0.0..1.0)
                    } else {
                        0.3 * rng.random_range(-1.0..1.0)
                    };
                }
            }
            for l in 0..LANES {
                inv_diag[i].0[l] = 1.0 / tri[packed_row(i) + i].0[l];
            }
        }
        let lanes = |len: usize, rng: &mut rand_chacha::ChaCha8Rng, lo: f64, hi: f64| {
            (0..len)
                .map(|_| Lanes(std::array::from_fn(|_| rng.random_range(lo..hi))))
                .collect::<Vec<_>>()
        };
        let inv_len2 = lanes(k, &mut rng, 0.5, 4.0);
        let alpha = lanes(n, &mut rng, -1.0, 1.0);
        let sv = Lanes(std::array::from_fn(|l| 0.5 + l as f64 * 0.1));
        let run = || {
            let mut q = vec![0.0; np];
            let totals = se_kernel_pass(&cols, n, &m, &p, &b, &v, &mut q);
            let (mut f, mut g) = (vec![0.0; k], vec![0.0; k]);
            se_moment_pass(
                &cols,
                n,
                &m,
                &b,
                &v,
                [0.7, -0.2, 0.1],
                &mut q,
                &mut f,
                &mut g,
            );
            // Every lane used, lanes 6 and 7 unused (the robot's six GPs), lanes 4 to 7 unused.
            let mut narrow = Vec::new();
            for used in [6, 4] {
                let sv_used = Lanes(std::array::from_fn(
                    |l| if l < used { sv.0[l] } else { 0.0 },
                ));
                let mut kv = vec![Lanes::splat(f64::NAN); n];
                let mean = lanes_kernel_vectors(
                    &cols,
                    n,
                    &m,
                    0,
                    &[],
                    &inv_len2,
                    &sv_used,
                    &alpha,
                    &mut kv,
                );
                narrow.extend(kv.iter().chain([&mean]).flat_map(|b| b.0));
                // From the first three inputs' partial distances: the same bits.
                let mut partial = vec![Lanes::default(); n];
                lanes_partial_distances(&cols, n, &m[..3], &inv_len2, &mut partial);
                let mut from = vec![Lanes::splat(f64::NAN); n];
                let continued = lanes_kernel_vectors(
                    &cols, n, &m, 3, &partial, &inv_len2, &sv_used, &alpha, &mut from,
                );
                assert_eq!((&from, continued), (&kv, mean), "n = {n}, {used} lanes");
            }
            let mut kv = vec![Lanes::default(); n];
            let mean = lanes_kernel_vectors(&cols, n, &m, 0, &[], &inv_len2, &sv, &alpha, &mut kv);
            let mut partial = vec![Lanes::default(); n];
            lanes_partial_distances(&cols, n, &m[..2], &inv_len2, &mut partial);
            let mut from = vec![Lanes::default(); n];
            let continued =
                lanes_kernel_vectors(&cols, n, &m, 2, &partial, &inv_len2, &sv, &alpha, &mut from);
            assert_eq!((&from, continued), (&kv, mean), "n = {n}, every lane");
            let (mut lo, mut up) = (vec![Lanes::default(); n], vec![Lanes::default(); n]);
            let mut acc = vec![Lanes::default(); n];
            let sq = lanes_lower_solve(&tri, &inv_diag, n, &kv, &mut acc, &mut lo);
            lanes_lower_transposed_solve(&tri, &inv_diag, n, &lo, &mut acc, &mut up);
            let (sa, sw) = lanes_gradient_sums(&cols[2 * np..], n, 0.3, &kv, &alpha, &lo);
            // Weights of the first half only: the same sums as those weights padded with zeros.
            let half = n / 2;
            let mut padded = lo.clone();
            padded[half..].fill(Lanes::default());
            let short = lanes_gradient_sums(&cols[2 * np..], n, 0.3, &kv, &alpha, &lo[..half]);
            let zeros = lanes_gradient_sums(&cols[2 * np..], n, 0.3, &kv, &alpha, &padded);
            assert_eq!(short, zeros, "n = {n}: short weights against zero padding");
            let near = nearest(&cols, n, &m, &p);
            let mut all = totals.to_vec();
            all.extend(narrow);
            all.extend(f.iter().chain(&g));
            for x in kv
                .iter()
                .chain(&lo)
                .chain(&up)
                .chain([&mean, &sq, &sa, &sw, &short.1])
            {
                all.extend(x.0);
            }
            (all, near)
        };
        let mut results = Vec::new();
        for level in [2u8, 1, 0] {
            MAX_LEVEL.store(level, std::sync::atomic::Ordering::Relaxed);
            results.push(run());
        }
        MAX_LEVEL.store(0, std::sync::atomic::Ordering::Relaxed);
        let (want, near) = &results[0];
        for (level, (got, got_near)) in results.iter().enumerate().skip(1) {
            assert_eq!(got_near, near, "nearest, level {level}");
            let scale = want.iter().fold(1e-300f64, |a, x| a.max(x.abs()));
            for (i, (g, w)) in got.iter().zip(want).enumerate() {
                assert!(
                    (g - w).abs() <= 1e-12 * scale.max(w.abs()),
                    "n = {n}, value {i}, level {level}: {g:e} vs portable {w:e}"
                );
            }
        }
    }

    #[test]
    fn columns_pad_with_zeros() {
        let cols = to_columns(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], 2);
        assert_eq!(cols.len(), 2 * LANES);
        assert_eq!(&cols[..4], &[1.0, 3.0, 5.0, 0.0]);
        assert_eq!(&cols[LANES..LANES + 4], &[2.0, 4.0, 6.0, 0.0]);
    }

    #[test]
    fn nearest_finds_the_first_of_equal_points_like_a_scan() {
        // Points 3 and 12 coincide; the scan's answer is 3.
        let k = 2;
        let mut rows: Vec<f64> = (0..20)
            .flat_map(|i| [i as f64 * 0.3, (i as f64).sin()])
            .collect();
        rows[12 * k] = rows[3 * k];
        rows[12 * k + 1] = rows[3 * k + 1];
        let cols = to_columns(&rows, k);
        let s = [rows[3 * k] + 1e-3, rows[3 * k + 1]];
        assert_eq!(nearest(&cols, 20, &s, &[2.0, 0.5]), 3);
        // The last point (in the padded tail block).
        let s = [rows[19 * k], rows[19 * k + 1]];
        assert_eq!(nearest(&cols, 20, &s, &[2.0, 0.5]), 19);
    }

    #[test]
    fn triangular_solves_invert_the_factor_in_every_lane() {
        let n = 19;
        let l = |i: usize, j: usize, lane: usize| -> f64 {
            if j > i {
                0.0
            } else if i == j {
                2.0 + i as f64 * 0.1 + lane as f64 * 0.05
            } else {
                ((i * 7 + j * 3 + lane) % 5) as f64 * 0.1 - 0.2
            }
        };
        let mut packed = vec![Lanes::default(); packed_row(n)];
        let mut inv_diag = vec![Lanes::default(); n];
        for i in 0..n {
            for j in 0..=i {
                packed[packed_row(i) + j] = Lanes(std::array::from_fn(|g| l(i, j, g)));
            }
            inv_diag[i] = Lanes(std::array::from_fn(|g| 1.0 / l(i, i, g)));
        }
        let b: Vec<Lanes> = (0..n)
            .map(|i| Lanes(std::array::from_fn(|g| (i as f64 * 0.7 + g as f64).cos())))
            .collect();
        let (mut v, mut w, mut acc) = (
            vec![Lanes::default(); n],
            vec![Lanes::default(); n],
            vec![Lanes::default(); n],
        );
        let sq = lanes_lower_solve(&packed, &inv_diag, n, &b, &mut acc, &mut v);
        lanes_lower_transposed_solve(&packed, &inv_diag, n, &v, &mut acc, &mut w);
        for g in 0..LANES {
            for i in 0..n {
                let lv: f64 = (0..n).map(|j| l(i, j, g) * v[j].0[g]).sum();
                assert!((lv - b[i].0[g]).abs() < 1e-13, "lane {g} row {i}: {lv}");
                let ltw: f64 = (0..n).map(|j| l(j, i, g) * w[j].0[g]).sum();
                assert!((ltw - v[i].0[g]).abs() < 1e-13, "lane {g} row {i}: {ltw}");
            }
            let want: f64 = v.iter().map(|x| x.0[g] * x.0[g]).sum();
            assert!((sq.0[g] - want).abs() < 1e-13);
        }
    }
}
