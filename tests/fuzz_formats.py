"""Mutation fuzzing of the dataset and model file formats with hypothesis (issue 15).

    python tests/fuzz_formats.py {dataset,model} N

mutates the checked-in fixture N times (random truncations, bit flips, edits of the ZIP and
`.npy` headers, shape edits and metadata edits with the CRC made consistent again), loads each
mutated file and prints one JSON line of counts: tried, loaded (identical content), refused (the
format's one error type) and other (anything else: a different content, another exception);
`other` must be 0. Run by tests/test_format_fuzz.py in a child process under a 1 GB address-space
limit and 60 s of CPU time (RLIMIT_CPU).
"""

from __future__ import annotations

import io
import json
import os
import re
import resource
import sys
import tempfile
import zipfile

HERE = os.path.dirname(os.path.abspath(__file__))
FIXTURES = os.path.join(HERE, "fixtures")
sys.path.insert(0, FIXTURES)

MEMORY_LIMIT = 1 << 30


def main(kind: str, n: int) -> dict:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))
    resource.setrlimit(resource.RLIMIT_CPU, (60, 60))

    from hypothesis import HealthCheck, Phase, given, settings
    from hypothesis import strategies as st
    from make_fixtures import dataset_digest, model_digest

    import pushrs
    from pushrs.errors import DatasetFormatError, ModelFormatError

    name = f"{kind}-v1.npz"
    with open(os.path.join(FIXTURES, name), "rb") as f:
        original = f.read()
    if kind == "dataset":
        load, error, digest, meta_key = (pushrs.Dataset.load, DatasetFormatError,
                                         dataset_digest, "metadata")
    else:
        load, error, digest, meta_key = (pushrs.PushPredictor.load, ModelFormatError,
                                         model_digest, "meta")
    # What the unmutated file loads as today (tests/test_formats.py checks it against what the
    # version-1 code read, expected.json).
    expected = digest(load(os.path.join(FIXTURES, name)))

    with zipfile.ZipFile(io.BytesIO(original)) as z:
        entries = {i.filename: z.read(i) for i in z.infolist()}
    anchors = [m.start() for m in re.finditer(rb"PK\x03\x04|PK\x01\x02|PK\x05\x06", original)]
    npy_headers = [(m.start(), original.index(b"\n", m.start()) + 1)
                   for m in re.finditer(rb"\x93NUMPY", original)]

    def rezip(changed: dict[str, bytes]) -> bytes:
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w") as z:
            for k, v in entries.items():
                z.writestr(k, changed.get(k, v))
        return buf.getvalue()

    def npy_bytes(header: bytes, body: bytes) -> bytes:
        return header + body

    def split_npy(raw: bytes) -> tuple[bytes, bytes]:
        end = raw.index(b"\n") + 1
        return raw[:end], raw[end:]

    def meta_entry(doc) -> bytes:
        import numpy as np

        out = io.BytesIO()
        np.lib.format.write_array(out, np.frombuffer(json.dumps(doc).encode(), dtype=np.uint8))
        return out.getvalue()

    meta = json.loads(split_npy(entries[f"{meta_key}.npy"])[1])

    def paths(doc, prefix=()):
        """Every key path of the metadata (lists: their first item)."""
        if isinstance(doc, dict):
            for k, v in doc.items():
                yield (*prefix, k)
                yield from paths(v, (*prefix, k))
        elif isinstance(doc, list) and doc:
            yield (*prefix, 0)
            yield from paths(doc[0], (*prefix, 0))

    structural = [p for p in paths(meta) if _structural(kind, p)]

    @st.composite
    def mutation(draw):
        what = draw(st.sampled_from(["truncate", "bitflip", "zip_header", "npy_header",
                                     "shape", "metadata"]))
        data = bytearray(original)
        if what == "truncate":
            return what, bytes(data[: draw(st.integers(0, len(data) - 1))]), ''
        if what == "bitflip":
            for _ in range(draw(st.integers(1, 4))):
                pos = draw(st.integers(0, len(data) - 1))
                data[pos] ^= 1 << draw(st.integers(0, 7))
            return what, bytes(data), ''
        if what == "zip_header":
            pos = draw(st.sampled_from(anchors)) + draw(st.integers(4, 45))
            new = draw(st.binary(min_size=1, max_size=4))
            data[pos: pos + len(new)] = new
            return what, bytes(data[: len(original)]), ''
        if what == "npy_header":
            lo, hi = draw(st.sampled_from(npy_headers))
            pos = draw(st.integers(lo, hi - 1))
            new = draw(st.binary(min_size=1, max_size=4))
            data[pos: pos + len(new)] = new
            return what, bytes(data[: len(original)]), ''
        if what == "shape":  # a lying shape with a consistent CRC
            entry = draw(st.sampled_from(sorted(entries)))
            header, body = split_npy(entries[entry])
            numbers = list(re.finditer(rb"\d+", header[header.index(b"(") :]))
            if not numbers:
                return what, original, ''
            m = draw(st.sampled_from(numbers))
            start = header.index(b"(") + m.start()
            value = str(draw(st.one_of(st.integers(0, 100), st.integers(0, 2**64)))).encode()
            text = header[:start] + value + header[start + len(m.group()) :]
            text = text.rstrip(b"\n").rstrip(b" ")
            pad = (64 - (len(text) + 1) % 64) % 64
            new_header = text + b" " * pad + b"\n"
            length = len(new_header) - (10 if new_header[6] == 1 else 12)
            if new_header[6] == 1:
                new_header = new_header[:8] + length.to_bytes(2, "little") + new_header[10:]
            return what, rezip({entry: npy_bytes(new_header, body)}), ''
        # metadata: a structural field set to an invalid value, CRC consistent
        path = draw(st.sampled_from(structural))
        value = draw(st.sampled_from(_invalid_values(path)))
        doc = json.loads(json.dumps(meta))
        node = doc
        for k in path[:-1]:
            node = node[k]
        if draw(st.booleans()) and isinstance(node, dict) and _required(path):
            node.pop(path[-1])
            detail = f"removed {path}"
        else:
            node[path[-1]] = value
            detail = f"{path} = {value!r}"
        return what, rezip({f"{meta_key}.npy": meta_entry(doc)}), detail

    counts = {"tried": 0, "loaded": 0, "refused": 0, "other": 0}
    by_kind: dict[str, dict[str, int]] = {}
    others: list[str] = []
    tmp = tempfile.mkdtemp(prefix="pushrs-fuzz-")
    path = os.path.join(tmp, name)

    @settings(max_examples=n, deadline=None, database=None, derandomize=True,
              phases=[Phase.generate], suppress_health_check=list(HealthCheck))
    @given(mutation())
    def run(m):
        what, blob, detail = m
        with open(path, "wb") as f:
            f.write(blob)
        counts["tried"] += 1
        k = by_kind.setdefault(what, {"tried": 0, "loaded": 0, "refused": 0, "other": 0})
        k["tried"] += 1
        try:
            obj = load(path)
        except error:
            outcome = "refused"
        except Exception as exc:  # noqa: BLE001  (counted: must be zero)
            outcome = "other"
            others.append(f"{what} {detail}: {type(exc).__name__}: {exc}"[:300])
        else:
            if digest(obj) == expected:
                outcome = "loaded"
            else:
                outcome = "other"
                others.append(f"{what} {detail}: loaded different content")
        counts[outcome] += 1
        k[outcome] += 1

    run()
    if os.path.exists(path):
        os.unlink(path)
    os.rmdir(tmp)
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return {"format": kind, **counts, "by_kind": by_kind, "others": others[:10],
            "peak_rss_mb": round(usage.ru_maxrss / 1024, 1),
            "cpu_s": round(usage.ru_utime + usage.ru_stime, 1)}


