//! Binding of the `features` crate: the experts' inputs of K prediction steps in one call.

use super::{out_rows, read_rows, value_err, AnyArray};
use features::{Contact, Representation};
use pyo3::prelude::*;

/// The conditioning vectors and local offsets of K steps (`pushrs.features`, one step per
/// row): finger poses `a` -> `a1` and object poses `b` (K, 7), the closest points
/// `finger_point`, `object_point` and the contact `normal` (object -> finger) between `a` and
/// `b` (K, 3), the global `representation` ("paper" or "gravity") and, for "gravity", the
/// pusher frame's `axes` (0-2) to append. Returns `(global_y (K, K_g), local_y (K, 12),
/// local_offset (K, 7))`.
#[pyfunction]
#[pyo3(signature = (a, a1, b, finger_point, object_point, normal, representation, axes=Vec::new()))]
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
) -> PyResult<(Py<PyAny>, Py<PyAny>, Py<PyAny>)> {
    let rep = match representation {
        "paper" => Representation::Paper,
        "gravity" => {
            if let Some(k) = axes.iter().find(|&&k| k > 2) {
                return Err(value_err(format!(
                    "axes: expected pusher frame axes in 0..=2, got {k}"
                )));
            }
            Representation::Gravity { axes }
        }
        other => {
            return Err(value_err(format!(
                "representation: expected 'paper' or 'gravity', got {other:?}"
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
    let (mut gy, mut ly, mut lo) = (
        Vec::with_capacity(k * kg),
        Vec::with_capacity(k * 12),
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
    }
    Ok((
        out_rows(py, gy, kg, false)?.unbind(),
        out_rows(py, ly, 12, false)?.unbind(),
        out_rows(py, lo, 7, false)?.unbind(),
    ))
}
