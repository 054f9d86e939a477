//! PILCO's squashing of a policy's output into the action box: `a = c + h sin(u)` per entry, and
//! its moments for a Gaussian `u ~ N(m, S)` in closed form (`E[sin u] = e^{−s²/2} sin m`,
//! `E[sin uᵢ sin uⱼ] = ½ (e^{−(sᵢᵢ+sⱼⱼ−2sᵢⱼ)/2} cos(mᵢ−mⱼ) − e^{−(sᵢᵢ+sⱼⱼ+2sᵢⱼ)/2} cos(mᵢ+mⱼ))`,
//! `Cov[u, sin uⱼ] = S_{:,j} e^{−sⱼⱼ/2} cos mⱼ`), with their derivatives with respect to `m`
//! and `S`.

use super::moments::MomentPrediction;
use super::moments::{check_distribution, symmetrise_columns, MomentDerivatives, MomentError};
use nalgebra::{DMatrix, DVector};

/// Checks that the box's centre and half-widths have `d` finite entries.
fn check_box(centre: &[f64], half: &[f64], d: usize) -> Result<(), MomentError> {
    if centre.len() != d || half.len() != d {
        return Err(MomentError::Parameters(format!(
            "an action box of {} centres and {} half-widths for {d} actions",
            centre.len(),
            half.len()
        )));
    }
    if centre.iter().chain(half).any(|v| !v.is_finite()) {
        return Err(MomentError::Parameters("a non-finite action box".into()));
    }
    Ok(())
}

/// The moments of `centre + half ∘ sin(u)` for `u ~ N(m, s)` (all of one length `D`).
pub fn squash_moments(
    centre: &[f64],
    half: &[f64],
    m: &[f64],
    s: &DMatrix<f64>,
) -> Result<MomentPrediction, MomentError> {
    let d = m.len();
    check_distribution(d, m, s)?;
    check_box(centre, half, d)?;
    let mean = DVector::from_fn(d, |i, _| {
        centre[i] + half[i] * (-0.5 * s[(i, i)]).exp() * m[i].sin()
    });
    let cov = DMatrix::from_fn(d, d, |i, j| {
        let (sii, sjj, sij) = (s[(i, i)], s[(j, j)], s[(i, j)]);
        let e_ss = 0.5
            * ((-0.5 * (sii + sjj - 2.0 * sij)).exp() * (m[i] - m[j]).cos()
                - (-0.5 * (sii + sjj + 2.0 * sij)).exp() * (m[i] + m[j]).cos());
        let e_i = (-0.5 * sii).exp() * m[i].sin();
        let e_j = (-0.5 * sjj).exp() * m[j].sin();
        half[i] * half[j] * (e_ss - e_i * e_j)
    });
    let gain = squash_gain(half, m, s);
    let input_cov = DMatrix::from_fn(d, d, |k, j| s[(k, j)] * gain[j]);
    Ok(MomentPrediction {
        mean,
        cov,
        input_cov,
    })
}

/// `E[∂aⱼ/∂uⱼ] = hⱼ e^{−sⱼⱼ/2} cos mⱼ`: by Stein's lemma `Cov[x, a] = Cov[x, u] diag(gain)` for
/// any `x` jointly Gaussian with `u`, which is how the state–action covariance is formed.
pub(crate) fn squash_gain(half: &[f64], m: &[f64], s: &DMatrix<f64>) -> DVector<f64> {
    DVector::from_fn(m.len(), |j, _| {
        half[j] * (-0.5 * s[(j, j)]).exp() * m[j].cos()
    })
}

/// The squashed moments ([`squash_moments`]) and their derivatives with respect to `m` and `s`
/// (layout and symmetric convention of [`MomentDerivatives`]; `input_cov` is `Cov[u, a]`).
pub fn squash_moments_with_derivatives(
    centre: &[f64],
    half: &[f64],
    m: &[f64],
    s: &DMatrix<f64>,
) -> Result<(MomentPrediction, MomentDerivatives), MomentError> {
    let p = squash_moments(centre, half, m, s)?;
    let d = m.len();
    let mut g = MomentDerivatives::zeros(d, d);
    let ex = |i: usize| (-0.5 * s[(i, i)]).exp();
    for i in 0..d {
        g.mean_mu[(i, i)] = half[i] * ex(i) * m[i].cos();
        g.mean_sigma[(i, i + i * d)] = -0.5 * half[i] * ex(i) * m[i].sin();
    }
    for i in 0..d {
        for j in 0..d {
            let (sii, sjj, sij) = (s[(i, i)], s[(j, j)], s[(i, j)]);
            let a = (-0.5 * (sii + sjj - 2.0 * sij)).exp();
            let b = (-0.5 * (sii + sjj + 2.0 * sij)).exp();
            let (cm, cp) = ((m[i] - m[j]).cos(), (m[i] + m[j]).cos());
            let (sm, sp) = ((m[i] - m[j]).sin(), (m[i] + m[j]).sin());
            let (e_i, e_j) = (ex(i) * m[i].sin(), ex(j) * m[j].sin());
            let (de_i, de_j) = (ex(i) * m[i].cos(), ex(j) * m[j].cos());
            let hh = half[i] * half[j];
            let row = i + j * d;
            // ∂/∂mᵢ and ∂/∂mⱼ (the same entry when i = j: the partials add).
            g.cov_mu[(row, i)] += hh * (0.5 * (-a * sm + b * sp) - de_i * e_j);
            g.cov_mu[(row, j)] += hh * (0.5 * (a * sm + b * sp) - e_i * de_j);
            // ∂/∂sᵢᵢ, ∂/∂sⱼⱼ and ∂/∂sᵢⱼ (raw; symmetrised below).
            let d_diag = 0.5 * (-0.5 * a * cm + 0.5 * b * cp);
            g.cov_sigma[(row, i + i * d)] += hh * (d_diag + 0.5 * e_i * e_j);
            g.cov_sigma[(row, j + j * d)] += hh * (d_diag + 0.5 * e_i * e_j);
            g.cov_sigma[(row, i + j * d)] += hh * 0.5 * (a * cm + b * cp);
        }
    }
    let gain = squash_gain(half, m, s);
    for j in 0..d {
        let d_gain_m = -half[j] * ex(j) * m[j].sin();
        for k in 0..d {
            let row = k + j * d;
            g.input_cov_mu[(row, j)] = s[(k, j)] * d_gain_m;
            g.input_cov_sigma[(row, k + j * d)] += gain[j];
            g.input_cov_sigma[(row, j + j * d)] += s[(k, j)] * (-0.5 * gain[j]);
        }
    }
    for j in [&mut g.mean_sigma, &mut g.cov_sigma, &mut g.input_cov_sigma] {
        symmetrise_columns(j, d);
    }
    Ok((p, g))
}
