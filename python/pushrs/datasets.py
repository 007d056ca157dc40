"""Readers of published real-robot push data, each push a `pushrs.Trial`.

`mit_push_eval(path)` reads J. Zhou's evaluation records of the MIT push dataset (Yu, Bauza,
Fazeli, Rodriguez, IROS 2016): MATLAB `.mat` files, one per surface, shape, limit-surface model
and speed, each holding the measured start and end pose of every push, the probe's start and end
point, and the end pose his quasi-static simulator predicted (docs/real-data.md says where to get
them: they are GPL-2.0 and not part of this project).

Conventions (docs/frames.md): a planar pose (x, y, theta) becomes the 7-vector
`[x, y, h / 2, cos(theta / 2), 0, 0, sin(theta / 2)]`, the object frame at mid-height of a prism
of height h standing on the table (z = 0), as every shape's frame is centred on its height. The
probe is a sphere of `PROBE_RADIUS` whose centre moves at the same height along the recorded
straight line, so each push is a `Trial` of two poses (start and end). The object's outline comes
from the dataset's own `get_shape.m`, read at run time, in the dataset's object frame (a
triangle's origin is a corner of the rectangle it was cut from, not its centroid).

`zhou_isrr2017(path)` reads the trajectory logs of Zhou, Hou & Mason's "Pushing revisited"
(ISRR 2017): headerless CSV logs at about 30 Hz of a 50 x 35 mm block pushed by two round rods.
Each log becomes one `Trial` (or one per push action): the pusher's path and the object's poses
resampled on one clock, the object stream shifted by its vision lag (`ZHOU_LAG`), dropouts
bridged by interpolation, the repositioning between two push actions a jump of one sample.
"""

from __future__ import annotations

import io
import math
import os
import re
from typing import Any

import numpy as np

from pushrs import _files, pushers, shapes
from pushrs.data import Dataset, Trial
from pushrs.errors import DatasetFormatError

__all__ = [
    "BIGRECT_SIZE",
    "MIT_DT",
    "OBJECT_HEIGHT",
    "PROBE_RADIUS",
    "ROD_RADIUS",
    "ROD_SPACING",
    "SHAPES_FILE",
    "ZHOU_DT",
    "ZHOU_LAG",
    "bigrect_shape",
    "estimate_lag",
    "mit_file_fields",
    "mit_push",
    "mit_push_eval",
    "mit_shape",
    "model_end_poses",
    "planar_pose",
    "read_outline",
    "read_zhou_log",
    "rod_plate",
    "zhou_isrr2017",
]

#: Radius of the MIT rig's steel probe (m), as in Zhou's evaluation scripts (`tip_radius`).
PROBE_RADIUS = 0.00475
#: Height of the MIT dataset's stainless-steel objects (m): the prisms' height.
OBJECT_HEIGHT = 0.013
#: The MATLAB function that holds the dataset's outlines (PlanarManipulationToolBox).
SHAPES_FILE = "get_shape.m"
#: Points `linspace(a, b)` makes when MATLAB is not told how many.
_LINSPACE_DEFAULT = 100
#: Record fields every push of an evaluation file must hold.
_RECORD_FIELDS = ("init_pose_gt", "final_pose_gt", "final_pose_sim", "init_tip_pt",
                  "final_tip_pt")


# ---------------------------------------------------------------------------- poses


def planar_pose(xy_theta: Any, height: float = OBJECT_HEIGHT) -> np.ndarray:
    """(N, 7) poses from (N, 3) planar poses [x, y, theta] (m, rad), at mid-height `height / 2`."""
    p = np.atleast_2d(np.asarray(xy_theta, dtype=np.float64))
    out = np.zeros((len(p), 7))
    out[:, :2] = p[:, :2]
    out[:, 2] = height / 2
    out[:, 3] = np.cos(p[:, 2] / 2)
    out[:, 6] = np.sin(p[:, 2] / 2)
    return out


# ---------------------------------------------------------------------------- get_shape.m