#: Metadata fields that hold ints: for them 1.5, True and 2**70 are invalid too.
_INT_FIELDS = {"format_version", "n_trials", "popsize", "max_generations", "k_nearest",
               "n_modes", "candidate_modes", "seed"}


def _invalid_values(path: tuple) -> list:
    """Values that make the metadata field at `path` invalid (never a valid different file)."""
    values = [-1, "x", None] + ([] if path == ("training_shapes",) else [[]])  # [] is valid there
    if path[-1] in _INT_FIELDS:
        values += [1.5, True, 2**70]
    return values


def _required(path: tuple) -> bool:
    """Whether removing the field must make the file invalid (config fields have defaults)."""
    return not (path[0] == "config" and len(path) > 1) and not (
        path[0] == "shape" and len(path) > 2) and path[-1] not in ("n_trials", "finger_radius")


def _structural(kind: str, path: tuple) -> bool:
    """Metadata fields for which every value in the fuzzer's bad list is invalid."""
    if kind == "dataset":
        return (path in {("format",), ("format_version",), ("n_trials",), ("trials",),
                         ("shape",), ("shape", "kind"), ("trials", 0, "dt"),
                         ("trials", 0, "finger_radius")}
                or (len(path) == 3 and path[:2] == ("shape", "params")))
    return (path in {("format",), ("format_version",), ("config",), ("finger_radius",),
                     ("rest_distance",), ("global_bandwidth",), ("local_bandwidth",),
                     ("training_shapes",), ("global_bandwidth", 0), ("local_bandwidth", 0)}
            or (len(path) == 2 and path[0] == "config" and path[1] in {
                "method", "representation", "popsize", "max_generations", "k_nearest",
                "n_modes", "candidate_modes", "d_max", "tol", "seed"}))


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1], int(sys.argv[2]))))
