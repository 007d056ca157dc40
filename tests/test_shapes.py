"""Object families and the paper's presets: sizes, what each modification changes, MJCF, errors."""

import math

import mujoco
import numpy as np
import pytest

from pushrs import shapes
from pushrs.shapes import PRESET_NAMES, box, cylinder, mesh, polyflap, preset, sphere

PAPER = ("polyflap", "polyflap-narrowed-50", "polyflap-widened-40", "polyflap-skewed-15",
         "polyflap-skewed-30", "polyflap-skewed-40", "box", "box-narrowed-40", "box-widened-30",
         "box-enlarged-30")


def _compile(shape):
    xml = f"""<mujoco><asset>{shape.mjcf_assets("o")}</asset><worldbody>
      <body><freejoint/>{shape.mjcf_geoms("o", density=400)}</body></worldbody></mujoco>"""
    return mujoco.MjModel.from_xml_string(xml)


def test_presets_are_the_papers_set():
    assert PRESET_NAMES == PAPER
    for name in PAPER:
        s = preset(name)
        assert s.name == name and shapes.from_dict(s.to_dict()) == s


def test_polyflap_is_two_14cm_square_flaps_at_a_right_angle():
    s = preset("polyflap")
    assert s.params == {"width": 0.14, "length": 0.14, "bend_angle": 90.0, "skew_angle": 0.0,
                            "thickness": 0.005}
    assert s.n_geoms == 2
    # Inverted V: each flap leans 45 degrees, so it spans 0.14 sin 45 across and down.
    ext = s.extent
    assert ext[1] == pytest.approx(0.14)
    assert ext[0] == pytest.approx(2 * 0.14 * math.sin(math.pi / 4) + 0.005 * math.cos(math.pi / 4),
                                   abs=1e-9)
    assert s.volume == pytest.approx(2 * 0.14 * 0.14 * 0.005)
    # The object frame is centred on the bounding box.
    h = s.hull_points
    np.testing.assert_allclose(h.max(axis=0) + h.min(axis=0), 0.0, atol=1e-12)


def test_polyflap_modifications_change_exactly_what_the_docs_say():
    base = preset("polyflap").params
    narrow, wide = preset("polyflap-narrowed-50").params, preset("polyflap-widened-40").params
    assert narrow == {**base, "width": pytest.approx(0.07)}
    assert wide == {**base, "width": pytest.approx(0.196)}
    assert preset("polyflap-narrowed-50").extent[1] == pytest.approx(0.07)
    for deg in (15, 30, 40):
        s = preset(f"polyflap-skewed-{deg}")
        assert s.params == {**base, "skew_angle": float(deg)}
        # Shearing keeps each flap's area (and so the volume); the hinge-wise extent grows by the
        # far edges' offset, length * tan(skew), on each side.
        assert s.volume == pytest.approx(preset("polyflap").volume, rel=1e-9)
        assert s.extent[1] == pytest.approx(0.14 + 2 * 0.14 * math.tan(math.radians(deg)))
        assert s.extent[0] == pytest.approx(preset("polyflap").extent[0])


def test_box_presets():
    np.testing.assert_allclose(preset("box").extent, [0.16, 0.05, 0.12])
    np.testing.assert_allclose(preset("box-narrowed-40").extent, [0.096, 0.05, 0.12])
    np.testing.assert_allclose(preset("box-widened-30").extent, [0.208, 0.05, 0.12])
    np.testing.assert_allclose(preset("box-enlarged-30").extent, [0.208, 0.065, 0.156])


@pytest.mark.parametrize("name", PAPER)
def test_presets_compile_to_mujoco_with_the_right_volume(name):
    s = preset(name)
    m = _compile(s)
    assert m.ngeom == s.n_geoms
    # MuJoCo's own mass from density agrees with our volume (polyflap hinge overlap aside).
    assert m.body_mass[1] == pytest.approx(400 * s.volume, rel=0.02)


def test_sample_points_are_inside_and_fill_the_shape():
    rng = np.random.default_rng(0)
    s = preset("polyflap-skewed-30")
    pts = s.sample_points(4000, rng)
    assert pts.shape == (4000, 3)
    inside = np.zeros(len(pts), bool)
    for piece in s._pieces:
        inside |= piece.contains(pts)
    assert inside.all()
    # Both flaps get half the points (equal areas).
    frac = np.mean(pts[:, 0] > 0)
    assert 0.45 < frac < 0.55
    b = box(0.1, 0.2, 0.3).sample_points(20000, 1)
    np.testing.assert_allclose(b.mean(axis=0), 0.0, atol=0.005)
    np.testing.assert_allclose(b.std(axis=0), np.array([0.1, 0.2, 0.3]) / math.sqrt(12), rtol=0.03)


