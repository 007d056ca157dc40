"""pushrs.plan: pushes, goals, the CEM planner, the closed loop in MuJoCo, suites."""

import itertools
import json
import math

import numpy as np
import pytest

import pushrs
from pushrs import plan, shapes
from pushrs.geometry import proximity_query, quat_angle
from pushrs.plan import push, suites
from pushrs.sim import TrialConfig, World, settle_object


def _upright(shape, xy=(0.33, 0.0), yaw=0.0):
    q = np.array([math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)])
    pose, _ = settle_object(World(shapes.as_shape(shape)), xy, q, TrialConfig(settle_time=(0.5, 2)))
    return pose


@pytest.fixture(name="box_pose", scope="module")
def fixture_box_pose():
    return _upright("box")


@pytest.fixture(name="data", scope="module")
def fixture_data():
    return pushrs.sim.collect("box", 4, seed=3, workers=1, progress=False)


@pytest.fixture(name="model", scope="module")
def fixture_model(data):
    """A small real PushPredictor: 4 box trials, a cheap DE."""
    # search="de": the planner's own search is tested against it (planner-side Newton).
    return pushrs.PushPredictor(popsize=12, max_generations=8, search="de").fit(data)


class BatchedPredictor(pushrs.PushPredictor):
    """PushPredictor with the batched API of issue 10, as a loop over its own rollouts."""

    calls = 0

    def predict_trajectories(self, shape, initial_poses, finger_poses, *, seed=None):
        type(self).calls += 1
        return np.stack([self.predict_trajectory(shape, b, f, seed=seed)
                         for b, f in zip(initial_poses, finger_poses)])


# ---------------------------------------------------------------------------- pushes


def test_push_path_meets_the_outline_along_the_normal(box_pose):
    shape = shapes.preset("box")
    # angle pi: the -x face of the box (half width 8 cm), its normal -x; straight in: along +x.
    p = plan.Push(angle=math.pi, direction=0.0, length=0.1, speed=0.1, height=0.5)
    path = p.to_finger_path(shape, box_pose, 0.1)
    assert path.shape == (p.n_steps(0.1), 7)
    r = push.FINGER_RADIUS
    contact_x = box_pose[0] - 0.08 - r
    np.testing.assert_allclose(path[0, :3], [contact_x - push.APPROACH, 0, path[0, 2]], atol=1e-3)
    np.testing.assert_allclose(path[-1, :3], [contact_x + 0.1, 0, path[0, 2]], atol=1e-3)
    lo, hi = push.height_range(shape, box_pose)
    assert path[0, 2] == pytest.approx(lo + 0.5 * (hi - lo))
    # The finger at rest at the start (t = 0) and at the end (the settling rest).
    np.testing.assert_allclose(path[-1], path[-2])
    # The start is clear of the object by the approach; the path passes the contact point.
    prox = proximity_query(shape, r)
    assert prox.query(path[0], box_pose).distance[0] == pytest.approx(push.APPROACH, abs=1e-3)
    # Turned 30 degrees from the normal, counter-clockwise: heading +30 degrees.
    p30 = plan.Push(angle=math.pi, direction=math.radians(30), length=0.1, speed=0.1)
    q = p30.to_finger_path(shape, box_pose, 0.1)
    d = q[-1, :2] - q[0, :2]
    assert math.degrees(math.atan2(d[1], d[0])) == pytest.approx(30.0, abs=0.5)


def test_push_follows_the_object_heading(box_pose):
    shape = shapes.preset("box")
    turned = _upright("box", yaw=math.pi / 2)
    p = plan.Push(angle=math.pi, length=0.05)
    a = p.to_finger_path(shape, box_pose)
    b = p.to_finger_path(shape, turned)
    # Turned by 90 degrees, the -x face faces -y: the push goes along +y.
    d = b[-1, :2] - b[0, :2]
    assert math.degrees(math.atan2(d[1], d[0])) == pytest.approx(90.0, abs=0.5)
    assert np.linalg.norm(a[-1, :2] - a[0, :2]) == pytest.approx(push.APPROACH + 0.05, abs=1e-6)


def test_finger_orientation_is_the_arms():
    world = World(shapes.preset("box"))
    pts = np.array([[0.25, 0.05, 0.03], [0.4, -0.12, 0.06]])
    for pt, q in zip(pts, push.finger_orientation(pts)):
        qj, res = world.solve_ik(pt)
        assert res < 1e-4
        world.set_arm(qj)
        assert math.degrees(quat_angle(world.fingertip_pose()[3:], q)) < 1.0