class _Matlab:
    """Evaluates the MATLAB subset that get_shape.m's outlines use: numbers, scalars, + - * / ^,
    unary minus, matrix literals with , and ;, transposes, 1-based indexing, pi, cos, sin,
    linspace. Everything is a 2-D float array, as in MATLAB."""

    _TOKEN = re.compile(r"\s*(?:(\d+\.?\d*(?:[eE][-+]?\d+)?|\.\d+(?:[eE][-+]?\d+)?)|"
                        r"([A-Za-z_]\w*)|(.))")

    def __init__(self, env: dict[str, np.ndarray]) -> None:
        self.env = env

    def evaluate(self, text: str) -> np.ndarray:
        self.toks: list[tuple[str, str]] = []
        for num, name, op in self._TOKEN.findall(text):
            if num:
                self.toks.append(("num", num))
            elif name:
                self.toks.append(("name", name))
            elif op.strip():
                # ' after a value is a transpose; anywhere else it would start a string.
                after_value = bool(self.toks) and (self.toks[-1][0] != "op"
                                                   or self.toks[-1][1] in ")]'")
                if op == "'" and not after_value:
                    raise ValueError("strings are not supported")
                self.toks.append(("op", op))
        self.i = 0
        value = self._expr()
        if self.i != len(self.toks):
            raise ValueError(f"unexpected {self.toks[self.i][1]!r}")
        return value

    def _peek(self) -> str | None:
        return self.toks[self.i][1] if self.i < len(self.toks) else None

    def _take(self, want: str) -> None:
        if self._peek() != want:
            raise ValueError(f"expected {want!r}, got {self._peek()!r}")
        self.i += 1

    @staticmethod
    def _fits(shape) -> None:
        """Refuses a value of more than `_MAX_ELEMENTS` entries before it is made."""
        if math.prod(int(d) for d in shape) > _MAX_ELEMENTS:
            raise ValueError(f"a value of {' x '.join(str(int(d)) for d in shape)} entries, "
                             f"more than {_MAX_ELEMENTS:,}")

    def _broadcast(self, v: np.ndarray, w: np.ndarray) -> None:
        try:
            self._fits(np.broadcast_shapes(v.shape, w.shape))
        except ValueError as exc:
            if "entries" in str(exc):
                raise
            raise ValueError(f"sizes {v.shape} and {w.shape} do not agree") from None

    def _expr(self) -> np.ndarray:
        v = self._term()
        while self._peek() in ("+", "-"):
            op = self.toks[self.i][1]
            self.i += 1
            w = self._term()
            self._broadcast(v, w)
            v = v + w if op == "+" else v - w
        return v

    def _term(self) -> np.ndarray:
        v = self._unary()
        while self._peek() in ("*", "/", "^"):
            op = self.toks[self.i][1]
            self.i += 1
            w = self._unary()
            if op in "^/" or v.size == 1 or w.size == 1:
                self._broadcast(v, w)
            elif v.shape[1] == w.shape[0]:
                self._fits((v.shape[0], w.shape[1]))
            if op == "^":
                v = v ** w
            elif op == "/":
                v = v / w
            elif v.size == 1 or w.size == 1:
                v = v * w
            else:
                v = v @ w
        return np.atleast_2d(v)

    def _unary(self) -> np.ndarray:
        if self._peek() == "-":
            self.i += 1
            return -self._unary()
        if self._peek() == "+":
            self.i += 1
            return self._unary()
        return self._postfix()

    def _postfix(self) -> np.ndarray:
        kind, tok = self.toks[self.i] if self.i < len(self.toks) else ("end", "")
        self.i += 1
        if kind == "num":
            v = np.array([[float(tok)]])
        elif kind == "name":
            args = self._args() if self._peek() == "(" else None
            v = self._call(tok, args)
        elif tok == "(":
            v = self._expr()
            self._take(")")
        elif tok == "[":
            v = self._matrix()
        else:
            raise ValueError(f"unexpected {tok!r}" if tok else "unexpected end")
        while self._peek() == "'":
            self.i += 1
            v = v.T
        return v

    def _args(self) -> list[np.ndarray | None]:
        """The arguments of a call or an index; a lone ``:`` (a whole row or column) is None."""
        self._take("(")
        args = [self._arg()]
        while self._peek() == ",":
            self.i += 1
            args.append(self._arg())
        self._take(")")
        return args

    def _arg(self) -> np.ndarray | None:
        if self._peek() == ":" and self.i + 1 < len(self.toks) and \
                self.toks[self.i + 1][1] in (",", ")"):
            self.i += 1
            return None
        return self._expr()

    def _call(self, name: str, args: list[np.ndarray | None] | None) -> np.ndarray:
        if name in self.env:
            v = self.env[name]
            if args is None:
                return v
            if len(args) == 2 and (args[0] is None) != (args[1] is None):
                axis = 0 if args[1] is None else 1  # name(i, :) a row, name(:, j) a column
                k = self._index(name, args[axis], v.shape[axis])
                return v[k - 1:k, :] if axis == 0 else v[:, k - 1:k]
            if len(args) != 1 or args[0] is None:
                raise ValueError(f"indexing {name} supports one scalar index, or a row or a "
                                 "column, only")
            flat = v.ravel(order="F")
            return np.array([[flat[self._index(name, args[0], flat.size) - 1]]])
        if name == "pi" and args is None:
            return np.array([[math.pi]])
        if args is not None and any(a is None for a in args):
            raise ValueError(f"':' is not an argument of {name!r}")
        if name in ("cos", "sin", "sqrt") and args is not None and len(args) == 1:
            return getattr(np, name)(args[0])
        if name == "linspace" and args is not None and len(args) in (2, 3):
            n = _LINSPACE_DEFAULT if len(args) == 2 else args[2].item()
            if not (math.isfinite(n) and n == int(n)):
                raise ValueError(f"linspace of {n!r} points")
            n = int(n)
            self._fits((1, max(n, 0)))
            return np.linspace(args[0].item(), args[1].item(), n)[None, :]
        raise ValueError(f"unknown name {name!r}")

    @staticmethod
    def _index(name: str, arg: np.ndarray, n: int) -> int:
        """A 1-based scalar index into ``name`` of ``n`` entries along the indexed axis."""
        if arg.size != 1 or not 1 <= arg.item() <= n or arg.item() != int(arg.item()):
            raise ValueError(f"index {arg.ravel()[:3].tolist()} out of range for {name}")
        return int(arg.item())

    def _matrix(self) -> np.ndarray:
        rows: list[np.ndarray] = []
        row: list[np.ndarray] = []
        while self._peek() != "]":
            if self._peek() is None:
                raise ValueError("unclosed [")
            row.append(self._expr())
            if self._peek() == ",":
                self.i += 1
            elif self._peek() == ";":
                self.i += 1
                rows.append(np.hstack(row))
                row = []
        self._take("]")
        if row:
            rows.append(np.hstack(row))
        self._fits((sum(r.size for r in rows),))
        rows = [r for r in rows if r.size]
        return np.vstack(rows) if rows else np.zeros((0, 0))


#: Iterations a `for` loop of get_shape.m may run (its outlines loop over a few vertices).
_MAX_LOOP = 10_000
#: Statements one shape's definition may run, loops unrolled, and entries of any value in it:
#: nested loops or a value doubled in a loop are refused before they take minutes or gigabytes.
_MAX_STATEMENTS = 100_000
_MAX_ELEMENTS = 1_000_000


def _statements(body: str) -> list[str]:
    """The statements of a block: split at ``;`` and newlines outside brackets."""
    out, buf, depth = [], [], 0
    for ch in body + "\n":
        if ch in "([":
            depth += 1
        elif ch in ")]":
            depth -= 1
        if depth == 0 and ch in ";\n":
            text = "".join(buf).strip()
            buf = []
            if text:
                out.append(text)
            continue
        buf.append(ch)
    return out


