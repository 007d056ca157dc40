"""Mutation fuzzing of the readers besides the `.npz` loader: CSV logs, HDF5 logs, meshes.

    python tests/fuzz_readers.py {csv,hdf5,mesh} N [SEED]

writes N mutated files (from a valid one: bit flips, truncations, inserted bytes, edited lines
and fields with extreme values, and for HDF5 files built with lying shapes, compression, links,
external storage, virtual datasets and other dtypes), reads each with the product's reader and
prints one JSON line of counts: tried, read (a complete, checked result), refused (a ValueError,
the readers' one documented error type), hang (more than HANG_S seconds of CPU time) and other (a
traceback of any other type, or a silent partial result: a read whose content differs from what
an independent parse of the same file holds). `hang` and `other` must be 0. Run by
tests/test_reader_fuzz.py in child processes under a 1 GB address-space limit and 60 s of CPU.
"""

from __future__ import annotations

import io
import json
import os
import random
import resource
import signal
import sys
import tempfile

import numpy as np

MEMORY_LIMIT = 1 << 30
CPU_LIMIT = 60
#: CPU seconds one file may take before it counts as a hang.
HANG_S = 5

HEADER = "object_time,object_x,object_y,object_yaw,pusher_time,pusher_x,pusher_y"
EXTREMES = ["1e308", "-1e308", "1e200", "inf", "-inf", "nan", "-nan", "1e-320", "0", "",
            "x", "1,5", '"', "0x10", "1e999", "9" * 400, "-0", " 1 ", "\0", "1e10"]


class _Hang(Exception):
    pass


def _alarm(signum, frame):
    raise _Hang


def csv_log(rng: random.Random) -> bytes:
    """A valid log: the pusher moves the object along x for 2 s at 50 Hz."""
    lines = [HEADER]
    for k in range(100):
        t = k * 0.02
        lines.append(f"{t:.3f},{0.3 + 0.05 * t:.5f},0.0,0.0,{t:.3f},{0.25 + 0.05 * t:.5f},0.0")
    return ("\n".join(lines) + "\n").encode()


def mutate_bytes(rng: random.Random, data: bytes) -> tuple[str, bytes]:
    data = bytearray(data)
    what = rng.choice(["truncate", "bitflip", "insert", "delete", "splice"])
    if what == "truncate":
        return what, bytes(data[: rng.randrange(len(data))])
    if what == "bitflip":
        for _ in range(rng.randint(1, 8)):
            pos = rng.randrange(len(data))
            data[pos] ^= 1 << rng.randrange(8)
        return what, bytes(data)
    if what == "insert":
        pos = rng.randrange(len(data) + 1)
        blob = bytes(rng.randrange(256) for _ in range(rng.randint(1, 64)))
        return what, bytes(data[:pos] + blob + data[pos:])
    if what == "delete":
        a = rng.randrange(len(data))
        return what, bytes(data[:a] + data[a + rng.randint(1, 64):])
    a, b = sorted(rng.randrange(len(data)) for _ in range(2))
    return what, bytes(data + data[a:b])


def mutate_csv(rng: random.Random, data: bytes) -> tuple[str, bytes]:
    if rng.random() < 0.4:
        return mutate_bytes(rng, data)
    lines = data.decode().split("\n")
    what = rng.choice(["field", "fields", "row", "header", "lines", "crlf", "long"])
    if what in ("field", "fields"):
        for _ in range(1 if what == "field" else rng.randint(2, 50)):
            i = rng.randrange(1, len(lines) - 1)
            cells = lines[i].split(",")
            cells[rng.randrange(len(cells))] = rng.choice(EXTREMES)
            lines[i] = ",".join(cells)
    elif what == "row":
        i = rng.randrange(1, len(lines) - 1)
        lines[i] = rng.choice(["", ",,,,,,", "1,2", ",".join(["1"] * 9), '"a\nb"', "\ufeff"])
    elif what == "header":
        cells = lines[0].split(",")
        j = rng.randrange(len(cells))
        cells[j] = rng.choice(["", "object_x", "X", "object_time ", "\ufeffobject_time"])
        lines[0] = ",".join(cells)
    elif what == "lines":
        k = rng.randint(1, len(lines) - 1)
        lines = [lines[0], *rng.sample(lines[1:], k)]
    elif what == "crlf":
        return what, "\r\n".join(lines).encode()
    else:
        i = rng.randrange(1, len(lines) - 1)
        lines[i] += "," + "1" * rng.choice([10, 1000, 200_000])
    return what, "\n".join(lines).encode("utf-8", "surrogatepass")


