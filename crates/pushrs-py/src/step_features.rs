//! Binding of the `features` crate: the experts' inputs of K prediction steps in one call.

use crate::args::{out_rows, read_rows, AnyArray};
use crate::errors::value_err;
use features::{Contact, Representation};
use numpy::PyUntypedArrayMethods;
use pyo3::prelude::*;

/// The conditioning vectors and local offsets of K steps (`pushrs.features`, one step per
/// row): finger poses `a` -> `a1` and object poses `b` (K, 7), the closest points
/// `finger_point`, `object_point` and the contact `normal` (object -> finger) between `a` and
/// `b` (K, 3), the global `representation` ("paper", "gravity" or "heading") and, for "gravity"
/// and "heading", the pusher frame's `axes` (0-2) to append; for "heading" the object's
/// `symmetries` (G, 3, 3), see [`read_symmetries`]. Returns `(global_y (K, K_g),
/// local_y (K, 12), local_offset (K, 7), global_offset (K, 7))`.
#[pyfunction]
#[pyo3(signature = (a, a1, b, finger_point, object_point, normal, representation, axes=Vec::new(),
                    symmetries=None))]
#[allow(clippy::too_many_arguments, clippy::type_complexity)]
pub(crate) fn step_features(
    py: Python<'_>,
    a: AnyArray,
    a1: AnyArray,
    b: AnyArray,
    finger_point: AnyArray,
    object_point: AnyArray,
    normal: AnyArray,
    representation: &str,
    axes: Vec<usize>,
    symmetries: Option<AnyArray>,
) -> PyResult<(Py<PyAny>, Py<PyAny>, Py<PyAny>, Py<PyAny>)> {
    if let Some(k) = axes.iter().find(|&&k| k > 2) {
        return Err(value_err(format!(
            "axes: expected pusher frame axes in 0..=2, got {k}"
        )));
    }
    let rep = match representation {
        "paper" => Representation::Paper,
        "gravity" => Representation::Gravity { axes },
        "heading" => Representation::Heading {
            axes,
            symmetries: read_symmetries(symmetries.as_ref())?,
        },
        other => {
            return Err(value_err(format!(
                "representation: expected 'paper', 'gravity' or 'heading', got {other:?}"
            )))
        }
    };
    let poses = [("a", &a), ("a1", &a1), ("b", &b)]
        .into_iter()
        .map(|(n, v)| read_rows(v, n, Some(7), false))
        .collect::<PyResult<Vec<_>>>()?;
    let points = [
        ("finger_point", &finger_point),
        ("object_point", &object_point),
        ("normal", &normal),
    ]
    .into_iter()
    .map(|(n, v)| read_rows(v, n, Some(3), false))
    .collect::<PyResult<Vec<_>>>()?;
    let k = poses[0].rows;
    let names = ["a1", "b", "finger_point", "object_point", "normal"];
    for (name, r) in names.iter().zip(poses[1..].iter().chain(points.iter())) {
        if r.rows != k {
            return Err(value_err(format!(
                "{name}: expected {k} rows like a, got {}",
                r.rows
            )));
        }
    }
    let pose = |m: usize, i: usize| -> [f64; 7] {
        let mut p = [0.0; 7];
        p.copy_from_slice(&poses[m].data[7 * i..7 * i + 7]);
        p
    };
    let point = |m: usize, i: usize| -> [f64; 3] {
        let mut p = [0.0; 3];
        p.copy_from_slice(&points[m].data[3 * i..3 * i + 3]);
        p
    };
    let kg = rep.global_dim();
    let (mut gy, mut ly, mut lo, mut go) = (
        Vec::with_capacity(k * kg),
        Vec::with_capacity(k * 12),
        Vec::with_capacity(k * 7),
        Vec::with_capacity(k * 7),
    );
    for i in 0..k {
        let contact = Contact {
            finger_point: point(0, i),
            object_point: point(1, i),
            normal: point(2, i),
        };
        let f = features::step_features(&pose(0, i), &pose(1, i), &pose(2, i), &contact, &rep)
            .map_err(|e| value_err(format!("row {i}: {e}")))?;
        gy.extend_from_slice(&f.global_y);
        ly.extend_from_slice(&f.local_y);
        lo.extend_from_slice(&f.local_offset);
        go.extend_from_slice(&f.global_offset);
    }
    Ok((
        out_rows(py, gy, kg, false)?.unbind(),
        out_rows(py, ly, 12, false)?.unbind(),
        out_rows(py, lo, 7, false)?.unbind(),
        out_rows(py, go, 7, false)?.unbind(),
    ))
}

/// The object's rotation symmetries of the "heading" representation: None (the identity only)
/// or a (G, 3, 3) array of rotation matrices (orthonormal to 1e-9, determinant +1).
pub(crate) fn read_symmetries(a: Option<&AnyArray>) -> PyResult<Vec<[[f64; 3]; 3]>> {
    let Some(a) = a else {
        return Ok(Vec::new());
    };
    let shape = a.shape().to_vec();
    if shape.len() != 3 || shape[1] != 3 || shape[2] != 3 || shape[0] == 0 {
        return Err(value_err(format!(
            "symmetries: expected shape (G, 3, 3) with G >= 1, got {shape:?}"
        )));
    }
    let data: Vec<f64> = a.as_array().iter().copied().collect();
    let mut out = Vec::with_capacity(shape[0]);
    for (g, m) in data.chunks_exact(9).enumerate() {
        let r: [[f64; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| m[3 * i + j]));
        let orthonormal = (0..3).all(|i| {
            (0..3).all(|j| {
                let d: f64 = (0..3).map(|k| r[k][i] * r[k][j]).sum();
                (d - if i == j { 1.0 } else { 0.0 }).abs() <= 1e-9
            })
        });
        let det = r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1])
            - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
            + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]);
        if !(orthonormal && (det - 1.0).abs() <= 1e-9) {
            return Err(value_err(format!(
                "symmetries[{g}]: expected a rotation matrix (orthonormal, determinant +1), got {r:?}"
            )));
        }
        out.push(r);
    }
    Ok(out)
}
