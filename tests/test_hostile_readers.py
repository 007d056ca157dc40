"""Hostile files for every reader besides the `.npz` loader (issue 34): tracking logs (CSV,
HDF5), meshes, plan-suite resume files; absurd sizes and shapes. Each gives one clear
ValueError naming the file or argument, never a hang, a memory blow-up or a silent partial
result."""

from __future__ import annotations

import json
import os
import struct
import tracemalloc

import numpy as np
import pytest
from test_hostile import run_limited

import pushrs
from pushrs import logs, shapes
from pushrs.cli import main

HEADER = "object_time,object_x,object_y,object_yaw,pusher_time,pusher_x,pusher_y\n"
TET = "v 0 0 0\nv 0.08 0 0\nv 0 0.08 0\nv 0 0 0.06\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"


def _special(tmp_path, kind, name):
    path = tmp_path / name
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "dev-zero":
        os.symlink("/dev/zero", path)
    else:
        path.mkdir()
    return path


@pytest.mark.parametrize("kind", ["fifo", "dev-zero", "directory"])
@pytest.mark.parametrize("name", ["log.csv", "log.h5", "mesh.stl", "mesh.obj"])
def test_special_files_are_refused_without_reading(tmp_path, kind, name):
    path = _special(tmp_path, kind, name)
    if name.endswith((".stl", ".obj")):
        body = f"pushrs.shapes.mesh({str(path)!r})"
    else:
        if name.endswith(".h5"):
            pytest.importorskip("h5py")
        body = f"import pushrs.logs; pushrs.logs.from_log({str(path)!r}, 'box')"
    r = run_limited(body, timeout=30)
    assert r.get("error") == "ValueError", r
    assert "not a regular file" in r["message"] and str(path) in r["message"]


def test_the_plan_suite_resume_file_is_read_as_a_regular_file_only(tmp_path):
    from pushrs.plan.suites import _load_rows

    fifo = _special(tmp_path, "fifo", "rows.json")
    r = run_limited(f"from pushrs.plan.suites import _load_rows; _load_rows({str(fifo)!r})",
                    timeout=30)
    assert r.get("error") == "ValueError" and "not a regular file" in r["message"], r
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"rows": [{"suite": "x"}]}))
    with pytest.raises(ValueError, match="not a plan-suite results file"):
        _load_rows(str(bad))


def test_a_csv_log_is_refused_above_its_ceiling(tmp_path, monkeypatch):
    log = tmp_path / "big.csv"
    log.write_text(HEADER + "0,0,0,0,0,0,0\n" * 100)
    monkeypatch.setattr(logs, "MAX_CSV_BYTES", 1000)
    with pytest.raises(ValueError, match=r"big.csv.*more than the 1000"):
        logs.read_csv(log)


def test_a_csv_log_is_read_row_by_row(tmp_path):
    """Memory of reading a log stays within the floats it keeps (the whole-text reader held the
    text, its lines and every cell as a string at once)."""
    log = tmp_path / "long.csv"
    rows = 50_000
    t = np.arange(rows) * 0.01
    with open(log, "w") as f:
        f.write(HEADER)
        f.writelines(f"{t[k]:.2f},0.1,0.2,0.3,{t[k]:.2f},0.4,0.5\n" for k in range(rows))
    size = os.path.getsize(log)
    tracemalloc.start()
    try:
        cols = logs.read_csv(log)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert len(cols["object_x"]) == rows and np.all(cols["object_x"] == 0.1)
    assert peak < 3 * size, (peak, size)


def test_finite_extremes_in_a_log_are_refused_naming_them(tmp_path):
    log = tmp_path / "far.csv"
    log.write_text(HEADER + "".join(f"{k / 10},1e200,0,0,{k / 10},0,0\n" for k in range(20)))
    with pytest.raises(ValueError, match="object_values: coordinates beyond"):
        logs.from_log(log, "box", offset=0.0)


@pytest.mark.parametrize("option, value", [("dt", 1e-9), ("dt", 1e9), ("max_offset", 1e6),
                                           ("max_gap", 1e9), ("smooth", 10**9 + 1)])
