//! One Newton pass and step: an expert's log density, gradient and Hessian at `x` from its
//! kernel moments ([`super::moments`]), the Jacobian of the expert's frame map, and the ascent
//! step (Newton's, or EM's where `-H` is not positive definite), capped and wrapped.

use super::moments::{moments_dispatch, moments_f32_dispatch};
use crate::kernels::ExpertScorer;
use crate::{Precision, MOTION_DIM};
use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};
use se3::Motion;

/// One expert's contribution at `x`: log density, gradient and Hessian in the common frame.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Pass {
    pub logp: f64,
    pub grad: Vector6<f64>,
    pub hess: Matrix6<f64>,
}

impl Pass {
    fn zero() -> Self {
        Self {
            logp: 0.0,
            grad: Vector6::zeros(),
            hess: Matrix6::zeros(),
        }
    }

    fn add(&mut self, o: &Pass) {
        self.logp += o.logp;
        self.grad += o.grad;
        self.hess += o.hess;
    }
}

/// `[v]_x`, the cross-product matrix.
pub(super) fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// The Jacobian of `f(x) = log(L^-1 exp(x) L)` at `x` (its rotation vector wrapped, `|r| <= pi`):
/// `[[R_L^T, -R_L^T [R(r) t_L]_x J_l(r)], [0, R_L^T]]` with the left Jacobian of SO(3)
/// `J_l = I + (1 - cos a) / a^2 [r]_x + (a - sin a) / a^3 [r]_x^2`.
pub(crate) fn frame_jacobian(rot_t: &Matrix3<f64>, t_l: &Vector3<f64>, x: &Motion) -> Matrix6<f64> {
    let r = se3::wrap_rotvec(&Vector3::new(x[3], x[4], x[5]));
    let a = r.norm();
    let k = skew(&r);
    let (c1, c2) = if a < 1e-4 {
        (0.5 - a * a / 24.0, 1.0 / 6.0 - a * a / 120.0)
    } else {
        ((1.0 - a.cos()) / (a * a), (a - a.sin()) / (a * a * a))
    };
    let jl = Matrix3::identity() + k * c1 + k * k * c2;
    let rt_l = se3::rotvec_to_matrix(&r) * t_l;
    let top_right = -(rot_t * skew(&rt_l) * jl);
    let mut j = Matrix6::zeros();
    j.fixed_view_mut::<3, 3>(0, 0).copy_from(rot_t);
    j.fixed_view_mut::<3, 3>(0, 3).copy_from(&top_right);
    j.fixed_view_mut::<3, 3>(3, 3).copy_from(rot_t);
    j
}

/// One expert's log density, gradient and Hessian at `x` (common frame), its kernel moments in
/// `precision`.
pub(crate) fn expert_pass(s: &ExpertScorer, x: &Motion, precision: Precision) -> Pass {
    let (u, half) = s.query(x);
    let (lse, mean, second) = match precision {
        Precision::F64 => moments_dispatch(s, &u, half),
        Precision::F32 => moments_f32_dispatch(s, &u, half),
    };
    // In the scaled coordinates u: gradient mean - u, Hessian -I + C.
    let g_u = Vector6::from_fn(|j, _| mean[j] - u[j]);
    let mut h_u = Matrix6::zeros();
    let mut p = 0;
    for j in 0..MOTION_DIM {
        for l in j..MOTION_DIM {
            let c = second[p] - mean[j] * mean[l];
            h_u[(j, l)] = c;
            h_u[(l, j)] = c;
            p += 1;
        }
        h_u[(j, j)] -= 1.0;
    }
    if s.offset_is_identity() {
        // A = du/dx = diag(1 / h): the products below with the zeros left out (the same bits).
        let d = &s.inv_h;
        return Pass {
            logp: lse + s.norm,
            grad: Vector6::from_fn(|j, _| d[j] * g_u[j]),
            hess: Matrix6::from_fn(|j, l| (d[j] * h_u[(j, l)]) * d[l]),
        };
    }
    let a = scaled_jacobian(s, x);
    let at = a.transpose();
    Pass {
        logp: lse + s.norm,
        grad: at * g_u,
        hess: at * h_u * a,
    }
}

/// `A = du/dx = diag(1 / h) J` of an expert at `x` (`u = diag(1 / h) f(x) - centre`).
pub(super) fn scaled_jacobian(s: &ExpertScorer, x: &Motion) -> Matrix6<f64> {
    let jac = if s.offset_is_identity() {
        Matrix6::identity()
    } else {
        frame_jacobian(&s.rot_t, &s.t_l, x)
    };
    Matrix6::from_diagonal(&Vector6::from_column_slice(&s.inv_h)) * jac
}

/// The EM / mean-shift matrix `sum_e A_e^T A_e` at `x`, for the steps where `-H` is not
/// positive definite (about 5% of them; computed only then).
pub(super) fn em_matrix(scorers: &[&ExpertScorer], x: &Motion) -> Matrix6<f64> {
    let mut em = Matrix6::zeros();
    for s in scorers {
        let a = scaled_jacobian(s, x);
        em += a.transpose() * a;
    }
    em
}

/// The product's pass at `x`: the experts' passes summed.
pub(super) fn pass(scorers: &[&ExpertScorer], x: &Motion, precision: Precision) -> Pass {
    let mut p = Pass::zero();
    for s in scorers {
        p.add(&expert_pass(s, x, precision));
    }
    p
}

/// The ascent step at a pass at `x`: Newton's where `-H` is positive definite, else EM's.
pub(super) fn ascent_step(p: &Pass, scorers: &[&ExpertScorer], x: &Motion) -> Vector6<f64> {
    if let Some(ch) = (-p.hess).cholesky() {
        return ch.solve(&p.grad);
    }
    match em_matrix(scorers, x).cholesky() {
        Some(ch) => ch.solve(&p.grad),
        None => p.grad,
    }
}

/// Largest step coordinate in bandwidths.
pub(super) fn step_size(d: &[f64; MOTION_DIM], scale: &[f64; MOTION_DIM]) -> f64 {
    d.iter()
        .zip(scale)
        .map(|(v, s)| (v / s).abs())
        .fold(0.0, f64::max)
}

/// `x + d` with the rotation vector wrapped into the ball of radius pi (the same rotation).
pub(super) fn advance(x: &Motion, d: &[f64; MOTION_DIM]) -> Motion {
    let mut y: Motion = std::array::from_fn(|j| x[j] + d[j]);
    let r = se3::wrap_rotvec(&Vector3::new(y[3], y[4], y[5]));
    y[3] = r.x;
    y[4] = r.y;
    y[5] = r.z;
    y
}

pub(super) fn scaled_dist2(a: &Motion, b: &Motion, scale: &[f64; MOTION_DIM]) -> f64 {
    (0..MOTION_DIM)
        .map(|j| ((a[j] - b[j]) / scale[j]).powi(2))
        .sum()
}
