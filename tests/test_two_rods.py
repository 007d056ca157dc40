"""The two-rod pusher (J. Zhou's rig): its value type, proximity, features, `follow`, the arm
world and the MuJoCo replay."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from pushrs import Trial, features, pushers, shapes
from pushrs.baselines import FollowPredictor
from pushrs.geometry import proximity_query
from pushrs.rotations import quat_mul, quat_to_mat

RODS = pushers.two_rods(0.0025, 0.018)
#: the pusher frame with z world down and x along world x (a half turn about world x)
DOWN = np.array([0.0, 1.0, 0.0, 0.0])
BLOCK = shapes.box(0.05, 0.035, 0.013, name="bigrect")


def _yaw(deg):
    a = math.radians(deg)
    return np.array([math.cos(a / 2), 0, 0, math.sin(a / 2)])


def _finger(x, y, yaw=0.0, z=0.0):
    return np.r_[x, y, z, quat_mul(_yaw(yaw), DOWN)]


def test_value_type():
    assert RODS.kind == "two_rods" and RODS.radius == 0.0025
    assert RODS.params == {"radius": 0.0025, "spacing": 0.018, "length": 0.05}
    assert pushers.parse("two_rods:0.0025,0.018,0.05") == RODS
    assert pushers.from_dict(RODS.to_dict()) == RODS
    np.testing.assert_allclose(RODS.rod_bases, [[0, -0.009, 0], [0, 0.009, 0]])
    assert RODS.feature_axes == (0,) and RODS.below == 0.0025
    with pytest.raises(ValueError, match="spacing: two rods of radius 0.005"):
        pushers.two_rods(0.005, 0.01)
    with pytest.raises(ValueError, match="two_rods takes 3 sizes"):
        pushers.parse("two_rods:0.0025,0.018")


def test_proximity_finds_the_nearer_rod():
    q = proximity_query(BLOCK, RODS)
    obj = np.array([0, 0, 0, 1, 0, 0, 0.0])
    # rods along world y at x = -3 cm (the block's -x face at -2.5 cm), both 2.5 mm from it
    prox = q.query(_finger(-0.03, 0.0), obj)
    assert prox.distance[0] == pytest.approx(0.005 - 0.0025, abs=1e-7)
    np.testing.assert_allclose(prox.normal[0], [-1, 0, 0], atol=1e-7)
    # turned by 30 degrees about the midpoint: one rod comes 4.5 mm nearer the face
    prox = q.query(_finger(-0.035, 0.0, yaw=30.0), obj)
    near = -0.035 + 0.009 * math.sin(math.radians(30))  # x of the rod nearer the face
    assert prox.distance[0] == pytest.approx(-0.025 - near - 0.0025, abs=1e-7)
    # the finger point is on the nearer rod's surface
    assert prox.finger_point[0, 0] == pytest.approx(near + 0.0025, abs=1e-7)
    # several rows at once: the same
    several = q.query(np.stack([_finger(-0.03, 0.0), _finger(-0.035, 0.0, yaw=30.0)]),
                      np.stack([obj, obj]))
    np.testing.assert_allclose(several.distance, [0.0025, -0.025 - near - 0.0025], atol=1e-7)


def test_the_rods_yaw_enters_the_gravity_representation():
    b = np.array([[0.3, 0, 0.0065, 1, 0, 0, 0]])
    a = _finger(0.25, 0.0)[None]
    a1 = a.copy()
    a1[:, 0] += 0.001
    g = features.global_condition(a, a1, b, "gravity", RODS)
    assert g.shape == (1, features.global_cond_dim("gravity", RODS)) == (1, 13)
    turned = _finger(0.25, 0.0, yaw=20.0)[None]
    g2 = features.global_condition(turned, a1, b, "gravity", RODS)
    np.testing.assert_allclose(g2[0, 10:], [math.cos(math.radians(20)),
                                            math.sin(math.radians(20)), 0], atol=1e-12)


def _line(x0, x1, y=0.0, yaw=0.0, n=61):
    return np.stack([_finger(x, y, yaw) for x in np.linspace(x0, x1, n)])


def test_follow_carries_the_block_with_both_rods():
    obj = np.array([0, 0, 0, 1, 0, 0, 0.0])
    fingers = _line(-0.04, 0.0)
    fit = [Trial(BLOCK, fingers[:2], np.stack([obj, obj]), 0.1, pusher=RODS)]
    pred = FollowPredictor().fit(fit).predict_trajectory(BLOCK, obj, fingers)
    # contact when the rods' axes reach x = -2.5 cm - 2.5 mm, then carried along
    np.testing.assert_allclose(pred[:, 0], np.maximum(fingers[:, 0] + 0.0275, 0), atol=2e-6)
    np.testing.assert_allclose(pred[:, 1:], np.broadcast_to(obj[1:], (len(pred), 6)), atol=1e-9)
    # rods 8 cm apart straddle a block 3.5 cm wide pushed end-on along its long side: it
    # passes between them and is never touched
    wide = pushers.two_rods(0.0025, 0.08)
    fingers = _line(-0.04, 0.0, yaw=90.0)  # the rods' line along world x: at x = -+4 cm
    fingers[:, :2] = np.c_[np.zeros(len(fingers)), np.linspace(-0.05, 0.0, len(fingers))]
    fit = [Trial(BLOCK, fingers[:2], np.stack([obj, obj]), 0.1, pusher=wide)]
    pred = FollowPredictor().fit(fit).predict_trajectory(BLOCK, obj, fingers)
    np.testing.assert_allclose(pred, np.broadcast_to(obj, pred.shape), atol=1e-12)


def test_the_arm_carries_two_rods():
    from pushrs.sim import World

    world = World(shapes.preset("box"), pusher=RODS)
    m = world.model
    assert len(world.fingertip_geoms) == 2
    for g in world.fingertip_geoms:
        assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE
        assert (m.geom_contype[g], m.geom_conaffinity[g]) == (2, 2)
    q, res = world.solve_ik(np.array([0.35, 0.0, 0.05]))
    assert res < 1e-4
    world.set_arm(q)
    pose = world.fingertip_pose()
    rot = quat_to_mat(pose[3:])
    # the rods' axes' lower ends at -+9 mm along the frame's y, 2.5 cm below their centres
    got = sorted((rot.T @ (world.data.geom_xpos[g] - pose[:3])).tolist()
                 for g in world.fingertip_geoms)
    np.testing.assert_allclose(got, [[0, -0.009, -0.025], [0, 0.009, -0.025]], atol=1e-9)
    world.set_friction(0.3, 0.7)
    assert all(m.geom_friction[g][0] == m.geom_friction[world.fingertip_geom][0]
               for g in world.fingertip_geoms)


@pytest.mark.slow
def test_replay_pushes_with_both_rods():
    from pushrs.sim.replay import ReplayWorld, replay

    block = shapes.box(0.05, 0.035, 0.03, name="block")
    obj = np.array([0.35, 0.0, 0.015, 1, 0, 0, 0])
    # the rods' line along world y, off the block's centre by 6 mm: both rods touch (the block is
    # 3.5 cm wide, the rods 1.8 cm apart), so it goes straight with little turn
    fingers = np.stack([_finger(x, 0.006, z=0.005) for x in np.arange(0.31, 0.36, 0.0025)])
    out = replay(block, obj, fingers, 0.05, world=ReplayWorld(block, pusher=RODS))
    # the rods' axes reach the face at x = 0.35 - 0.025 - 0.0025 and travel 3.5 cm on
    assert out[-1, 0] - obj[0] == pytest.approx(0.035, abs=0.002)
    turn = 2 * math.degrees(math.atan2(out[-1, 6], out[-1, 3]))
    # one rod alone, off-centre by 1.5 cm, turns it further
    one = np.stack([_finger(x, 0.015, z=0.005) for x in np.arange(0.31, 0.36, 0.0025)])
    single = replay(block, obj, one, 0.05,
                    world=ReplayWorld(block, pusher=pushers.rod(0.0025, 0.05)))
    turn_one = 2 * math.degrees(math.atan2(single[-1, 6], single[-1, 3]))
    assert abs(turn) < 1.0 and abs(turn_one) > 10.0  # 0.01 and 23 degrees


@pytest.mark.parametrize("args, match", [((True, 0.018), "radius"), ((0.0025, 1e300), "spacing"),
                                         ((0.0025, 0.018, 20.0), "length")])
def test_two_rods_refuse_bools_and_absurd_sizes(args, match):
    with pytest.raises(ValueError, match=match):
        pushers.two_rods(*args)