def _reference_rows(blob: bytes) -> int | None:
    """Data rows of the log by an independent parse (the csv module over the whole text)."""
    import csv

    try:
        rows = list(csv.reader(io.StringIO(blob.decode("utf-8"), newline=""), delimiter=","))
    except (UnicodeDecodeError, csv.Error):
        return None
    return sum(1 for r in rows[1:] if r and not all(not c.strip() for c in r))


def run_csv(rng: random.Random, path: str) -> tuple[str, str]:
    from pushrs import logs

    what, blob = mutate_csv(rng, csv_log(rng))
    with open(path, "wb") as f:
        f.write(blob)
    try:
        cols = logs.read_csv(path, delimiter=",")
    except ValueError:
        return what, "refused"
    n = {len(v) for v in cols.values()}
    if n != {_reference_rows(blob)}:
        return what, f"other: read {n} rows, the file holds {_reference_rows(blob)}"
    try:
        data = logs.from_log(path, "box", delimiter=",", max_offset=0.1,
                             offset=rng.choice([0.0, "estimate"]))
    except ValueError:
        return what, "refused"
    for t in data:
        if not (np.all(np.isfinite(t.object_pose)) and np.all(np.isfinite(t.finger_pose))):
            return what, "other: non-finite poses imported"
    return what, "read"


def hdf5_file(rng: random.Random, path: str, other: str) -> str:
    """A file in the MIT layout, often with one hostile feature; returns what it has."""
    import h5py

    n = rng.choice([0, 1, 2, 50, 200])
    t = np.arange(n) * 0.02
    tip = np.stack([t, 0.25 + 0.05 * t, 0 * t, 0 * t], axis=1)
    obj = np.stack([t, 0.3 + 0.05 * t, 0 * t, 0 * t], axis=1)
    what = rng.choice(["plain", "plain", "groups", "dtype", "columns", "extreme", "declared",
                       "gzip", "bomb", "external-link", "soft-link", "external-storage",
                       "virtual", "missing", "group-as-dataset", "scalar", "attrs"])
    with h5py.File(path, "w") as f:
        g = f.create_group("push0") if what in ("groups", "soft-link") else f
        kw = {}
        if what == "dtype":
            tip = tip.astype(rng.choice(["<f4", "<i2", "|u1", ">f8"]))
        if what == "columns":
            tip = tip[:, : rng.randint(0, 3)]
        if what == "extreme" and n:
            obj[rng.randrange(n), rng.randrange(1, 4)] = rng.choice([1e300, np.inf, np.nan,
                                                                     -1e200, 1e-320])
        if what == "gzip":
            kw = {"chunks": True, "compression": "gzip"} if n else {}
        if what == "declared":
            g.create_dataset("tip_pose", shape=(rng.choice([10**6, 10**8, 10**10]), 4),
                             dtype="<f8")
        elif what == "bomb":
            ds = g.create_dataset("tip_pose", shape=(2 * 10**4, 4), dtype="<f8", chunks=(2000, 4),
                                  compression="gzip")
            ds[...] = 0.0
        elif what == "external-link":
            with h5py.File(other, "w") as o:
                o["tip_pose"] = tip
            g["tip_pose"] = h5py.ExternalLink(other, "/tip_pose")
        elif what == "external-storage":
            raw = other + ".raw"
            tip.astype("<f8").tofile(raw)
            g.create_dataset("tip_pose", shape=tip.shape, dtype="<f8",
                             external=[(raw, 0, max(tip.nbytes, 1))])
        elif what == "virtual":
            with h5py.File(other, "w") as o:
                o["tip_pose"] = tip
            layout = h5py.VirtualLayout(shape=tip.shape, dtype="<f8")
            layout[:] = h5py.VirtualSource(other, "tip_pose", shape=tip.shape)
            g.create_virtual_dataset("tip_pose", layout)
        elif what == "group-as-dataset":
            g.create_group("tip_pose")
        elif what == "scalar":
            g["tip_pose"] = 1.0
        elif what != "missing":
            g.create_dataset("tip_pose", data=tip, **kw)
        if what == "soft-link":
            f.create_group("real")["object_pose"] = obj
            g["object_pose"] = h5py.SoftLink("/real/object_pose")
        else:
            g.create_dataset("object_pose", data=obj, **kw)
        if what == "attrs":
            g.attrs["note"] = "x" * 1000
    return what