def test_import_size_arguments_have_ceilings_checked_before_reading(tmp_path, option, value):
    fifo = _special(tmp_path, "fifo", "log.csv")  # would hang if it were read first
    r = run_limited(f"import pushrs.logs; pushrs.logs.from_log({str(fifo)!r}, 'box', "
                    f"{option}={value!r})", timeout=30)
    assert r.get("error") == "ValueError" and option in r["message"], r


def test_the_cli_refuses_absurd_import_sizes_in_one_line(tmp_path, capsys):
    log = tmp_path / "l.csv"
    log.write_text(HEADER + "0,0,0,0,0,0,0\n")
    assert main(["import", str(log), "--shape", "box", "--out", str(tmp_path / "x.npz"),
                 "--max-offset", "1e9"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "max_offset" in err


# ------------------------------------------------------------------------------------- HDF5


def _push(g, n=50, rows=None):
    t = np.arange(n) * 0.01
    g["tip_pose"] = np.stack([t, 0.01 * t, 0 * t, 0 * t], axis=1)
    g["object_pose"] = np.stack([t, 0.01 * t + 0.05, 0 * t, 0 * t], axis=1)


def test_hdf5_external_links_soft_links_and_external_storage_are_refused(tmp_path):
    h5py = pytest.importorskip("h5py")
    secret = tmp_path / "secret.h5"
    with h5py.File(secret, "w") as f:
        _push(f.create_group("p"))
    raw = tmp_path / "raw.bin"
    np.zeros((50, 4)).tofile(raw)
    cases = {
        "external-link": lambda f: f.__setitem__("p", h5py.ExternalLink(str(secret), "/p")),
        "soft-link": lambda f: (_push(f.create_group("q")),
                                f.__setitem__("p", h5py.SoftLink("/q"))),
        "external-storage": lambda f: (
            f.create_dataset("tip_pose", shape=(50, 4), dtype="<f8",
                             external=[(str(raw), 0, 50 * 4 * 8)]),
            f.__setitem__("object_pose", np.zeros((50, 4)))),
        "virtual": lambda f: _virtual(h5py, f, secret),
    }
    for name, build in cases.items():
        path = tmp_path / f"{name}.h5"
        with h5py.File(path, "w") as f:
            build(f)
        with pytest.raises(ValueError, match=r"Link|external|virtual") as info:
            logs.read_hdf5(path)
        assert str(path) in str(info.value), name


def _virtual(h5py, f, source):
    layout = h5py.VirtualLayout(shape=(50, 4), dtype="<f8")
    layout[:] = h5py.VirtualSource(str(source), "p/tip_pose", shape=(50, 4))
    f.create_virtual_dataset("tip_pose", layout)
    f["object_pose"] = np.zeros((50, 4))


def test_hdf5_declared_sizes_are_checked_before_allocating(tmp_path):
    h5py = pytest.importorskip("h5py")
    huge = tmp_path / "huge.h5"
    with h5py.File(huge, "w") as f:  # 10^9 rows declared, nothing stored (fill values)
        f.create_dataset("tip_pose", shape=(10**9, 4), dtype="<f8")
        f["object_pose"] = np.zeros((50, 4))
    unstored = tmp_path / "unstored.h5"
    with h5py.File(unstored, "w") as f:  # 10^7 rows (320 MB) below the ceiling, none stored
        f.create_dataset("tip_pose", shape=(10**7, 4), dtype="<f8")
        f["object_pose"] = np.zeros((50, 4))
    bomb = tmp_path / "bomb.h5"
    with h5py.File(bomb, "w") as f:  # 10^5 rows of zeros: 3.2 MB in a few KB of gzip
        ds = f.create_dataset("tip_pose", shape=(10**5, 4), dtype="<f8", chunks=(10**4, 4),
                              compression="gzip")
        ds[...] = 0.0
        f["object_pose"] = np.zeros((50, 4))
    assert max(os.path.getsize(p) for p in (huge, unstored, bomb)) < 30_000
    for path, what in ((huge, "limit"), (unstored, "but stores 0"), (bomb, "expand")):
        r = run_limited(f"import pushrs.logs; pushrs.logs.read_hdf5({str(path)!r})",
                        limit=1 << 30, timeout=60)
        assert r.get("error") == "ValueError" and what in r["message"], r
        assert r["grew_mb"] < 200, r


def test_a_zero_row_hdf5_push_is_a_value_error(tmp_path):
    h5py = pytest.importorskip("h5py")
    path = tmp_path / "empty.h5"
    with h5py.File(path, "w") as f:
        f["tip_pose"] = np.zeros((0, 4))
        f["object_pose"] = np.zeros((0, 4))
    with pytest.raises(ValueError, match="fewer than 2 valid rows"):
        logs.from_log(path, "box")


# ------------------------------------------------------------------------------- meshes, shapes


def _binary_stl(tris: np.ndarray, count: int | None = None) -> bytes:
    out = bytearray(b"\0" * 80 + struct.pack("<I", len(tris) if count is None else count))
    for tri in tris:
        out += struct.pack("<3f", 0, 0, 0) + tri.astype("<f4").tobytes() + b"\0\0"
    return bytes(out)


def _tet_triangles(scale=0.05):
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float) * scale
    return np.array([[v[0], v[1], v[2]], [v[0], v[1], v[3]], [v[0], v[2], v[3]],
                     [v[1], v[2], v[3]]])


def test_a_binary_stl_whose_count_disagrees_with_its_size_is_refused(tmp_path):
    tris = np.concatenate([_tet_triangles(), _tet_triangles() + 0.01])
    good = tmp_path / "good.stl"
    good.write_bytes(_binary_stl(tris))
    assert shapes.mesh(good).kind == "mesh"
    for count in (4, 9, 2**31):
        bad = tmp_path / f"bad{count}.stl"
        bad.write_bytes(_binary_stl(tris, count))
        with pytest.raises(ValueError, match="count field says"):
            shapes.mesh(bad)


def test_mesh_face_counts_have_a_ceiling(tmp_path, monkeypatch):
    monkeypatch.setattr(shapes, "MAX_MESH_FACES", 3)
    obj = tmp_path / "t.obj"
    obj.write_text(TET)
    with pytest.raises(ValueError, match="more than 3 faces"):
        shapes.mesh(obj)
    stl = tmp_path / "t.stl"
    stl.write_bytes(_binary_stl(_tet_triangles()))
    with pytest.raises(ValueError, match="more than 3"):
        shapes.mesh(stl)


def test_a_mesh_thinner_than_the_minimum_is_refused(tmp_path):
    sheet = tmp_path / "sheet.obj"
    sheet.write_text("v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nv 0.1 0.1 1e-9\nf 1 2 3\n")
    with pytest.raises(ValueError, match="thin"):
        shapes.mesh(sheet)
    tilted = tmp_path / "tilted.obj"  # thin, but not along an axis
    tilted.write_text("v 0 0 0\nv 0.1 0.1 0.1\nv 0.1 0 0\nv 0.2 0.1 0.1000001\n"
                      "v 0.0 0.0 0.0000001\n")
    with pytest.raises(ValueError, match="thin|span"):
        shapes.mesh(tilted)


@pytest.mark.parametrize("build", [lambda: shapes.box(1e300, 0.05, 0.1),
                                   lambda: shapes.box(100.0, 0.05, 0.1),
                                   lambda: shapes.box(1e-6, 0.05, 0.1),
                                   lambda: shapes.sphere(20.0),
                                   lambda: shapes.cylinder(0.0001, 0.1),
                                   lambda: shapes.polyflap(thickness=1e-9)])
def test_physically_absurd_objects_are_refused_up_front(build):
    with pytest.raises(ValueError, match="mm to 10 m|thickness"):
        build()


def test_collect_of_an_absurd_object_is_refused_before_simulating(tmp_path, capsys):
    big = tmp_path / "big.obj"
    big.write_text(TET.replace("0.08", "80").replace("0.06", "60"))
    with pytest.raises(SystemExit) as info:
        main(["collect", "--shape", str(big), "--trials", "2", "--out", str(tmp_path / "x.npz")])
    assert info.value.code == 2
    assert "10 m" in capsys.readouterr().err


def test_a_dataset_holding_an_absurd_shape_is_refused(tmp_path):
    data = pushrs.sim.collect("box", 1, seed=0, workers=1, progress=False,
                              config=pushrs.sim.TrialConfig(duration=0.3,
                                                            settle_time=(0.1, 0.2)))
    meta = data._metadata()
    meta["shape"]["params"]["width"] = 1e300
    arrays = data._archive()
    arrays["metadata"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    np.savez(tmp_path / "d.npz", **arrays)
    with pytest.raises(pushrs.errors.DatasetFormatError, match="10 m"):
        pushrs.Dataset.load(tmp_path / "d.npz")


@pytest.mark.parametrize("args", [
    ["plan", "--samples", "1000000000"], ["plan", "--iterations", "1000000000"],
    ["plan", "--horizon", "1000"], ["plan", "--rollout-seeds", "1000000"],
    ["plan", "--max-pushes", "1000000000"],
    ["plan-suite", "--suite", "box-planar", "--tasks", "1000000000"],
    ["plan-suite", "--suite", "box-planar", "--learn-trials", "1000000000"]])
def test_planner_sizes_have_ceilings(tmp_path, capsys, args):
    if args[0] == "plan":
        args = [*args, "--model", str(tmp_path / "none.npz"), "--shape", "box",
                "--goal", "0.05", "0", "0"]
    else:
        args = [*args, "--out", str(tmp_path / "suite")]
    assert main(args) == 2
    err = capsys.readouterr().err
    option = next(a for a in args if a.startswith("--") and a not in (
        "--model", "--shape", "--goal", "--suite", "--out"))
    assert err.count("\n") == 1 and option in err and ("<=" in err or "in [1, " in err), err
    assert not (tmp_path / "suite").exists()


@pytest.mark.parametrize("kind", ["fifo", "dev-zero"])
def test_the_mit_readers_read_regular_files_only(tmp_path, kind):
    for name, body in (("rec.mat", "pushrs.datasets._read_file({p!r}, None, 0.013, {{}})"),
                       ("get_shape.m", "pushrs.datasets.read_outline({p!r}, 'rect1')")):
        path = _special(tmp_path, kind, name)
        r = run_limited("import pushrs.datasets; " + body.format(p=str(path)), timeout=30)
        assert r.get("error") == "DatasetFormatError", r
        assert "not a regular file" in r["message"], r


def test_a_mat_zlib_bomb_is_refused_before_it_inflates(tmp_path):
    """A .mat record whose compressed variable inflates ~1000x is refused, in bounded memory,
    with one error naming the file; a well-formed compressed record still reads."""
    import zlib

    from scipy import io as sio

    from pushrs import datasets

    good = tmp_path / "good.mat"
    sio.savemat(good, {"x": np.arange(1000.0)}, do_compression=True)
    raw = good.read_bytes()
    assert pushrs._files.check_mat_expansion(raw, str(good)) >= 8000

    # A v5 header, then one miCOMPRESSED element holding 200 MB of zeros (about 200 kB).
    body = zlib.compress(b"\0" * (200 << 20), 9)
    bomb = tmp_path / "abs_rect1_poly4_v10.mat"
    bomb.write_bytes(raw[:128] + struct.pack("<II", 15, len(body)) + body)
    tracemalloc.start()
    with pytest.raises(datasets.DatasetFormatError, match=r"abs_rect1_poly4_v10.mat.*inflate"):
        datasets.mit_push_eval(bomb)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 64 << 20, f"the check held {peak} bytes"

    damaged = tmp_path / "damaged.mat"
    damaged.write_bytes(raw[:128] + struct.pack("<II", 15, 16) + b"\x78\x9c" + b"\xff" * 14)
    with pytest.raises(datasets.DatasetFormatError, match="damaged|not a MATLAB"):
        datasets.mit_push_eval(damaged)