def _run(statements: list[str], env: dict[str, np.ndarray], budget: list[int] | None = None
         ) -> int:
    """Run ``name = expression`` statements and ``for name = a:b ... end`` loops (nested) into
    ``env``, up to the first ``else``, ``elseif`` or ``end`` outside a loop; returns how many
    statements it consumed. ``budget`` ([statements left]) is shared by the nested calls."""
    budget = [_MAX_STATEMENTS] if budget is None else budget
    i = 0
    while i < len(statements):
        budget[0] -= 1
        if budget[0] < 0:
            raise ValueError(f"runs more than {_MAX_STATEMENTS:,} statements")
        text = statements[i]
        word = re.match(r"[A-Za-z_]\w*", text)
        head = word.group(0) if word else ""
        if head in ("else", "elseif", "end"):
            return i
        if head in ("while", "if", "switch"):
            raise ValueError(f"{head} blocks are not supported")
        if head == "for":
            m = re.fullmatch(r"for\s+([A-Za-z_]\w*)\s*=\s*([^:]+):([^:]+)", text)
            if not m:
                raise ValueError(f"cannot read the loop {text[:60]!r}; only for i = a:b")
            lo, hi = (_Matlab(env).evaluate(g) for g in m.group(2, 3))
            if lo.size != 1 or hi.size != 1 or not np.isfinite([lo.item(), hi.item()]).all():
                raise ValueError(f"the loop {text[:60]!r} has no scalar bounds")
            span = hi.item() - lo.item()  # MATLAB's a:b: a, a + 1, ... up to b
            count = math.floor(span + 1e-10) + 1 if span >= 0 else 0
            if count > _MAX_LOOP:
                raise ValueError(f"the loop {text[:60]!r} runs more than {_MAX_LOOP} times")
            values = lo.item() + np.arange(count)
            body = statements[i + 1:]
            used = 0
            for v in values:
                env[m.group(1)] = np.array([[float(v)]])
                used = _run(body, env, budget)
            if not len(values):  # find the body's end on a copy; the loop variable is []
                used = _run(body, {**env, m.group(1): np.zeros((0, 0))}, budget)
            if used >= len(body) or not re.match(r"end\b", body[used]):
                raise ValueError(f"the loop {text[:60]!r} has no end")
            i += used + 2
            continue
        name, eq, expr = text.partition("=")
        if not eq or not re.fullmatch(r"[A-Za-z_]\w*", name.strip()):
            raise ValueError(f"cannot read the statement {text[:60]!r}")
        env[name.strip()] = _Matlab(env).evaluate(expr.strip())
        i += 1
    return i


def read_outline(path: str | os.PathLike[str], shape_id: str) -> np.ndarray:
    """The outline of `shape_id` from a `get_shape.m` file: (M, 2) vertices in metres, in the
    dataset's object frame, the closing vertex (equal to the first) dropped.

    Raises:
        FileNotFoundError: if `path` does not exist.
        DatasetFormatError: naming the file, if it does not define `shape_id`, or defines it with
            MATLAB this reader does not evaluate (while loops, strings), or not as M x 2 vertices.
    """
    path = os.fspath(path)
    raw = _files.read_regular(path, "MIT shapes file", _files.MAX_JSON_BYTES,
                              error=DatasetFormatError)
    text = re.sub(r"%[^\n]*", "", raw.decode("utf-8", errors="replace"))
    heads = list(re.finditer(r"\b(?:else)?if\s+strcmp\s*\(\s*shape_id\s*,\s*'([^']*)'\s*\)",
                             text))
    known = [h.group(1) for h in heads]
    if shape_id not in known:
        raise DatasetFormatError(f"{path!r}: no shape {shape_id!r} (it defines "
                                 f"{', '.join(known) or 'none'})")
    k = known.index(shape_id)
    end = heads[k + 1].start() if k + 1 < len(heads) else len(text)
    body = text[heads[k].end():end]
    env: dict[str, np.ndarray] = {}
    try:
        _run(_statements(body), env)
        outline = env["shape"]
    except (ValueError, KeyError, IndexError, ArithmeticError, RecursionError,
            MemoryError) as exc:
        raise DatasetFormatError(f"{path!r}: cannot read shape {shape_id!r} "
                                 f"({type(exc).__name__}: {exc})") from None
    if outline.ndim != 2 or outline.shape[1] != 2 or outline.shape[0] < 3 or not np.all(
            np.isfinite(outline)):
        raise DatasetFormatError(f"{path!r}: shape {shape_id!r} is not M x 2 vertices "
                                 f"(got {outline.shape})")
    if np.allclose(outline[0], outline[-1]):
        outline = outline[:-1]
    return np.array(outline, dtype=np.float64)


def mit_shape(shape_id: str, shapes_file: str | os.PathLike[str],
              height: float = OBJECT_HEIGHT) -> shapes.Shape:
    """The MIT dataset's object `shape_id` as a prism of `height` from `shapes_file`
    (`get_shape.m`), in the dataset's object frame.

    Raises:
        FileNotFoundError: if `shapes_file` does not exist.
        DatasetFormatError: naming the file, for a shape it does not define or this library
            cannot build (an outline that crosses itself).
    """
    outline = read_outline(shapes_file, shape_id)
    try:
        return shapes.prism(outline, height, name=shape_id)
    except ValueError as exc:
        raise DatasetFormatError(f"{os.fspath(shapes_file)!r}: shape {shape_id!r}: {exc}") from None


def _find_shapes_file(mat_path: str) -> str:
    here = os.path.dirname(os.path.abspath(mat_path))
    for folder in (here, os.path.dirname(here)):
        candidate = os.path.join(folder, SHAPES_FILE)
        if os.path.isfile(candidate):
            return candidate
    raise FileNotFoundError(f"{mat_path!r}: no {SHAPES_FILE} in its folder or the folder above; "
                            "pass shapes_file=")