def test_push_bad_input():
    with pytest.raises(ValueError, match="length"):
        plan.Push(0.0, length=-0.1)
    with pytest.raises(ValueError, match="speed"):
        plan.Push(0.0, speed=0.0)
    with pytest.raises(ValueError, match="height"):
        plan.Push(0.0, height=1.5)
    with pytest.raises(ValueError, match="direction"):
        plan.Push(0.0, direction=2.0)
    with pytest.raises(ValueError, match="angle"):
        plan.Push(float("nan"))
    with pytest.raises(ValueError, match="dt"):
        plan.Push(0.0).to_finger_path("box", np.r_[0.33, 0, 0.06, 1, 0, 0, 0], dt=0)


# ---------------------------------------------------------------------------- goals


def test_planar_goal_errors_wrap_yaw(box_pose):
    g = plan.PlanarGoal(0.35, 0.0, math.radians(175))
    pose = box_pose.copy()
    pose[:2] = (0.36, 0.0)
    yaw = math.radians(-175)
    pose[3:] = (math.cos(yaw / 2), 0, 0, math.sin(yaw / 2))
    e = g.error(pose)
    assert e["translation"] == pytest.approx(0.01)
    assert math.degrees(e["rotation"]) == pytest.approx(10.0)
    assert g.reached(pose)
    assert g.cost(pose)[0] == pytest.approx(0.01 / 0.02 + math.radians(10) / math.radians(15))
    pose[0] = 0.40
    assert not g.reached(pose)


def test_pose_face_region_goals(box_pose):
    pose = box_pose.copy()
    assert plan.PoseGoal(tuple(pose)).reached(pose)
    tilted = pose.copy()
    a = math.radians(30)
    tilted[3:] = (math.cos(a / 2), math.sin(a / 2), 0, 0)
    assert math.degrees(plan.PoseGoal(tuple(pose)).error(tilted)["rotation"]) == pytest.approx(30)
    # Upright, the object's -z points down; its +x does not.
    assert plan.FaceGoal((0, 0, -1)).reached(pose)
    assert not plan.FaceGoal((1, 0, 0)).reached(pose)
    assert math.degrees(plan.FaceGoal((1, 0, 0)).error(pose)["rotation"]) == pytest.approx(90)
    r = plan.RegionGoal((0.3, -0.05), (0.4, 0.05))
    assert r.reached(pose)
    outside = pose.copy()
    outside[:2] = (0.45, 0.0)
    assert r.error(outside)["translation"] == pytest.approx(0.05)
    assert r.cost(outside)[0] > r.cost(pose)[0]


def test_goal_bad_input():
    box = shapes.preset("box")
    with pytest.raises(ValueError, match="off the table"):
        plan.PlanarGoal(2.0, 0.0, 0.0).check(box)
    with pytest.raises(ValueError, match="out of its reach"):
        plan.PlanarGoal(0.8, 0.0, 0.0).check(box)
    with pytest.raises(ValueError, match="out of its reach"):
        plan.PlanarGoal(0.05, 0.0, 0.0).check(box)
    with pytest.raises(ValueError, match="out of the arm's reach"):
        plan.RegionGoal((0.9, 0.9), (1.0, 1.0)).check(box)
    with pytest.raises(ValueError, match="goal"):
        plan.as_goal([0.3, 0.0])
    with pytest.raises(ValueError, match="goal"):
        plan.as_goal("somewhere")
    with pytest.raises(ValueError, match="goal"):
        plan.PlanarGoal(0.3, float("nan"), 0.0)
    with pytest.raises(ValueError, match="tolerance"):
        plan.PlanarGoal(0.3, 0.0, 0.0, tolerance=0)
    with pytest.raises(ValueError, match="unit quaternion"):
        plan.PoseGoal((0.3, 0, 0.06, 2, 0, 0, 0))
    with pytest.raises(ValueError, match="hi"):
        plan.RegionGoal((0.4, 0), (0.3, 0.1))
    g = plan.PlanarGoal(0.3, 0.1, 0.5)
    assert plan.goal_from_dict(json.loads(json.dumps(g.to_dict()))) == g
    assert isinstance(plan.as_goal((0.3, 0.1, 0.5)), plan.PlanarGoal)