def _reference_pushes(path: str) -> dict[str, tuple[np.ndarray, np.ndarray]] | None:
    """The pushes h5py reads directly (no guard), for comparing with a successful read."""
    import h5py

    try:
        out = {}
        with h5py.File(path, "r") as f:
            groups = [f]
            f.visititems(lambda name, o: groups.append(o) if isinstance(o, h5py.Group) else None)
            for g in groups:
                if "tip_pose" in g and "object_pose" in g:
                    out[g.name] = (np.asarray(g["tip_pose"], dtype=np.float64),
                                   np.asarray(g["object_pose"], dtype=np.float64))
        return out
    except Exception:  # noqa: BLE001 (the reference itself cannot read it)
        return None


def run_hdf5(rng: random.Random, path: str) -> tuple[str, str]:
    from pushrs import logs

    other = path + ".other.h5"
    what = hdf5_file(rng, path, other)
    if rng.random() < 0.35:  # damage the bytes too
        with open(path, "rb") as f:
            kind, blob = mutate_bytes(rng, f.read())
        with open(path, "wb") as f:
            f.write(blob)
        what = f"{what}+{kind}"
    try:
        pushes = logs.read_hdf5(path)
    except ValueError:
        return what, "refused"
    ref = _reference_pushes(path)
    if ref is None or len(ref) != len(pushes):
        return what, f"other: read {len(pushes)} pushes, h5py finds {None if ref is None else len(ref)}"
    for p in pushes:
        tip, obj = ref[p["name"]]
        if not (np.array_equal(p["pusher_t"], tip[:, 0], equal_nan=True)
                and np.array_equal(p["object_values"], obj[:, 1:4], equal_nan=True)):
            return what, "other: read different values than the file holds"
    try:
        logs.from_log(path, "box")
    except ValueError:
        return what, "refused"
    return what, "read"


def mesh_file(rng: random.Random) -> tuple[str, bytes]:
    kind = rng.choice(["obj", "stl-ascii", "stl-binary"])
    v = np.array([[0, 0, 0], [0.08, 0, 0], [0, 0.08, 0], [0, 0, 0.06], [0.05, 0.05, 0.05]])
    faces = [(0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 4), (1, 3, 4), (2, 3, 4)]
    if kind == "obj":
        text = "".join(f"v {x} {y} {z}\n" for x, y, z in v)
        text += "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces)
        return kind, text.encode()
    if kind == "stl-ascii":
        out = ["solid t"]
        for f in faces:
            out.append("facet normal 0 0 0\nouter loop")
            out += [f"vertex {x} {y} {z}" for x, y, z in v[list(f)]]
            out.append("endloop\nendfacet")
        return kind, ("\n".join(out) + "\nendsolid t\n").encode()
    import struct

    blob = bytearray(b"\0" * 80 + struct.pack("<I", len(faces)))
    for f in faces:
        blob += struct.pack("<3f", 0, 0, 0) + v[list(f)].astype("<f4").tobytes() + b"\0\0"
    return kind, bytes(blob)


def _reference_vertices(kind: str, blob: bytes) -> np.ndarray | None:
    """The vertices by an independent parse; None where the file is not well formed."""
    import struct

    if kind == "stl-binary":
        if len(blob) < 84:
            return None
        (count,) = struct.unpack("<I", blob[80:84])
        if len(blob) != 84 + 50 * count:
            return None
        rec = np.frombuffer(blob, dtype=np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)),
                                                   ("a", "<u2")]), count=count, offset=84)
        return rec["v"].reshape(-1, 3).astype(np.float64)
    key = b"v" if kind == "obj" else b"vertex"
    out = []
    for line in blob.splitlines():
        parts = line.split()
        if parts and parts[0] == key and len(parts) >= 4 and (kind == "obj" or len(parts) == 4):
            try:
                out.append([float(p) for p in parts[1:4]])
            except ValueError:
                return None
    return np.array(out).reshape(-1, 3)


