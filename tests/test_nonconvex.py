"""Objects that are not convex: a prism of a non-convex outline keeps its concavities in the
polygon decomposition, the proximity queries, `follow` and the MuJoCo replay."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from pushrs import Trial, pushers, shapes
from pushrs.baselines import FollowPredictor
from pushrs.geometry import proximity_query

#: A U open towards -x: a 10 x 10 cm block with a 6 cm deep, 4 cm wide notch.
U_OUTLINE = [[0, -0.05], [0.1, -0.05], [0.1, 0.05], [0, 0.05], [0, 0.02], [0.06, 0.02],
             [0.06, -0.02], [0, -0.02]]
H = 0.04


def _area(p):
    p = np.asarray(p, float)
    return 0.5 * (np.dot(p[:, 0], np.roll(p[:, 1], -1)) - np.dot(p[:, 1], np.roll(p[:, 0], -1)))


def _inside(poly, q):
    """Even-odd rule: which points q (N, 2) are strictly inside the polygon."""
    poly = np.asarray(poly, float)
    a, b = poly, np.roll(poly, -1, axis=0)
    x, y = q[:, None, 0], q[:, None, 1]
    cross = (a[:, 1] > y) != (b[:, 1] > y)
    xs = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / np.where(b[:, 1] == a[:, 1], 1,
                                                                      b[:, 1] - a[:, 1])
    return (cross & (x < xs)).sum(axis=1) % 2 == 1


def _star(seed, n=24):
    rng = np.random.default_rng(seed)
    ang = np.sort(rng.uniform(0, 2 * np.pi, n))
    r = rng.uniform(0.02, 0.08, n)
    return np.c_[r * np.cos(ang), r * np.sin(ang)]


@pytest.mark.parametrize("outline", [U_OUTLINE, _star(0), _star(1), _star(2)[::-1]],
                         ids=["U", "star0", "star1", "star2-clockwise"])
def test_convex_parts_tile_the_outline(outline):
    parts = shapes.convex_parts(outline)
    assert len(parts) > 1
    for p in parts:  # convex and counter-clockwise
        e, f = p - np.roll(p, 1, axis=0), np.roll(p, -1, axis=0) - p
        turn = e[:, 0] * f[:, 1] - e[:, 1] * f[:, 0]
        assert np.all(turn >= -1e-15) and _area(p) > 0
    # the parts' areas add up to the outline's (no overlap, nothing missing) ...
    assert sum(_area(p) for p in parts) == pytest.approx(abs(_area(outline)), rel=1e-9)
    # ... and a point is inside the outline exactly when it is inside one part
    q = np.random.default_rng(5).uniform(-0.1, 0.1, (4000, 2))
    inside = _inside(outline, q)
    count = sum(_inside(p, q).astype(int) for p in parts)
    on_edge = np.zeros(len(q), bool)  # points on a shared cut count twice: none here
    assert np.all(count[inside & ~on_edge] == 1) and np.all(count[~inside] == 0)


def test_prism_of_a_nonconvex_outline():
    u = shapes.prism(U_OUTLINE, H, name="u")
    assert u.kind == "prism" and u.n_geoms >= 2
    assert u.volume == pytest.approx(_area(U_OUTLINE) * H)  # the notch is not filled
    assert shapes.from_dict(u.to_dict()) == u
    pts = u.sample_points(2000, rng=0)
    assert not np.any(_inside([[0, -0.02], [0.06, -0.02], [0.06, 0.02], [0, 0.02]], pts[:, :2]))
    np.testing.assert_allclose(u.extent, [0.1, 0.1, H])
    # a convex outline is still one piece: the hull of its vertices, as before
    sq = shapes.prism([[0, 0], [0.1, 0], [0.1, 0.05], [0.05, 0.05], [0, 0.05]], H)
    assert sq.n_geoms == 1 and len(sq.hull_points) == 8
    with pytest.raises(ValueError, match="outline: not a simple polygon"):
        shapes.prism([[0, 0], [0.05, 0.05], [0.05, 0], [0, 0.05]], H)
    with pytest.raises(ValueError, match="outline"):
        shapes.convex_parts([[0, 0], [1, 0]])


def _hull_prism(outline):
    pts = np.asarray(outline, float)
    return shapes.prism(pts[ConvexHull(pts).vertices], H, name="hull")


def test_proximity_sees_the_notch():
    u = shapes.prism(U_OUTLINE, H, name="u")
    q = proximity_query(u, pushers.sphere(0.005))
    obj = np.array([0, 0, H / 2, 1, 0, 0, 0.0])
    # in the notch, 3 cm from its bottom and 2 cm from its sides
    prox = q.query(np.array([0.03, 0.0, H / 2, 1, 0, 0, 0]), obj)
    assert prox.distance[0] == pytest.approx(0.015, abs=1e-6)
    assert abs(prox.normal[0, 1]) == pytest.approx(1.0)
    # near the bottom of the notch, the bottom is closest, its normal along -x
    prox = q.query(np.array([0.052, 0.0, H / 2, 1, 0, 0, 0]), obj)
    assert prox.distance[0] == pytest.approx(0.003, abs=1e-6)  # GJK's tolerance
    np.testing.assert_allclose(prox.normal[0], [-1, 0, 0], atol=1e-6)
    np.testing.assert_allclose(prox.object_point[0], [0.06, 0, H / 2], atol=1e-6)
    # the convex hull would put the probe inside the object
    hull = proximity_query(_hull_prism(U_OUTLINE), pushers.sphere(0.005))
    assert hull.query(np.array([0.03, 0.0, H / 2, 1, 0, 0, 0]), obj).distance[0] < -0.02


def _probe_path(x0, x1, step=0.001):
    xs = np.arange(x0, x1 + step / 2, step)
    out = np.zeros((len(xs), 7))
    out[:, 0], out[:, 2], out[:, 3] = xs, H / 2, 1.0
    return out


def test_follow_pushes_only_from_the_bottom_of_the_notch():
    u = shapes.prism(U_OUTLINE, H, name="u")
    probe = pushers.sphere(0.005)
    finger = _probe_path(-0.02, 0.08)
    obj = np.array([0, 0, H / 2, 1, 0, 0, 0.0])
    fit = [Trial(u, finger[:2], np.stack([obj, obj]), 0.1, pusher=probe)]
    pred = FollowPredictor().fit(fit).predict_trajectory(u, obj, finger)
    # still until the probe reaches the notch's bottom (x = 0.06 - 0.005), then carried along
    np.testing.assert_allclose(pred[:, 1:], np.broadcast_to(obj[1:], (len(pred), 6)), atol=1e-12)
    want = np.maximum(finger[:, 0] - 0.055, 0.0)
    np.testing.assert_allclose(pred[:, 0], want, atol=2e-6)
    # the hull of the outline is pushed from its mouth at x = 0, 6 cm earlier
    hull = _hull_prism(U_OUTLINE)
    pred_hull = FollowPredictor().fit(fit).predict_trajectory(hull, obj, finger)
    assert pred_hull[-1, 0] == pytest.approx(0.085, abs=1e-5)


@pytest.mark.slow
def test_replay_pushes_from_the_bottom_of_the_notch():
    from pushrs.sim.replay import replay

    u = shapes.prism(U_OUTLINE, H, name="u")
    # the push world's 1.5 cm sphere, at 5 cm/s along the notch's axis from outside it
    finger = _probe_path(-0.04, 0.07, step=0.0025)
    obj = np.array([0.0, 0, H / 2, 1, 0, 0, 0])
    out = replay(u, obj, finger, 0.05)
    # it meets the bottom at x = 0.06 - 0.015 = 0.045 and is pushed about 2.5 cm from there;
    # the convex hull would be met at x = -0.015, 6 cm earlier
    assert 0.015 < out[-1, 0] < 0.035
    assert abs(out[-1, 1]) < 0.005


DATA = Path(os.environ.get("PUSHRS_DATA", Path(__file__).resolve().parents[2] / "shared"
                           / "data")) / "mit-push-eval" / "get_shape.m"


@pytest.mark.skipif(not DATA.is_file(), reason=f"the MIT shapes file is not at {DATA} (set "
                    "PUSHRS_DATA; docs/real-data.md)")
def test_mit_butterfly_keeps_its_waist():
    from pushrs import datasets

    outline = datasets.read_outline(DATA, "butter")
    butter = datasets.mit_shape("butter", DATA)
    assert butter.n_geoms == 18
    h = datasets.OBJECT_HEIGHT
    assert butter.volume == pytest.approx(abs(_area(outline)) * h, rel=1e-5)
    # every vertex of the file within a few microns of an edge of the parts (the straight stretches'
    # wobble dropped, the concavities kept)
    edges = np.concatenate([np.stack([p, np.roll(p, -1, axis=0)], axis=1)
                            for p in shapes.convex_parts(outline)])
    a, b = edges[:, 0], edges[:, 1]
    t = np.clip(np.einsum("nek,ek->ne", outline[:, None] - a, b - a)
                / np.sum((b - a) ** 2, axis=1), 0, 1)
    gap = np.linalg.norm(outline[:, None] - (a + t[..., None] * (b - a)), axis=2).min(axis=1)
    assert gap.max() < 5e-6  # 2.3 microns
    obj = np.array([0, 0, 0, 1, 0, 0, 0.0])
    # the probe of the rig pushes the waist (x = -27.5 mm at y = 0) from the side: it meets the
    # waist, not the hull of the wings (x = -47.8 mm), and carries the object by its remaining
    # travel (less 0.05 mm: the waist is a notch of 7 degrees a side, the probe sits on its
    # two sides, not on its corner)
    probe = pushers.sphere(datasets.PROBE_RADIUS)
    finger = _probe_path(-0.045, -0.02)
    finger[:, 2] = 0.0
    fit = [Trial(butter, finger[:2], np.stack([obj, obj]), 0.1, pusher=probe)]
    pred = FollowPredictor().fit(fit).predict_trajectory(butter, obj, finger)
    assert pred[-1, 0] == pytest.approx(-0.02 - (-0.027459 - datasets.PROBE_RADIUS), abs=1e-4)
    # follow's push-out is along one side's normal at a time: it zigzags by 0.1 mm in the notch
    assert np.abs(pred[:, 1]).max() < 2e-4
    np.testing.assert_allclose(pred[:, 2:], np.broadcast_to(obj[2:], (len(pred), 5)), atol=1e-12)


def test_an_outline_of_too_many_vertices_is_refused_before_it_is_cut():
    m = shapes.MAX_OUTLINE_VERTICES // 2 + 100
    t = np.linspace(0, 2 * np.pi, 2 * m, endpoint=False)
    r = np.where(np.arange(2 * m) % 2 == 0, 0.05, 0.03)  # a star: no straight runs to merge
    with pytest.raises(ValueError, match="outline: .* at most 2,000"):
        shapes.convex_parts(np.c_[r * np.cos(t), r * np.sin(t)])
