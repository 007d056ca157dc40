//! Binding of the `se3` crate: poses (N, 7) and motions (N, 6) row by row.

use crate::args::{out_rows, read_rows, read_vec, to_poses, AnyArray, Rows};
use crate::errors::value_err;
use nalgebra::Isometry3;
use pyo3::prelude::*;

pub(crate) fn map_motions<F>(
    py: Python<'_>,
    v: AnyArray,
    name: &str,
    cin: usize,
    cout: usize,
    f: F,
) -> PyResult<Py<PyAny>>
where
    F: Fn(&[f64]) -> PyResult<Vec<f64>> + Send + Sync,
{
    let r = read_rows(&v, name, Some(cin), true)?;
    let out = py.detach(|| -> PyResult<Vec<f64>> {
        let mut out = Vec::with_capacity(r.rows * cout);
        for row in r.data.chunks_exact(cin) {
            out.extend(f(row)?);
        }
        Ok(out)
    })?;
    Ok(out_rows(py, out, cout, r.one_d)?.unbind())
}

/// Motions (N, 6) [t, rotvec] -> poses (N, 7) [x, y, z, qw, qx, qy, qz].
#[pyfunction]
pub(crate) fn se3_exp(py: Python<'_>, v: AnyArray) -> PyResult<Py<PyAny>> {
    map_motions(py, v, "v", 6, 7, |m| {
        let mut a = [0.0; 6];
        a.copy_from_slice(m);
        let t = se3::try_exp(&a).map_err(|e| value_err(format!("v: {e}")))?;
        Ok(se3::iso_to_pose(&t).to_vec())
    })
}

/// Poses (N, 7) -> motions (N, 6) with |r| <= pi.
#[pyfunction]
pub(crate) fn se3_log(py: Python<'_>, p: AnyArray) -> PyResult<Py<PyAny>> {
    let r = read_rows(&p, "p", Some(7), true)?;
    let poses = to_poses(&r, "p")?;
    let out: Vec<f64> = py.detach(|| poses.iter().flat_map(se3::log).collect());
    Ok(out_rows(py, out, 6, r.one_d)?.unbind())
}

/// Pairs rows of two pose arrays, broadcasting a single row.
pub(crate) fn binary_poses<F>(
    py: Python<'_>,
    a: AnyArray,
    b: AnyArray,
    names: (&str, &str),
    f: F,
) -> PyResult<Py<PyAny>>
where
    F: Fn(&Isometry3<f64>, &Isometry3<f64>) -> Isometry3<f64> + Send + Sync,
{
    let ra = read_rows(&a, names.0, Some(7), true)?;
    let rb = read_rows(&b, names.1, Some(7), true)?;
    if ra.rows != rb.rows && ra.rows != 1 && rb.rows != 1 {
        return Err(value_err(format!(
            "{}, {}: expected the same number of rows or one row, got {} and {}",
            names.0, names.1, ra.rows, rb.rows
        )));
    }
    let pa = to_poses(&ra, names.0)?;
    let pb = to_poses(&rb, names.1)?;
    let n = ra.rows.max(rb.rows);
    let out: Vec<f64> = py.detach(|| {
        (0..n)
            .flat_map(|i| {
                let x = &pa[if pa.len() == 1 { 0 } else { i }];
                let y = &pb[if pb.len() == 1 { 0 } else { i }];
                se3::iso_to_pose(&f(x, y))
            })
            .collect()
    });
    Ok(out_rows(py, out, 7, ra.one_d && rb.one_d)?.unbind())
}

/// Composition a b of poses (N, 7).
#[pyfunction]
pub(crate) fn se3_compose(py: Python<'_>, a: AnyArray, b: AnyArray) -> PyResult<Py<PyAny>> {
    binary_poses(py, a, b, ("a", "b"), se3::compose)
}

/// Relative transform a^-1 b of poses (N, 7).
#[pyfunction]
pub(crate) fn se3_relative(py: Python<'_>, a: AnyArray, b: AnyArray) -> PyResult<Py<PyAny>> {
    binary_poses(py, a, b, ("a", "b"), se3::relative)
}

/// Re-expresses motion poses m in frame l: l^-1 m l.
#[pyfunction]
pub(crate) fn se3_express(py: Python<'_>, m: AnyArray, l: AnyArray) -> PyResult<Py<PyAny>> {
    binary_poses(py, m, l, ("m", "l"), se3::express)
}

/// Inverse of poses (N, 7).
#[pyfunction]
pub(crate) fn se3_inverse(py: Python<'_>, a: AnyArray) -> PyResult<Py<PyAny>> {
    let r = read_rows(&a, "a", Some(7), true)?;
    let poses = to_poses(&r, "a")?;
    let out: Vec<f64> = py.detach(|| {
        poses
            .iter()
            .flat_map(|p| se3::iso_to_pose(&se3::inverse(p)))
            .collect()
    });
    Ok(out_rows(py, out, 7, r.one_d)?.unbind())
}

/// Applies one pose (7,) to points (M, 3): R p + t.
#[pyfunction]
pub(crate) fn se3_transform_points(
    py: Python<'_>,
    pose: AnyArray,
    pts: AnyArray,
) -> PyResult<Py<PyAny>> {
    let pv = read_vec(&pose, "pose", Some(7))?;
    let pr = Rows {
        data: pv,
        rows: 1,
        cols: 7,
        one_d: true,
    };
    let t = to_poses(&pr, "pose")?;
    let pts = read_rows(&pts, "pts", Some(3), true)?;
    let t0 = t[0];
    let out: Vec<f64> = py.detach(|| {
        pts.data
            .chunks_exact(3)
            .flat_map(|p| se3::transform_point(&t0, &[p[0], p[1], p[2]]))
            .collect()
    });
    Ok(out_rows(py, out, 3, pts.one_d)?.unbind())
}