def run_mesh(rng: random.Random, path: str) -> tuple[str, str]:
    from scipy.spatial import ConvexHull

    from pushrs import shapes

    kind, blob = mesh_file(rng)
    what, blob = mutate_bytes(rng, blob) if rng.random() < 0.7 else ("lines", _edit_mesh(rng, blob))
    ext = ".obj" if kind == "obj" else ".stl"
    target = path + ext
    with open(target, "wb") as f:
        f.write(blob)
    try:
        shape = shapes.mesh(target)
    except ValueError:
        return f"{kind}/{what}", "refused"
    finally:
        os.unlink(target)
    # the file might be read as the other STL flavour: compare with both parses
    refs = [_reference_vertices(k, blob) for k in ({kind, "stl-ascii", "stl-binary"}
                                                  if ext == ".stl" else {kind})]
    got = np.asarray(shape.params["vertices"])
    for ref in refs:
        if ref is None or len(ref) < 4 or not np.all(np.isfinite(ref)):
            continue
        try:
            hull = ref[ConvexHull(ref).vertices]
        except Exception:  # noqa: BLE001, S112 (qhull: a flat reference; the next one)
            continue
        if len(hull) == len(got) and np.allclose(np.sort(hull, axis=0), np.sort(got, axis=0)):
            ext_ok = np.all(shape.extent >= shapes.MIN_SIZE) and np.all(shape.extent <= shapes.MAX_SIZE)
            return f"{kind}/{what}", "read" if ext_ok else "other: absurd extent accepted"
    return f"{kind}/{what}", "other: the shape is not the hull of the file's vertices"


def _edit_mesh(rng: random.Random, blob: bytes) -> bytes:
    if not blob.startswith((b"v ", b"solid")):
        return blob[: 84 + rng.randrange(len(blob) - 84)] if len(blob) > 84 else blob
    lines = blob.split(b"\n")
    i = rng.randrange(len(lines))
    parts = lines[i].split()
    if len(parts) >= 4:
        parts[rng.randrange(1, 4)] = rng.choice([b"1e300", b"nan", b"inf", b"x", b"1e-12",
                                                 b"-1e5", b"100"])
        lines[i] = b" ".join(parts)
    else:
        lines.insert(i, rng.choice([b"v 1 2", b"f 1 2 3", b"vertex 0 0 0 0", b"v 0 0 0 0 0"]))
    return b"\n".join(lines)


RUNNERS = {"csv": run_csv, "hdf5": run_hdf5, "mesh": run_mesh}


def main(kind: str, n: int, seed: int = 0) -> dict:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))
    resource.setrlimit(resource.RLIMIT_CPU, (CPU_LIMIT, CPU_LIMIT))
    import warnings

    warnings.simplefilter("ignore")
    run = RUNNERS[kind]
    rng = random.Random(seed)
    counts = {"tried": 0, "read": 0, "refused": 0, "hang": 0, "other": 0}
    by_kind: dict[str, dict[str, int]] = {}
    others: list[str] = []
    tmp = tempfile.mkdtemp(prefix="pushrs-fuzz-")
    path = os.path.join(tmp, "log.csv" if kind == "csv" else "log.h5" if kind == "hdf5"
                        else "mesh")
    signal.signal(signal.SIGVTALRM, _alarm)
    for _ in range(n):
        counts["tried"] += 1
        signal.setitimer(signal.ITIMER_VIRTUAL, HANG_S)
        try:
            what, outcome = run(rng, path)
        except _Hang:
            what, outcome = "?", "hang"
        except Exception as exc:  # noqa: BLE001 (counted: must be zero)
            what, outcome = "?", f"other: {type(exc).__name__}: {exc}"
        finally:
            signal.setitimer(signal.ITIMER_VIRTUAL, 0)
        key = outcome if outcome in counts else "other"
        if key == "other":
            others.append(f"{what}: {outcome}"[:300])
        counts[key] += 1
        k = by_kind.setdefault(what.split("+")[0], {})
        k[key] = k.get(key, 0) + 1
    for f in os.listdir(tmp):
        os.unlink(os.path.join(tmp, f))
    os.rmdir(tmp)
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return {"format": kind, **counts, "by_kind": by_kind, "others": others[:10],
            "peak_rss_mb": round(usage.ru_maxrss / 1024, 1),
            "cpu_s": round(usage.ru_utime + usage.ru_stime, 1),
            "limits": {"address_space_mb": MEMORY_LIMIT >> 20, "cpu_s": CPU_LIMIT,
                       "hang_cpu_s": HANG_S}}


if __name__ == "__main__":
    args = sys.argv[1:]
    print(json.dumps(main(args[0], int(args[1]), int(args[2]) if len(args) > 2 else 0)))
