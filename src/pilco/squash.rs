//! PILCO's squashing of a policy's output into the action box: `a = c + h sin(u)` per entry, and
//! its moments for a Gaussian `u ~ N(m, S)` in closed form (`E[sin u] = e^{−s²/2} sin m`,
//! `E[sin uᵢ sin uⱼ] = ½ (e^{−(sᵢᵢ+sⱼⱼ−2sᵢⱼ)/2} cos(mᵢ−mⱼ) − e^{−(sᵢᵢ+sⱼⱼ+2sᵢⱼ)/2} cos(mᵢ+mⱼ))`,
//! `Cov[u, sin uⱼ] = S_{:,j} e^{−sⱼⱼ/2} cos mⱼ`).

use super::moments::MomentPrediction;
use nalgebra::{DMatrix, DVector};

/// The moments of `centre + half ∘ sin(u)` for `u ~ N(m, s)` (all of one length `D`).
pub fn squash_moments(
    centre: &[f64],
    half: &[f64],
    m: &[f64],
    s: &DMatrix<f64>,
) -> MomentPrediction {
    let d = m.len();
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
    let input_cov = DMatrix::from_fn(d, d, |k, j| {
        s[(k, j)] * half[j] * (-0.5 * s[(j, j)]).exp() * m[j].cos()
    });
    MomentPrediction {
        mean,
        cov,
        input_cov,
    }
}