# ---------------------------------------------------------------------------- .mat records


def _field(path: str, m: dict, name: str) -> Any:
    if name not in m:
        raise DatasetFormatError(f"{path!r}: not an evaluation record of the MIT push dataset "
                                 f"(no {name!r}; it holds {sorted(k for k in m if k[0] != '_')})")
    return m[name]


def _vector(path: str, i: int, record: Any, name: str, n: int) -> np.ndarray:
    try:
        v = np.asarray(getattr(record, name), dtype=np.float64).ravel()
    except AttributeError:
        raise DatasetFormatError(f"{path!r}: record {i} has no field {name!r}") from None
    except (TypeError, ValueError):
        raise DatasetFormatError(f"{path!r}: record {i}: {name} is not numeric") from None
    if v.shape != (n,):
        raise DatasetFormatError(f"{path!r}: record {i}: {name} has {v.size} values, "
                                 f"expected {n}")
    if not np.all(np.isfinite(v)):
        raise DatasetFormatError(f"{path!r}: record {i}: {name} holds NaN or infinite values")
    return v


def _text(path: str, m: dict, name: str) -> str:
    v = _field(path, m, name)
    if isinstance(v, np.ndarray) and v.size == 1:
        v = v.item()
    if not isinstance(v, str):
        raise DatasetFormatError(f"{path!r}: {name} is not text ({type(v).__name__})")
    return v


def _number(path: str, m: dict, name: str) -> float:
    v = _field(path, m, name)
    try:
        x = float(np.asarray(v, dtype=np.float64).ravel()[0])
    except (TypeError, ValueError, IndexError):
        raise DatasetFormatError(f"{path!r}: {name} is not a number ({v!r})") from None
    if not math.isfinite(x):
        raise DatasetFormatError(f"{path!r}: {name} is not finite ({x})")
    return x


def _read_file(path: str, shapes_file: str | None, height: float,
               shape_cache: dict[str, shapes.Shape]) -> Dataset:
    from scipy import io as sio

    if not os.path.exists(path):
        raise FileNotFoundError(f"{path!r}: no such file")
    try:
        # a regular file of at most MAX_MAT_BYTES only (a FIFO or /dev/zero is refused unread),
        # whose compressed variables do not inflate beyond MAX_MAT_EXPANSION x its size
        raw = _files.read_regular(path, "MIT .mat record", _files.MAX_MAT_BYTES,
                                  error=DatasetFormatError)
        _files.check_mat_expansion(raw, path, error=DatasetFormatError)
        m = sio.loadmat(io.BytesIO(raw), squeeze_me=True, struct_as_record=False)
    except DatasetFormatError:
        raise
    except Exception as exc:  # noqa: BLE001  (scipy raises many kinds on a foreign file)
        raise DatasetFormatError(f"{path!r}: not a MATLAB .mat file "
                                 f"({exc.__class__.__name__}: {exc})") from None
    surface = _text(path, m, "surface_type")
    shape_id = _text(path, m, "shape_id")
    ls_type = _text(path, m, "ls_type")
    vel = _number(path, m, "vel")
    mu = _number(path, m, "mu")
    if not vel > 0:
        raise DatasetFormatError(f"{path!r}: vel must be a positive speed in mm/s, got {vel}")
    records = np.atleast_1d(_field(path, m, "record_all"))
    if records.size == 0:
        raise DatasetFormatError(f"{path!r}: record_all holds no pushes")
    sfile = shapes_file if shapes_file is not None else _find_shapes_file(path)
    key = f"{os.path.abspath(sfile)}:{shape_id}"
    if key not in shape_cache:
        shape_cache[key] = mit_shape(shape_id, sfile, height)
    shape = shape_cache[key]
    probe = pushers.sphere(PROBE_RADIUS)
    name = os.path.basename(path)
    trials = []
    for i, r in enumerate(records):
        start = _vector(path, i, r, "init_pose_gt", 3)
        end = _vector(path, i, r, "final_pose_gt", 3)
        sim = _vector(path, i, r, "final_pose_sim", 3)
        tips = np.stack([_vector(path, i, r, "init_tip_pt", 2),
                         _vector(path, i, r, "final_tip_pt", 2)])
        travel = float(np.linalg.norm(tips[1] - tips[0]))
        if not travel > 0:
            raise DatasetFormatError(f"{path!r}: record {i}: the probe does not move")
        finger = np.zeros((2, 7))
        finger[:, :2] = tips
        finger[:, 2] = height / 2
        finger[:, 3] = 1.0
        meta = {"source": name, "record": i, "model": ls_type,
                "model_end_pose": planar_pose(sim, height)[0].tolist()}
        trials.append(Trial(shape, finger, planar_pose(np.stack([start, end]), height),
                            dt=travel / (vel * 1e-3), meta=meta, pusher=probe))
    config = {"source": "mit-push-eval", "file": name, "surface": surface, "shape": shape_id,
              "model": ls_type, "velocity": vel, "mu": mu, "height": height}
    return Dataset(trials, shape=shape, config=config)


