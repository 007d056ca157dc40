//! Binding of the `rollout` crate: whole rollouts of a product of experts for a spherical
//! finger and an object made of boxes (`PushPredictor.predict_trajectories`' fast path).

use crate::args::{
    check_count, out_rows, read_rows, to_poses, with_threads, AnyArray, MAX_MODES, MAX_OUTPUT_BYTES,
};
use crate::errors::{value_err, PushrsError};
use crate::options::{read_cond, read_search};
use crate::poe::PyPoe;
use crate::step_features::read_symmetries;
use features::Representation;
use nalgebra::Matrix3;
use numpy::ndarray::Array3;
use numpy::{IntoPyArray, PyUntypedArrayMethods};
use poe::PredictOptions;
use pyo3::prelude::*;
use rollout::{BoxPiece, BoxShape, ContactConstraint, RolloutConfig};

/// Values per box piece: half sizes (3), centre (3), rotation (9, row-major).
const PIECE_VALUES: usize = 15;

fn read_pieces(pieces: &AnyArray) -> PyResult<BoxShape> {
    let r = read_rows(pieces, "pieces", Some(PIECE_VALUES), false)?;
    if r.rows == 0 {
        return Err(value_err(
            "pieces: expected at least one box (1, 15), got none",
        ));
    }
    if r.data.iter().any(|v| !v.is_finite()) {
        return Err(value_err("pieces: expected finite values, got NaN or inf"));
    }
    let pieces = r
        .data
        .chunks_exact(PIECE_VALUES)
        .enumerate()
        .map(|(i, p)| {
            if p[..3].iter().any(|h| *h <= 0.0) {
                return Err(value_err(format!(
                    "pieces[{i}]: expected positive half sizes, got {:?}",
                    &p[..3]
                )));
            }
            let rot = Matrix3::from_row_slice(&p[6..15]);
            let off = (rot.transpose() * rot - Matrix3::identity()).abs().max();
            if off > 1e-9 {
                return Err(value_err(format!(
                    "pieces[{i}]: expected a rotation matrix (orthonormal), off by {off:.3e}"
                )));
            }
            Ok(BoxPiece {
                half: [p[0], p[1], p[2]],
                pos: [p[3], p[4], p[5]],
                rot,
            })
        })
        .collect::<PyResult<Vec<_>>>()?;
    Ok(BoxShape { pieces })
}

/// Poses (N, 7), checked as every pose argument is (`to_poses`), in the pose layout.
fn read_poses(a: &AnyArray, name: &str) -> PyResult<Vec<se3::Pose>> {
    let r = read_rows(a, name, Some(7), false)?;
    to_poses(&r, name)?;
    Ok(r.data
        .chunks_exact(7)
        .map(|p| std::array::from_fn(|j| p[j]))
        .collect())
}

fn finite_at_least(name: &str, v: f64, min: f64) -> PyResult<f64> {
    if v.is_finite() && v >= min {
        Ok(v)
    } else {
        Err(value_err(format!(
            "{name}: expected a finite number >= {min}, got {v}"
        )))
    }
}

/// The settings of every step of a core rollout (`PushPredictor._step` with the contact
/// constraint "rescore", see `pushrs.predictor`): how its conditionals are built (`cond`, its
/// `d_max` one per expert), the search and its `n_modes` candidate modes, the global expert's
/// `representation`, the rest shortcut and its thresholds, and the contact constraint's depth,
/// tolerance, iterations and least horizontal push-out.
#[pyclass(name = "RolloutConfig", module = "pushrs._core", frozen)]
pub(crate) struct PyRolloutConfig {
    opts: PredictOptions,
    representation: String,
    rest_shortcut: bool,
    rest_threshold: f64,
    rest_translation: f64,
    rest_rotation: f64,
    constraint: ContactConstraint,
}

impl PyRolloutConfig {
    /// The rollout crate's config for a finger of `radius` and the object's `symmetries`.
    fn config(&self, radius: f64, symmetries: Option<&AnyArray>) -> PyResult<RolloutConfig> {
        let representation = match self.representation.as_str() {
            "paper" => Representation::Paper,
            "gravity" => Representation::Gravity { axes: Vec::new() },
            _ => Representation::Heading {
                axes: Vec::new(),
                symmetries: read_symmetries(symmetries)?,
            },
        };
        Ok(RolloutConfig {
            opts: self.opts.clone(),
            representation,
            radius,
            rest_shortcut: self.rest_shortcut,
            rest_threshold: self.rest_threshold,
            rest_translation: self.rest_translation,
            rest_rotation: self.rest_rotation,
            constraint: self.constraint,
        })
    }
}