def test_primitives_and_meshes(tmp_path):
    c = cylinder(0.03, 0.1)
    assert c.volume == pytest.approx(math.pi * 0.03**2 * 0.1)
    np.testing.assert_allclose(c.extent, [0.06, 0.06, 0.1], atol=1e-3)
    assert sphere(0.04).volume == pytest.approx(4 / 3 * math.pi * 0.04**3)
    # A tetrahedron in millimetres, as OBJ and as ASCII and binary STL.
    v = np.array([[0, 0, 0], [50, 0, 0], [0, 50, 0], [0, 0, 50]], float)
    obj = tmp_path / "tet.obj"
    obj.write_text("".join(f"v {a} {b} {c}\n" for a, b, c in v) + "f 1 2 3\nf 1 2 4\n")
    faces = [(0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)]
    ascii_stl = tmp_path / "tet_a.stl"
    ascii_stl.write_text("solid t\n" + "".join(
        "facet normal 0 0 0\nouter loop\n" + "".join(f"vertex {a} {b} {c}\n" for a, b, c in v[list(f)])
        + "endloop\nendfacet\n" for f in faces) + "endsolid t\n")
    bin_stl = tmp_path / "tet_b.stl"
    rec = np.zeros(4, dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    rec["v"] = v[np.array(faces)]
    bin_stl.write_bytes(b"\0" * 80 + np.uint32(4).tobytes() + rec.tobytes())
    for p in (obj, ascii_stl, bin_stl):
        m = mesh(p, scale=0.001)
        assert m.kind == "mesh" and m.volume == pytest.approx(0.05**3 / 6)
        assert shapes.from_dict(m.to_dict()) == m
        assert _compile(m).ngeom == 1
    assert mesh(obj, scale=0.001).name == "tet"


@pytest.mark.parametrize(
    "make,match",
    [
        (lambda: polyflap(width=0), "width: must be a positive finite number, got 0.0"),
        (lambda: polyflap(length=-0.1), "length: must be a positive"),
        (lambda: polyflap(thickness=float("nan")), "thickness: must be a positive"),
        (lambda: polyflap(skew_angle=90), r"skew_angle: must be in \(-90, 90\) degrees, got 90"),
        (lambda: polyflap(skew_angle=-120), r"skew_angle: must be in \(-90, 90\)"),
        (lambda: polyflap(bend_angle=0), r"bend_angle: must be in \(0, 180\]"),
        (lambda: polyflap(bend_angle=200), r"bend_angle"),
        (lambda: box(depth=0), "depth: must be a positive"),
        (lambda: box(height=-1), "height: must be a positive"),
        (lambda: cylinder(0.1, 0), "height: must be a positive"),
        (lambda: sphere(-1), "radius: must be a positive"),
        (lambda: preset("polyflap-skewed-90"), "unknown preset 'polyflap-skewed-90'; known: polyflap"),
        (lambda: shapes.from_dict({"kind": "torus", "name": "t", "params": {}}), "unknown shape kind"),
        (lambda: shapes.from_dict({"name": "t"}), "not a shape dict"),
    ],
)
def test_impossible_shapes_are_refused_naming_the_problem(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_bad_meshes_are_refused(tmp_path):
    flat = tmp_path / "flat.obj"
    flat.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\n")
    with pytest.raises(ValueError, match="do not span a volume"):
        mesh(flat)
    few = tmp_path / "few.obj"
    few.write_text("v 0 0 0\nv 1 0 0\n")
    with pytest.raises(ValueError, match="fewer than 4 vertices"):
        mesh(few)
    with pytest.raises(ValueError, match="expected an .obj or .stl"):
        mesh(tmp_path / "x.ply")
    short = tmp_path / "short.stl"
    short.write_bytes(b"\0" * 10)
    with pytest.raises(ValueError, match="too short to be a binary STL"):
        mesh(short)
    with pytest.raises(FileNotFoundError):
        mesh(tmp_path / "missing.obj")
    with pytest.raises(ValueError, match="scale"):
        mesh(flat, scale=0)