# ---------------------------------------------------------------------------- planner


def test_planner_is_deterministic_and_cem_improves(model, box_pose):
    goal = plan.PlanarGoal(box_pose[0] + 0.08, 0.02, float(plan.yaw_of(box_pose)))
    kw = {"motion_weight": 0.0, "cost": "sum", "early_stop": None, "rotation_weight": 1.0}
    a = plan.Planner(model, "box", samples=8, iterations=3, seed=5, **kw).plan(box_pose, goal)
    b = plan.Planner(model, "box", samples=8, iterations=3, seed=5, **kw).plan(box_pose, goal)
    one = plan.Planner(model, "box", samples=8, iterations=1, seed=5, **kw).plan(box_pose, goal)
    assert a.pushes == b.pushes and a.cost == b.cost
    assert a.cost <= one.cost < plan.planner.INVALID_COST
    # The plan's cost is the goal's cost of its own predicted final pose.
    assert a.cost == pytest.approx(goal.cost(a.predicted[-1][-1])[0])
    assert a.predicted[0].shape == a.finger_paths[0].shape
    assert a.rollouts > 8


def test_planner_rollout_seeds_average_the_cost(model, box_pose):
    goal = plan.PlanarGoal(box_pose[0] + 0.08, 0.02, float(plan.yaw_of(box_pose)))
    kw = {"samples": 4, "iterations": 1, "seed": 3, "motion_weight": 0.0}
    one = plan.Planner(model, "box", **kw).plan(box_pose, goal)
    two = plan.Planner(model, "box", rollout_seeds=2, **kw).plan(box_pose, goal)
    again = plan.Planner(model, "box", rollout_seeds=2, **kw).plan(box_pose, goal)
    assert two.pushes == again.pushes and two.cost == again.cost
    # The same candidates, each rolled out twice: its cost is the mean over both seeds.
    assert two.rollouts == 2 * one.rollouts
    p = plan.Planner(model, "box", rollout_seeds=2, **kw)
    seed = int(p.rng.integers(2**31))
    extra = int(np.random.SeedSequence(seed).generate_state(1)[0]) % 2**31
    x = two.pushes[0].to_vector()[None, None]
    mean = 0.5 * (p.rollout(box_pose, x, seed, goal)[0] + p.rollout(box_pose, x, extra, goal)[0])
    assert two.cost == pytest.approx(float(mean[0]))
    # With the default rotation_weight (2) the heading counts twice the goal's own weight, and
    # the default cost ("max") is the larger weighted error plus a tenth of their sum.
    d = plan.Planner(model, "box", seed=5, motion_weight=0.0).plan(box_pose, goal)
    dt, dr = goal.errors(d.predicted[-1][-1])
    a, b = goal.weights[0] * dt[0], 2.0 * goal.weights[1] * dr[0]
    assert d.cost == pytest.approx(max(a, b) + 0.1 * (a + b))
    s = plan.Planner(model, "box", seed=5, motion_weight=0.0, cost="sum").plan(box_pose, goal)
    dt, dr = goal.errors(s.predicted[-1][-1])
    assert s.cost == pytest.approx(goal.weights[0] * dt[0] + 2.0 * goal.weights[1] * dr[0])


def test_planner_horizon_two(model, box_pose):
    goal = plan.PlanarGoal(box_pose[0] + 0.1, 0.0, float(plan.yaw_of(box_pose)))
    p = plan.Planner(model, "box", horizon=2, samples=6, iterations=1, seed=1).plan(box_pose, goal)
    assert len(p.pushes) == 2 and len(p.predicted) == 2
    # The second push starts from the pose the first is predicted to leave.
    np.testing.assert_allclose(p.predicted[1][0], p.predicted[0][-1])


class LoopOnly:
    """A model with predict_trajectory only (the planner's loop path)."""

    def __init__(self, model):
        self.model = model

    def predict_trajectory(self, shape, initial_object_pose, finger_pose, *, seed=None):
        return self.model.predict_trajectory(shape, initial_object_pose, finger_pose, seed=seed)