#[pymethods]
impl PyRolloutConfig {
    #[new]
    #[pyo3(signature = (*, cond, rest_threshold, contact_depth, contact_tolerance,
                        contact_max_iterations, contact_min_horizontal, search=None, n_modes=1,
                        representation="paper", rest_shortcut=true,
                        rest_translation=poe::REST_TRANSLATION,
                        rest_rotation=poe::REST_ROTATION))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        cond: Bound<'_, PyAny>,
        rest_threshold: f64,
        contact_depth: f64,
        contact_tolerance: f64,
        contact_max_iterations: usize,
        contact_min_horizontal: f64,
        search: Option<Bound<'_, PyAny>>,
        n_modes: usize,
        representation: &str,
        rest_shortcut: bool,
        rest_translation: f64,
        rest_rotation: f64,
    ) -> PyResult<Self> {
        let cond = read_cond(Some(&cond), 2)?;
        check_count("n_modes", n_modes, MAX_MODES)?;
        let opts = PredictOptions {
            n_modes,
            cond,
            search: read_search(search.as_ref())?,
            ..PredictOptions::default()
        };
        if !matches!(representation, "paper" | "gravity" | "heading") {
            return Err(value_err(format!(
                "representation: expected 'paper', 'gravity' or 'heading', got {representation:?}"
            )));
        }
        check_count("contact_max_iterations", contact_max_iterations, 1000)?;
        Ok(Self {
            opts,
            representation: representation.to_string(),
            rest_shortcut,
            rest_threshold: finite_at_least("rest_threshold", rest_threshold, f64::MIN)?,
            rest_translation: finite_at_least("rest_translation", rest_translation, 0.0)?,
            rest_rotation: finite_at_least("rest_rotation", rest_rotation, 0.0)?,
            constraint: ContactConstraint {
                depth: finite_at_least("contact_depth", contact_depth, 0.0)?,
                tolerance: finite_at_least("contact_tolerance", contact_tolerance, 0.0)?,
                max_iterations: contact_max_iterations,
                min_horizontal: finite_at_least(
                    "contact_min_horizontal",
                    contact_min_horizontal,
                    0.0,
                )?,
            },
        })
    }

    #[getter]
    fn n_modes(&self) -> usize {
        self.opts.n_modes
    }

    #[getter]
    fn representation(&self) -> &str {
        &self.representation
    }

    fn __repr__(&self) -> String {
        format!(
            "RolloutConfig(search={:?}, n_modes={}, representation={:?})",
            self.opts.search.kind().name(),
            self.opts.n_modes,
            self.representation
        )
    }
}