def mit_push_eval(path: str | os.PathLike[str], *, shapes_file: str | os.PathLike[str] | None
                  = None, velocity: float | None = None, model: str | None = None,
                  height: float = OBJECT_HEIGHT) -> Dataset | dict[str, Dataset]:
    """Read Zhou's evaluation records of the MIT push dataset.

    Each push becomes a `Trial` of two samples (start, end): the probe's centre (a sphere of
    `PROBE_RADIUS`) and the object's measured pose; its meta holds the source file, the record's
    index, and the analytic model's end pose (`"model_end_pose"`, 7 numbers; `model_end_poses`).
    The dataset's `config` holds the file's surface, shape, limit-surface model ("poly4" or
    "quadratic"), probe speed (mm/s) and the pusher friction the model used (`mu`).

    Args:
        path: one `.mat` file, or a folder of them.
        shapes_file: the dataset's `get_shape.m` (default: found in the file's folder or the
            folder above, where the toolbox keeps it).
        velocity: for a folder, read only the files of this probe speed (mm/s), e.g. 10.
        model: for a folder, read only the files of this model, "poly4" or "quadratic".
        height: the objects' height (m).

    Returns:
        For a file, its `Dataset`; for a folder, a dict from each file's stem to its `Dataset`,
        sorted by name.

    Raises:
        FileNotFoundError: if `path` (or the shapes file) does not exist.
        DatasetFormatError: one line naming the file and the problem, for a file that is not a
            .mat, lacks the records' fields, holds NaN poses, names a shape `get_shape.m` does
            not define (or defines in MATLAB this reader does not evaluate), or a folder with no file to read.
    """
    path = os.fspath(path)
    height = float(height)
    if not (math.isfinite(height) and height > 0):
        raise ValueError(f"height: must be a positive number of metres, got {height}")
    if model is not None and model not in ("poly4", "quadratic"):
        raise ValueError(f"model: expected 'poly4', 'quadratic' or None, got {model!r}")
    sfile = None if shapes_file is None else os.fspath(shapes_file)
    cache: dict[str, shapes.Shape] = {}
    if not os.path.isdir(path):
        return _read_file(path, sfile, height, cache)
    out: dict[str, Dataset] = {}
    for name in sorted(os.listdir(path)):
        if not name.endswith(".mat"):
            continue
        data = _read_file(os.path.join(path, name), sfile, height, cache)
        if velocity is not None and data.config["velocity"] != velocity:
            continue
        if model is not None and data.config["model"] != model:
            continue
        out[name[:-4]] = data
    if not out:
        raise DatasetFormatError(f"{path!r}: no .mat evaluation record to read"
                                 + ("" if velocity is None and model is None else
                                    f" (velocity {velocity}, model {model})"))
    return out


# ---------------------------------------------------------------------------- raw MIT pushes

#: Seconds between the samples of a raw MIT push as `mit_push` resamples it (the streams are at
#: about 250 Hz; at 10 mm/s the probe moves 0.5 mm a sample).
MIT_DT = 0.05
#: Suffixes of the raw MIT push files `mit_push` reads, in the order it prefers one stem's.
_MIT_EXTS = (".h5", ".json")


def mit_file_fields(path: str | os.PathLike[str]) -> dict[str, str]:
    """The ``key=value`` fields of a raw MIT push file's name, e.g.
    ``motion_surface=abs_shape=rect1_a=0_v=10_i=0.000_s=0.000_t=0.000.json`` gives
    {"surface": "abs", "shape": "rect1", "a": "0", "v": "10", "i": "0.000", "s": "0.000",
    "t": "0.000"} (the speed v in mm/s, the acceleration a, the contact point i, the side s
    and the push angle t, as the dataset's collection script names them)."""
    stem = os.path.splitext(os.path.basename(os.fspath(path)))[0]
    return dict(p.split("=", 1) for p in stem.split("_") if "=" in p)


def _mit_push_file(path: str, shapes_file: str | None, dt: float, height: float,
                   ) -> list[Trial]:
    from pushrs import logs

    fields = mit_file_fields(path)
    if "shape" not in fields:
        raise DatasetFormatError(f"{path!r}: its name has no shape=... field (the dataset's "
                                 "files are named motion_surface=S_shape=ID_..., e.g. "
                                 "motion_surface=abs_shape=rect1_a=0_v=10_i=0.000_s=0.000_"
                                 "t=0.000.json)")
    shape = mit_shape(fields["shape"], shapes_file or _find_shapes_file(path), height)
    try:
        pushes = (logs.read_hdf5(path) if path.lower().endswith(".h5")
                  else logs.read_json(path))
    except ValueError as exc:
        raise DatasetFormatError(str(exc).removeprefix("path: ")) from None
    except OverflowError:
        raise DatasetFormatError(f"{path!r}: a number out of the range of a float") from None
    trials: list[Trial] = []
    for push in pushes:
        for key, prefix in (("tip_pose", "pusher"), ("object_pose", "object")):
            values = np.c_[push[f"{prefix}_t"], push[f"{prefix}_values"]]
            bad = ~np.all(np.isfinite(values), axis=1)
            if bad.any():
                raise DatasetFormatError(f"{path!r}: {key} row {int(np.argmax(bad))} holds "
                                         "NaN or infinity")
            if np.any(np.diff(push[f"{prefix}_t"]) < 0):
                raise DatasetFormatError(f"{path!r}: {key}'s timestamps go backwards")
        try:
            data = logs.from_streams(shape, push["object_t"], push["object_values"],
                                     push["pusher_t"], push["pusher_values"], dt=dt,
                                     offset=0.0, height=height / 2, pusher_height=height / 2,
                                     finger_radius=PROBE_RADIUS, source=path)
        except ValueError as exc:
            raise DatasetFormatError(f"{path!r}: {exc}") from None
        try:
            velocity = float(fields["v"]) if "v" in fields else None
            if velocity is not None and not (math.isfinite(velocity) and velocity > 0):
                raise ValueError
        except ValueError:
            raise DatasetFormatError(f"{path!r}: its name's v={fields['v']!r} is not a "
                                     "positive number") from None
        for t in data:
            t.meta.update({"surface": fields.get("surface"), "shape": fields["shape"],
                           "velocity": velocity, "fields": fields})
            trials.append(t)
    return trials