def test_planner_uses_batched_rollouts_with_the_same_result(data, model, box_pose):
    batched = BatchedPredictor(popsize=12, max_generations=8, search="de").fit(data)
    goal = plan.PlanarGoal(box_pose[0] + 0.08, 0.0, float(plan.yaw_of(box_pose)))
    # search="de", the models' own: LoopOnly has no search to set.
    kw = {"samples": 6, "iterations": 2, "seed": 2, "search": "de", "early_stop": None}
    loop = plan.Planner(LoopOnly(model), "box", **kw)
    bat = plan.Planner(batched, "box", **kw)
    real = plan.Planner(model, "box", **kw)  # predict_trajectories with per-trial seeds
    assert not loop.batched and bat.batched and real.batched
    BatchedPredictor.calls = 0
    a, b, c = loop.plan(box_pose, goal), bat.plan(box_pose, goal), real.plan(box_pose, goal)
    assert BatchedPredictor.calls == 2  # one call per CEM round
    assert a.pushes == b.pushes == c.pushes and a.cost == b.cost == c.cost


def test_planner_search_is_planner_side(model, box_pose):
    p = plan.Planner(model, "box", samples=4, iterations=1, search="newton")
    assert p.model.config.search == "newton" and model.config.search == "de"
    assert p.model.n_samples == model.n_samples
    assert plan.Planner(model, "box", search=None).model is model
    assert plan.Planner(LoopOnly(model), "box", search="newton").model.model is model
    goal = plan.PlanarGoal(box_pose[0] + 0.08, 0.0, float(plan.yaw_of(box_pose)))
    assert p.plan(box_pose, goal).cost < plan.planner.INVALID_COST


def test_planner_config_is_shared_and_checked(model, box_pose):
    cfg = plan.PlannerConfig(samples=6, iterations=2, seed=4, cost="sum")
    by_config = plan.Planner(model, "box", cfg)
    by_keywords = plan.Planner(model, "box", samples=6, iterations=2, seed=4, cost="sum")
    assert by_config.config == by_keywords.config == cfg
    assert (by_config.samples, by_config.iterations, by_config.cost) == (6, 2, "sum")
    assert by_config.horizon == 1 and by_config.n_elite == 2
    goal = plan.PlanarGoal(box_pose[0] + 0.08, 0.0, float(plan.yaw_of(box_pose)))
    a, b = by_config.plan(box_pose, goal), by_keywords.plan(box_pose, goal)
    assert a.pushes == b.pushes and a.cost == b.cost < plan.planner.INVALID_COST
    # Keywords apply over a config; the config itself is left alone.
    over = plan.Planner(model, "box", cfg, samples=8)
    assert over.samples == 8 and cfg.samples == 6 and over.config == cfg.replace(samples=8)
    # RandomPlanner takes the same settings and uses dt, finger_radius and seed.
    r = plan.RandomPlanner("box", cfg, dt=0.05)
    assert (r.dt, r.finger_radius, r.horizon) == (0.05, cfg.finger_radius, 1)
    s = plan.RandomPlanner("box", seed=4, dt=0.05).plan(box_pose, goal)
    assert s.pushes == r.plan(box_pose, goal).pushes
    # Checked when built, the same for both planners; the retired switches are unknown.
    with pytest.raises(ValueError, match="samples"):
        plan.PlannerConfig(samples=0)
    with pytest.raises(ValueError, match="cost"):
        plan.RandomPlanner("box", cost="min")
    for retired in ("warm_start", "init", "contact_constraint"):
        with pytest.raises(TypeError, match=retired):
            plan.Planner(model, "box", **{retired: None})
    with pytest.raises(ValueError, match="config"):
        plan.Planner(model, "box", {"samples": 6})
    with pytest.raises(AttributeError, match="nope"):
        _ = by_config.nope


def test_length_groups_cover_every_candidate_once():
    lengths = [30, 12, 12, 40, 13, 29, 41, 12, 31]
    groups = plan.planner._length_groups(lengths)
    assert sorted(i for g in groups for i in g) == list(range(len(lengths)))
    assert 1 < len(groups) <= 3 and all(len(g) >= 2 for g in groups)
    # Sorted by length: no group's longest exceeds the next group's shortest.
    for g, h in itertools.pairwise(groups):
        assert max(lengths[i] for i in g) <= min(lengths[i] for i in h)
    assert plan.planner._length_groups([5, 5, 5]) == [[0, 1, 2]]