/// Rolls out K trials of a spherical finger of `radius` pushing the object made of the boxes
/// `pieces` (P, 15: half sizes, centre, row-major rotation, in the object frame): trial k
/// starts at `initial[k]` (K, 7), its finger follows `fingers[k]` (K, T, 7), and step t is
/// seeded by `seeds[k][t]` (K lists of at least T - 1 ints). Every step is as `config`
/// (a RolloutConfig) says. Trials run in parallel on `threads` (default: all), each trial's
/// steps in order on one thread: the result is the same whatever the thread count.
/// `symmetries`: the object's (G, 3, 3) rotation symmetries of the "heading" representation.
/// Returns the (K, T, 7) poses.
#[pyfunction]
#[pyo3(signature = (poe, pieces, radius, initial, fingers, seeds, config, *, threads=None,
                    symmetries=None))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn rollouts<'py>(
    py: Python<'py>,
    poe: &Bound<'py, PyPoe>,
    pieces: AnyArray<'py>,
    radius: f64,
    initial: AnyArray<'py>,
    fingers: AnyArray<'py>,
    seeds: Vec<Vec<u64>>,
    config: PyRef<'py, PyRolloutConfig>,
    threads: Option<usize>,
    symmetries: Option<AnyArray<'py>>,
) -> PyResult<Py<PyAny>> {
    let poe_ref = poe.get();
    if poe_ref.n_experts() != 2 {
        return Err(value_err(format!(
            "poe: expected the two experts (global, local), got {}",
            poe_ref.n_experts()
        )));
    }
    let shape = read_pieces(&pieces)?;
    let radius = finite_at_least("radius", radius, 0.0)?;
    let init = read_poses(&initial, "initial")?;
    let k = init.len();
    let fshape = fingers.shape().to_vec();
    if fshape.len() != 3 || fshape[0] != k || fshape[2] != 7 || fshape[1] == 0 {
        return Err(value_err(format!(
            "fingers: expected shape ({k}, T, 7) with T >= 1, got {:?}",
            fshape
        )));
    }
    let t_len = fshape[1];
    if k.saturating_mul(t_len).saturating_mul(7 * 8) > MAX_OUTPUT_BYTES {
        return Err(value_err(format!(
            "fingers: {k} x {t_len} poses exceed {MAX_OUTPUT_BYTES} bytes of output"
        )));
    }
    let flat: Vec<f64> = fingers.as_array().iter().copied().collect();
    let mut paths = Vec::with_capacity(k);
    for (i, trial) in flat.chunks_exact(t_len * 7).enumerate() {
        let mut path = Vec::with_capacity(t_len);
        for (t, p) in trial.chunks_exact(7).enumerate() {
            let mut q = [0.0; 7];
            q.copy_from_slice(p);
            se3::pose_to_iso(&q).map_err(|e| value_err(format!("fingers[{i}][{t}]: {e}")))?;
            path.push(q);
        }
        paths.push(path);
    }
    if seeds.len() != k {
        return Err(value_err(format!(
            "seeds: expected {k} lists (one per trial), got {}",
            seeds.len()
        )));
    }
    if let Some(i) = seeds.iter().position(|s| s.len() + 1 < t_len) {
        return Err(value_err(format!(
            "seeds[{i}]: expected at least {} step seeds, got {}",
            t_len - 1,
            seeds[i].len()
        )));
    }
    let cfg = config.config(radius, symmetries.as_ref())?;
    let product = poe_ref.build(py)?;
    let out = py
        .detach(|| {
            with_threads(threads, || {
                rollout::rollouts(&product, &shape, &cfg, &init, &paths, &seeds)
            })
        })?
        .map_err(|e| PushrsError::new_err(e.to_string()))?;
    let data: Vec<f64> = out.into_iter().flatten().flatten().collect();
    let arr = Array3::from_shape_vec((k, t_len, 7), data)
        .map_err(|e| PushrsError::new_err(format!("rollouts: {e}")))?;
    Ok(arr.into_pyarray(py).into_any().unbind())
}

/// The closest points of a sphere of `radius` at the finger poses `finger` (N, 7) and the object
/// made of the boxes `pieces` (P, 15, as [`rollouts`]) at `object` (N, 7), row by row, in the
/// closed form the core's rollouts use: `(distance (N,), finger_point (N, 3), object_point
/// (N, 3), normal (N, 3))`, `pushrs.geometry.Proximity`'s fields.
#[pyfunction]
#[allow(clippy::type_complexity)]
pub(crate) fn box_proximity(
    py: Python<'_>,
    pieces: AnyArray<'_>,
    radius: f64,
    finger: AnyArray<'_>,
    object: AnyArray<'_>,
) -> PyResult<(Py<PyAny>, Py<PyAny>, Py<PyAny>, Py<PyAny>)> {
    let shape = read_pieces(&pieces)?;
    let radius = finite_at_least("radius", radius, 0.0)?;
    let f = read_poses(&finger, "finger")?;
    let o = read_poses(&object, "object")?;
    if f.len() != o.len() {
        return Err(value_err(format!(
            "object: expected {} rows like finger, got {}",
            f.len(),
            o.len()
        )));
    }
    let rows: Vec<rollout::Proximity> = py.detach(|| {
        f.iter()
            .zip(&o)
            .map(|(a, b)| shape.proximity(radius, a, b))
            .collect()
    });
    let d: Vec<f64> = rows.iter().map(|p| p.distance).collect();
    let pick =
        |g: fn(&rollout::Proximity) -> [f64; 3]| -> Vec<f64> { rows.iter().flat_map(g).collect() };
    Ok((
        d.into_pyarray(py).into_any().unbind(),
        out_rows(py, pick(|p| p.finger_point), 3, false)?.unbind(),
        out_rows(py, pick(|p| p.object_point), 3, false)?.unbind(),
        out_rows(py, pick(|p| p.normal), 3, false)?.unbind(),
    ))
}