def mit_push(path: str | os.PathLike[str], *, shapes_file: str | os.PathLike[str] | None
             = None, dt: float = MIT_DT, height: float = OBJECT_HEIGHT,
             surface: str | None = None, shape: str | None = None) -> Dataset:
    """Read raw pushes of the MIT push dataset: its published `.json` and `.h5` files.

    Each file is one push: the probe's path (``tip_pose``), the object's Vicon poses
    (``object_pose``) and the force-torque sensor's wrench (``ft_wrench``, not read into the
    trials), each rows of a timestamp and three numbers at about 250 Hz, in metres and radians
    (`pushrs.logs.MIT_STREAMS`; the layout of the dataset's own converter, peterkty/pnpush,
    ``parse_bagfile_to_rawjson.py``). Both streams share the recording's clock. Each push
    becomes a `Trial` resampled every `dt` over the time both streams cover (by
    `pushrs.logs.from_streams`), the probe a sphere of `PROBE_RADIUS` at the object's
    mid-height, the object `mit_shape` of the file name's ``shape=`` field (docs/real-data.md).
    Each trial's meta holds the name's fields (`mit_file_fields`), its surface, shape and speed.

    Args:
        path: one file, or a folder searched for them (a stem held as both `.h5` and `.json`
            is read once, from the `.h5`).
        shapes_file: the dataset's `get_shape.m` (default: in the file's folder or the one
            above).
        dt: the trials' sampling interval (s).
        height: the objects' height (m).
        surface, shape: for a folder, read only the files of this surface ("abs", "plywood",
            ...) or shape ("rect1", ...).

    Returns:
        A `Dataset` of the pushes in file order: of one shape, or of several (`Dataset.shapes`).

    Raises:
        FileNotFoundError: if `path` (or the shapes file) does not exist.
        DatasetFormatError: one line naming the file and the problem, for a file that is not
            JSON or HDF5, lacks a stream or holds one of the wrong layout, holds NaN poses or
            timestamps that go backwards, has a name without a shape or a shape `get_shape.m`
            does not define, or a folder with no such file.
        ValueError: naming the argument, for a bad `dt` or `height`.
    """
    path = os.fspath(path)
    for name, v in (("dt", dt), ("height", height)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"{name}: must be a positive number, got {v!r}")
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path!r}: no such file or folder")
    sf = None if shapes_file is None else os.fspath(shapes_file)
    if not os.path.isdir(path):
        files = [path]
    else:
        stems: dict[str, str] = {}
        for root, _, names in sorted(os.walk(path)):
            for n in sorted(names):
                stem, ext = os.path.splitext(n)
                key = os.path.join(root, stem)
                if ext.lower() in _MIT_EXTS and (key not in stems or _MIT_EXTS.index(
                        ext.lower()) < _MIT_EXTS.index(os.path.splitext(stems[key])[1])):
                    stems[key] = os.path.join(root, n)
        files = [f for f in stems.values()
                 if (surface is None or mit_file_fields(f).get("surface") == surface)
                 and (shape is None or mit_file_fields(f).get("shape") == shape)]
        if not files:
            raise DatasetFormatError(f"{path!r}: no raw MIT push (.json or .h5) under it"
                                     + (f" of surface {surface!r}" if surface else "")
                                     + (f" of shape {shape!r}" if shape else ""))
    trials = [t for f in files for t in _mit_push_file(f, sf, float(dt), float(height))]
    return Dataset(trials, config={"source": "mit-push", "dt": float(dt),
                                   "height": float(height)})


def model_end_poses(dataset: Any) -> np.ndarray:
    """(N, 7) the analytic model's end pose of each trial of a `mit_push_eval` dataset.

    Raises:
        ValueError: if a trial does not hold one (`meta["model_end_pose"]`).
    """
    out = []
    for i, t in enumerate(dataset):
        pose = t.meta.get("model_end_pose")
        if pose is None or len(pose) != 7:
            raise ValueError(f"dataset: trial {i} holds no model_end_pose")
        out.append(pose)
    return np.asarray(out, dtype=np.float64)


# ---------------------------------------------------------------------------- Zhou ISRR 2017

#: Tip radius of the two round rods of Zhou's two-finger pusher (m).
ROD_RADIUS = 0.0025
#: Distance between the two rods' centres (m): the logs do not record it; the toolbox's planning
#: graph for `bigrect` (`demo_plangraph_bigrect.m`, the graph the logged runs executed) sets the
#: gripper to 24 - 6 = 18 mm (its `demo_bigrect_3pts.m` draws 24 mm).
ROD_SPACING = 0.018
#: `bigrect`'s sides (m), from the toolbox's `demo_bigrect_3pts.m` (it is not in `get_shape.m`).
BIGRECT_SIZE = (0.050, 0.035)
#: The object stream's delay behind the robot's (s): the median over the 31 logs of the shift
#: that best matches the object's velocity to the pusher's (per log 0.10-0.20 s, quartiles
#: 0.15 and 0.20; `estimate_lag`).
ZHOU_LAG = 0.175
#: The common clock's interval (s): the logs' median row interval, 30 Hz.
ZHOU_DT = 1.0 / 30.0
#: Columns of a log row: time (s), object x, y (mm), theta (rad), pusher x, y (mm), theta (rad),
#: push action id.
_ZHOU_COLUMNS = 8


def bigrect_shape(height: float = OBJECT_HEIGHT) -> shapes.Shape:
    """Zhou's `bigrect`, a 50 x 35 mm box of `height` (not in the logs; the planar motion does
    not depend on it), its frame at its centre with x along the long side."""
    a, b = BIGRECT_SIZE[0] / 2, BIGRECT_SIZE[1] / 2
    return shapes.prism([[a, b], [-a, b], [-a, -b], [a, -b]], height, name="bigrect")


def rod_plate(spacing: float = ROD_SPACING, radius: float = ROD_RADIUS) -> pushers.Pusher:
    """The plate pusher that spans the two rods: `spacing + 2 radius` wide, `2 radius` thick."""
    return pushers.plate(spacing + 2 * radius, 2 * radius)