def test_pushes_shrink_as_the_goal_nears(model, box_pose):
    near = plan.PlanarGoal(box_pose[0] + 0.02, 0.0, float(plan.yaw_of(box_pose)))
    p = plan.Planner(model, "box", samples=8, iterations=2, seed=1, length_scale=1.0,
                     length_margin=0.01)
    assert p._length_bound(box_pose, near) == pytest.approx(0.03, abs=1e-3)
    assert p.plan(box_pose, near).pushes[0].length <= 0.03 + 1e-9
    # A turn left to make needs a push as long as the arc the box's ends travel (8 cm x angle).
    turn = plan.PlanarGoal(box_pose[0] + 0.02, 0.0, float(plan.yaw_of(box_pose)) + 0.5)
    assert p._length_bound(box_pose, turn) == pytest.approx(0.03, abs=1e-3)
    t = plan.Planner(model, "box", length_scale=1.0, length_margin=0.01, length_turn=True)
    assert t._length_bound(box_pose, turn) == pytest.approx(0.03 + 0.08 * 0.5, abs=1e-3)
    far = plan.PlanarGoal(box_pose[0] + 0.15, 0.0, 0.0)
    assert p._length_bound(box_pose, far) == push.BOUNDS["length"][1]
    assert plan.Planner(model, "box", length_scale=None)._length_bound(box_pose, near) == \
        push.BOUNDS["length"][1]


def test_planner_costs(model, box_pose):
    goal = plan.PlanarGoal(0.4, 0.0, 0.0)
    poses = np.tile(box_pose, (2, 1))
    poses[:, 0] = 0.4 + np.array([0.01, 0.03])
    poses[:, 3:] = [1, 0, 0, 0]
    s = plan.Planner(model, "box", cost="sum")._goal_cost(goal, poses)
    m = plan.Planner(model, "box", cost="max")._goal_cost(goal, poses)
    np.testing.assert_allclose(s, goal.cost(poses))
    np.testing.assert_allclose(m, [0.5 + 0.05, 1.5 + 0.15])
    # rotation_weight scales the heading's part only.
    turned = poses.copy()
    turned[:, 3:] = [math.cos(0.1), 0, 0, math.sin(0.1)]  # 0.2 rad off the goal's heading
    w = goal.weights
    r = plan.Planner(model, "box", rotation_weight=3.0, cost="sum")._goal_cost(goal, turned)
    np.testing.assert_allclose(r, w[0] * np.array([0.01, 0.03]) + 3.0 * w[1] * 0.2)
    np.testing.assert_allclose(plan.Planner(model, "box", rotation_weight=1.0, cost="sum")
                               ._goal_cost(goal, turned), goal.cost(turned))
    # The motion term: of two pushes, the one predicted to move the object more costs more.
    p = plan.Planner(model, "box", samples=2, iterations=1, motion_weight=1.0, cost="sum")
    q = plan.Planner(model, "box", samples=2, iterations=1, motion_weight=0.0, cost="sum")
    x = np.array([[[math.pi, 0.0, 0.05, 0.1, 0.5]], [[math.pi, 0.0, 0.12, 0.1, 0.5]]])
    cp = p.rollout(box_pose, x, 0, goal)[0]
    cq = q.rollout(box_pose, x, 0, goal)[0]
    assert np.all(cp > cq)


def test_planner_bad_input(model, box_pose):
    with pytest.raises(TypeError, match="model"):
        plan.Planner(object(), "box")
    with pytest.raises(ValueError, match="samples"):
        plan.Planner(model, "box", samples=0)
    for name, bad in (("rollout_settle", 0.9), ("rollout_settle", -1.0), ("length_scale", 0.0),
                      ("early_stop", float("nan")), ("motion_weight", -1.0), ("cost", "min"),
                      ("threads", 0), ("length_margin", float("inf")), ("length_turn", 1),
                      ("rotation_weight", -0.5), ("rotation_weight", float("nan")),
                      ("rollout_seeds", 0), ("rollout_seeds", 1.5)):
        with pytest.raises(ValueError, match=name):
            plan.Planner(model, "box", **{name: bad})
    with pytest.raises(ValueError, match="search"):
        plan.Planner(model, "box", search="sgd")
    p = plan.Planner(model, "box", samples=2, iterations=1)
    with pytest.raises(ValueError, match="object_pose"):
        p.plan(box_pose[:3], (0.4, 0.0, 0.0))
    with pytest.raises(ValueError, match="off the table"):
        p.plan(box_pose, (3.0, 0.0, 0.0))


# ---------------------------------------------------------------------------- closed loop


