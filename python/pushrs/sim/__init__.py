"""The MuJoCo push world: a 5-DOF arm with a sphere-tipped finger pushing one object on a table.

- `World`, `world_xml`: the scene (docs/world.md).
- `PhysicsParams`: masses, friction, timestep, solver, servo gains.
- `TrialConfig`, `run_trial`, `simulate_push`, `FingerPath`: random and given pushes.
- `collect`: many random trials in parallel processes, as a `pushrs.Dataset`.
- `render_scene`: offscreen pictures of the world (set MUJOCO_GL=osmesa without a display).
"""

from pushrs.sim.collect import collect, trial_seeds
from pushrs.sim.params import PhysicsParams
from pushrs.sim.render import render_scene, save_png
from pushrs.sim.trials import FingerPath, TrialConfig, run_trial, settle_object, simulate_push
from pushrs.sim.world import World, world_xml

__all__ = [
    "FingerPath",
    "PhysicsParams",
    "TrialConfig",
    "World",
    "collect",
    "render_scene",
    "run_trial",
    "save_png",
    "settle_object",
    "simulate_push",
    "trial_seeds",
    "world_xml",
]