def read_zhou_log(path: str | os.PathLike[str]) -> np.ndarray:
    """The rows of one log as an (R, 8) array in the file's units, its first row discarded (as the
    toolbox's reader does), dropouts kept.

    Raises:
        FileNotFoundError: if `path` does not exist.
        DatasetFormatError: one line naming the file, for an empty file, a row that is not 8
            numbers, a NaN or infinite value, or fewer than two rows after the first.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path!r}: no such file")
    rows = []
    with open(path, encoding="utf-8", errors="replace") as f:
        for k, line in enumerate(f, 1):
            if not line.strip():
                continue
            parts = line.split(",")
            if len(parts) != _ZHOU_COLUMNS:
                raise DatasetFormatError(f"{path!r}: line {k} has {len(parts)} columns, expected "
                                         f"{_ZHOU_COLUMNS} (time, object x y theta, pusher x y "
                                         "theta, action id)")
            try:
                values = [float(p) for p in parts]
            except ValueError:
                raise DatasetFormatError(f"{path!r}: line {k} is not numeric: "
                                         f"{line.strip()[:60]!r}") from None
            if not all(math.isfinite(v) for v in values):
                raise DatasetFormatError(f"{path!r}: line {k} holds NaN or infinite values")
            rows.append(values)
    if not rows:
        raise DatasetFormatError(f"{path!r}: empty log")
    data = np.asarray(rows[1:], dtype=np.float64).reshape(-1, _ZHOU_COLUMNS)
    if len(data) < 2:
        raise DatasetFormatError(f"{path!r}: fewer than two rows after the first")
    if np.any(np.diff(data[:, 0]) < 0):
        raise DatasetFormatError(f"{path!r}: the time column goes backwards")
    return data


def _object_rows(path: str, data: np.ndarray) -> np.ndarray:
    """The rows whose object pose is not a vision dropout (0, 0, 0)."""
    seen = ~np.all(data[:, 1:4] == 0.0, axis=1)
    if seen.sum() < 2:
        raise DatasetFormatError(f"{path!r}: fewer than two object poses that are not dropouts")
    return seen


def estimate_lag(path: str | os.PathLike[str], max_lag: float = 0.4,
                 resolution: float = 0.005) -> float:
    """The object stream's delay behind the robot's in one log (s): the shift in [0, max_lag]
    velocities (they are equal while the contact sticks), over the instants within 0.1 s of a
    row of both streams (not across the repositioning between push actions or a dropout)."""
    path = os.fspath(path)
    data = read_zhou_log(path)
    seen = _object_rows(path, data)
    t = data[:, 0]
    grid = np.arange(t[0], t[-1], resolution)

    def near(times):  # grid instants within 0.1 s of a row
        j = np.clip(np.searchsorted(times, grid), 1, len(times) - 1)
        return np.minimum(np.abs(times[j] - grid), np.abs(grid - times[j - 1])) < 0.1

    vo = [np.gradient(np.interp(grid, t[seen], data[seen, c])) for c in (1, 2)]
    vp = [np.gradient(np.interp(grid, t, data[:, c])) for c in (4, 5)]
    ok_o, ok_p = near(t[seen]), near(t)
    shifts = np.arange(int(max_lag / resolution) + 1)
    cost = []
    for k in shifts:
        m = ok_p[: len(grid) - k] & ok_o[k:]
        cost.append(np.mean([(p[: len(p) - k][m] - o[k:][m]) ** 2 for p, o in zip(vp, vo)])
                    if m.any() else np.inf)
    return float(shifts[int(np.argmin(cost))] * resolution)


def _finger_poses(xy: np.ndarray, theta: np.ndarray, height: float) -> np.ndarray:
    """(T, 7) plate-pusher frames at the rods' midpoint: x along the logged pusher heading (the
    push direction), y along the line of the rods, z down."""
    out = np.zeros((len(xy), 7))
    out[:, :2] = xy
    out[:, 2] = height / 2
    # yaw(theta) composed with a half turn about x: [0, cos(theta/2), sin(theta/2), 0].
    out[:, 4] = np.cos(theta / 2)
    out[:, 5] = np.sin(theta / 2)
    return out


def _zhou_trials(path: str, shape: shapes.Shape, pusher: pushers.Pusher, *, lag: float,
                 dt: float, height: float, unit: str, meta: dict) -> list[Trial]:
    data = read_zhou_log(path)
    seen = _object_rows(path, data)
    t_obj = data[seen, 0] - lag
    obj = data[seen, 1:4].copy()
    obj[:, 2] = np.unwrap(obj[:, 2])
    t = data[:, 0]
    actions = data[:, 7]
    cut = np.flatnonzero(np.diff(actions) != 0) + 1
    segments = np.split(np.arange(len(t)), cut)
    pieces = []
    for seg in segments:
        lo, hi = max(t[seg[0]], t_obj[0]), min(t[seg[-1]], t_obj[-1])
        if hi - lo < dt:
            continue
        clock = lo + dt * np.arange(math.floor((hi - lo) / dt + 1e-9) + 1)
        pth = np.unwrap(data[seg, 6])
        px = np.stack([np.interp(clock, t[seg], data[seg, 4]),
                       np.interp(clock, t[seg], data[seg, 5])], axis=1) * 1e-3
        pt = np.interp(clock, t[seg], pth)
        ob = np.stack([np.interp(clock, t_obj, obj[:, c]) for c in range(3)], axis=1)
        ob[:, :2] *= 1e-3
        # How far each sample is from a seen object pose (s): the longest dropout bridged.
        j = np.clip(np.searchsorted(t_obj, clock), 1, len(t_obj) - 1)
        gap = np.minimum(np.abs(t_obj[j] - clock), np.abs(clock - t_obj[j - 1]))
        pieces.append({"action": int(actions[seg[0]]), "finger": _finger_poses(px, pt, height),
                       "object": planar_pose(ob, height), "time": clock,
                       "bridged": float(gap.max())})
    if not pieces:
        raise DatasetFormatError(f"{path!r}: no push action overlaps the object stream "
                                 f"(lag {lag} s)")
    base = {**meta, "source": os.path.basename(path), "lag": lag,
            "rows": len(data), "dropouts": int((~seen).sum())}
    if unit == "action":
        return [Trial(shape, p["finger"], p["object"], dt, pusher=pusher,
                      meta={**base, "action": p["action"], "actions": [p["action"]],
                            "action_starts": [0], "t0": float(p["time"][0]),
                            "bridged_s": p["bridged"]})
                for p in pieces if len(p["time"]) >= 2]
    starts = np.cumsum([0] + [len(p["time"]) for p in pieces[:-1]]).tolist()
    return [Trial(shape, np.concatenate([p["finger"] for p in pieces]),
                  np.concatenate([p["object"] for p in pieces]), dt, pusher=pusher,
                  meta={**base, "actions": [p["action"] for p in pieces],
                        "action_starts": [int(s) for s in starts],
                        "t0": float(pieces[0]["time"][0]),
                        "bridged_s": max(p["bridged"] for p in pieces)})]


_ZHOU_FOLDER = re.compile(r"^(?P<object>[a-z]+)_(?P<support>[A-Za-z0-9]+)_"
                          r"(?P<start>(?:neg)?\d+_(?:neg)?\d+_(?:neg)?\d+)$")


def zhou_isrr2017(path: str | os.PathLike[str], *, lag: float = ZHOU_LAG, dt: float = ZHOU_DT,
                  spacing: float = ROD_SPACING, radius: float = ROD_RADIUS,
                  height: float = OBJECT_HEIGHT, unit: str = "log", pusher: str = "plate",
                  ) -> Dataset | dict[str, Dataset]:
    """Read the trajectory logs of Zhou, Hou & Mason (ISRR 2017).

    A log is a headerless CSV of rows `time (s), object x, y (mm), theta (rad), pusher x, y (mm),
    theta (rad), push action id`; its first row is discarded and rows whose object pose is
    (0, 0, 0) are vision dropouts. On a clock of interval `dt` from each push action's first
    robot row to its last, the pusher's pose is interpolated from the robot's rows and the
    object's from the rows seen at `time - lag` (the object stream's delay), both angles
    unwrapped. The pusher is `rod_plate(spacing, radius)` (the plate spanning the two rods, whose
    frame `finger_pose` records: x the push direction, y the line of the rods, z down), or with
    ``pusher="rods"`` the rods themselves, `pushers.two_rods(radius, spacing)` in the same
    frame; the object is `bigrect_shape(height)`; both at mid-height of the object.

    Each trial's meta holds the log's name, its support pattern, its start pose's name
    (`"start"`, e.g. "20_neg30_90": the start relative to the goal in mm, mm, deg, from its
    folder), the push actions, the sample index where each starts (`"action_starts"`; between two
    actions the pusher repositions in one sample), the number of dropout rows and the longest
    dropout bridged (`"bridged_s"`).

    Args:
        path: one log, a start pose's folder, a support pattern's folder (`bigrect_3pts`) or the
            folder holding them (`robot_exp_logs` or the data folder above it).
        lag, dt: the object stream's delay and the clock's interval (s).
        spacing, radius: the rods' centre distance and tip radius (m).
        height: the object's height (m).
        unit: "log" (each log one `Trial`) or "action" (one `Trial` per push action).
        pusher: "plate" (the plate spanning the rods) or "rods" (the two rods).

    Returns:
        For a file, its `Dataset`; for a folder, a dict from support pattern ("3pts", "ridge")
        to the `Dataset` of its logs, sorted by path.

    Raises:
        FileNotFoundError: if `path` does not exist.
        ValueError: naming the argument, for a bad `lag`, `dt`, `spacing`, `radius`, `height`,
            `unit` or `pusher`.
        DatasetFormatError: one line naming the file and the problem (`read_zhou_log`), or a
            folder with no log.
    """
    path = os.fspath(path)
    for name, v, lo in (("lag", lag, 0.0), ("dt", dt, None), ("spacing", spacing, None),
                        ("radius", radius, None), ("height", height, None)):
        v = float(v)
        if not math.isfinite(v) or (v < lo if lo is not None else v <= 0):
            raise ValueError(f"{name}: must be a {'non-negative' if lo is not None else 'positive'}"
                             f" number, got {v}")
    if unit not in ("log", "action"):
        raise ValueError(f"unit: expected 'log' or 'action', got {unit!r}")
    if pusher not in ("plate", "rods"):
        raise ValueError(f"pusher: expected 'plate' or 'rods', got {pusher!r}")
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path!r}: no such file or folder")
    shape = bigrect_shape(height)
    pusher = rod_plate(spacing, radius) if pusher == "plate" else pushers.two_rods(radius, spacing)
    config = {"source": "zhou-isrr2017", "lag": float(lag), "dt": float(dt),
              "rod_spacing": float(spacing), "rod_radius": float(radius), "height": float(height),
              "unit": unit, "pusher": pusher.to_dict()}

    def meta_of(file: str) -> dict:
        folder = os.path.basename(os.path.dirname(os.path.abspath(file)))
        m = _ZHOU_FOLDER.match(folder)
        return {"folder": folder, "support": m["support"] if m else None,
                "start": m["start"] if m else None}

    def read(file: str) -> list[Trial]:
        return _zhou_trials(file, shape, pusher, lag=float(lag), dt=float(dt),
                            height=float(height), unit=unit, meta=meta_of(file))

    if not os.path.isdir(path):
        trials = read(path)
        return Dataset(trials, shape=shape, config={**config, "support": trials[0].meta[
            "support"]})
    files = sorted(os.path.join(root, f) for root, _, names in os.walk(path) for f in names
                   if f.endswith(".txt"))
    if not files:
        raise DatasetFormatError(f"{path!r}: no .txt log under it")
    groups: dict[str, list[Trial]] = {}
    for f in files:
        for tr in read(f):
            groups.setdefault(tr.meta["support"] or "unknown", []).append(tr)
    return {k: Dataset(v, shape=shape, config={**config, "support": k})
            for k, v in sorted(groups.items())}