@pytest.mark.slow
def test_run_is_deterministic_and_reports_the_best_pose(model, box_pose):
    goal = plan.PlanarGoal(box_pose[0] + 0.12, 0.05, float(plan.yaw_of(box_pose)) + 0.3)
    kw = {"max_pushes": 2, "seed": 4, "samples": 6, "iterations": 2}
    a = plan.run("box", model, box_pose, goal, **kw)
    b = plan.run("box", model, box_pose, goal, **kw)
    assert a.n_pushes == 2 and a.pushes == b.pushes
    np.testing.assert_array_equal(a.object_pose, b.object_pose)
    # Each executed push starts where the last one left the object, which moved.
    np.testing.assert_allclose(a.trials[1].object_pose[0], a.trials[0].object_pose[-1])
    assert np.linalg.norm(a.final_pose[:2] - box_pose[:2]) > 0.01
    start_cost = goal.cost(box_pose)[0]
    assert goal.cost(a.best_pose)[0] <= start_cost
    assert a.success == goal.reached(a.final_pose)
    assert a.final_error == goal.error(a.final_pose)
    json.dumps(a.to_dict())


def test_run_adapt_learns_online_and_leaves_the_model_alone(monkeypatch, data, model, box_pose):
    n0 = model.n_samples
    seen = []
    set_model = plan.Planner.set_model

    def spy(self, m):
        seen.append(m.n_samples)
        set_model(self, m)

    monkeypatch.setattr(plan.Planner, "set_model", spy)
    goal = plan.PlanarGoal(box_pose[0] + 0.12, 0.05, float(plan.yaw_of(box_pose)))
    r = plan.run("box", model, box_pose, goal, max_pushes=2, seed=1, samples=4, iterations=1,
                 adapt=data)
    assert model.n_samples == n0
    # The planner starts with the model, then gets one refitted on the trials and each push.
    assert seen[0] == n0 and len(seen) == 1 + r.n_pushes
    steps = [t.n_steps - 1 for t in r.trials]
    assert seen[1:] == [n0 + sum(steps[: k + 1]) for k in range(r.n_pushes)]


def test_run_bad_input_fails_before_simulating(monkeypatch, model, box_pose):
    def no_sim(*args, **kwargs):
        raise AssertionError("simulated despite bad input")

    monkeypatch.setattr(plan.loop, "simulate_push", no_sim)
    with pytest.raises(ValueError, match="off the table"):
        plan.run("box", model, box_pose, (0.3, 2.0, 0.0), max_pushes=2)
    with pytest.raises(ValueError, match="out of its reach"):
        plan.run("box", model, box_pose, (0.7, 0.0, 0.0), max_pushes=2)
    with pytest.raises(ValueError, match="goal"):
        plan.run("box", model, box_pose, [0.3, 0.1], max_pushes=2)
    with pytest.raises(ValueError, match="max_pushes"):
        plan.run("box", model, box_pose, (0.4, 0.0, 0.0), max_pushes=0)
    with pytest.raises(ValueError, match="start_pose"):
        plan.run("box", model, np.r_[1.0, 0, 0.06, 1, 0, 0, 0], (0.4, 0.0, 0.0))
    with pytest.raises(ValueError, match="model"):
        plan.run("box", "oracle", box_pose, (0.4, 0.0, 0.0))
    with pytest.raises(ValueError, match="adapt"):
        plan.run("box", "random", box_pose, (0.4, 0.0, 0.0), adapt=[])
    with pytest.raises(ValueError, match="adapt"):
        plan.run("box", model, box_pose, (0.4, 0.0, 0.0), adapt=[])


def test_random_pushes_never_reaching_return_the_best_pose(box_pose):
    # A far goal and one random push: not reached; the best pose is the closest seen.
    goal = plan.PlanarGoal(0.25, 0.2, 0.0)
    r = plan.run("box", "random", box_pose, goal, max_pushes=1, seed=0)
    assert not r.success and r.n_pushes == 1 and r.plans[0].predicted == []
    costs = [goal.cost(box_pose)[0], goal.cost(r.final_pose)[0]]
    assert goal.cost(r.best_pose)[0] == pytest.approx(min(costs))
    assert r.best_error == goal.error(r.best_pose)


# ---------------------------------------------------------------------------- suites


def test_suites_are_seeded_prefix_stable_and_valid():
    for name, (learned, names, kind, max_pushes) in suites.SUITES.items():
        tasks = plan.suite(name, 3, seed=0)
        assert [t.index for t in tasks] == [0, 1, 2]
        assert plan.suite(name, 2, seed=0) == tasks[:2]
        assert all(t.shape in names and t.max_pushes == max_pushes for t in tasks)
        for t in tasks:
            start = np.asarray(t.start_pose)
            t.goal.check(shapes.preset(t.shape))
            assert not t.goal.reached(start)
            if kind == "planar":
                d = math.hypot(t.goal.x - start[0], t.goal.y - start[1])
                assert 0.10 <= d <= 0.20
                assert t.goal.tolerance == 0.02
                assert math.degrees(t.goal.yaw_tolerance) == pytest.approx(15)
            assert suites.Task.from_dict(json.loads(json.dumps(t.to_dict()))) == t
    assert plan.suite("box-planar", 2, seed=1) != plan.suite("box-planar", 2, seed=0)
    with pytest.raises(ValueError, match="name"):
        plan.suite("box-3d", 2)
    with pytest.raises(ValueError, match="n"):
        plan.suite("box-planar", 0)
    assert {t.shape for t in plan.suite("novel-planar", 2)} == {"box-widened-30",
                                                                     "box-narrowed-40"}


@pytest.mark.slow
def test_run_suite_resumes_from_its_file(tmp_path):
    path = tmp_path / "rows.json"
    first = suites.run_suite("box-planar", "random", model_name="random", n=1, seed=0,
                                 results=path)
    assert len(first) == 1 and 1 <= first[0]["pushes"] <= 8
    again = suites.run_suite("box-planar", "random", model_name="random", n=2, seed=0,
                                 results=path)
    assert len(again) == 2
    assert again[0] == first[0]  # kept, not rerun (its wall time is the first run's)
    assert len(json.loads(path.read_text())["rows"]) == 2
    (row,) = [r for r in suites.summarise(again) if r["model"] == "random"]
    assert row["tasks"] == 2
    assert row["success_rate"] == np.mean([r["success"] for r in again])


# ---------------------------------------------------------------------------- other models


def test_the_oracle_predicts_the_executed_push(data, box_pose):
    """MuJoCo with the true physics behind the planner: its prediction of the push it chose is
    what the closed loop then executes (the path, its timing and the finger's orientation agree
    between planning and execution)."""
    from pushrs.baselines import FollowPredictor, PhysicsPredictor

    goal = plan.PlanarGoal(box_pose[0] + 0.06, 0.0, float(plan.yaw_of(box_pose)))
    oracle = PhysicsPredictor().fit(data)
    # Its batched replays are not padding-invariant (causal_rollouts False): one candidate at a
    # time, as before PhysicsPredictor.predict_trajectories existed.
    assert not plan.Planner(oracle, "box").batched
    r = plan.run("box", oracle, box_pose, goal, max_pushes=1, seed=0, samples=6, iterations=1)
    predicted = r.plans[0].predicted[0][-1]
    assert np.linalg.norm(predicted[:2] - r.final_pose[:2]) < 0.005
    assert np.linalg.norm(r.final_pose[:2] - box_pose[:2]) > 0.01
    follow = plan.Planner(FollowPredictor().fit(data), "box", samples=6, iterations=2, seed=0)
    p = follow.plan(box_pose, goal)
    assert p.cost < plan.planner.INVALID_COST and len(p.predicted[0]) == len(p.finger_paths[0])


def test_build_model_names():
    assert suites.build_model("random", "box") == "random"
    with pytest.raises(ValueError, match="name"):
        suites.build_model("oracle-x3", "box")
    with pytest.raises(ValueError, match="bandwidth"):
        suites.build_model("learnt", "box", bandwidth="widest")


def test_build_model_bandwidth_names_its_cache(tmp_path, data):
    data.save(tmp_path / "box-100-1001-mixed.data.npz")  # the learning trials, shared
    m = suites.build_model("learnt", "box", cache_dir=tmp_path, bandwidth="scott")
    assert m.config.bandwidth == "scott"
    assert (tmp_path / "box-100-1001-mixed-scott.model.npz").exists()
    assert not (tmp_path / "box-100-1001-mixed.model.npz").exists()
    again = suites.build_model("learnt", "box", cache_dir=tmp_path, bandwidth="scott")
    assert again.config.bandwidth == "scott" and again.n_samples == m.n_samples
