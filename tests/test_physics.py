"""The one pybullet world (workers/physics/physics.py): closed-form motion, the settings a world is
built with, and that no other module builds one."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest
import trimesh

from gpnet_datagen.workers.physics.physics import StaticBox, World, WorldSettings

PACKAGE = Path(__file__).resolve().parents[1]
STEP = 1.0 / 240.0
CUBE = np.asarray(trimesh.creation.box(extents=(0.05, 0.05, 0.05)).vertices, dtype=np.float64)


def at(x: float, y: float, z: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def test_a_free_fall_covers_half_g_t_squared_within_a_step():
    g, steps = 9.81, 120
    t = steps * STEP
    with World(WorldSettings(STEP, 50, gravity=(0.0, 0.0, -g))) as world:
        cube = world.add_convex([CUBE], 0.1, 0.5, linearDamping=0.0, angularDamping=0.0)
        world.place(cube, at(0.0, 0.0, 2.0))
        world.step(steps)
        drop = 2.0 - world.pose(cube)[2, 3]
        velocity = world.velocities([cube])[0]
    # semi-implicit Euler: the speed after n steps is exact, the distance g dt² n (n + 1) / 2
    assert velocity[0] == pytest.approx((0.0, 0.0, -g * t), abs=1e-9)
    assert abs(drop - g * t**2 / 2.0) <= g * t * STEP  # one step's travel at the end
    assert drop == pytest.approx(g * STEP**2 * steps * (steps + 1) / 2.0, rel=1e-9)


def test_a_box_dropped_on_the_support_rests_on_its_top():
    top, h = 0.2, 0.1
    table = StaticBox.table(top, (1.0, 1.0), 0.1, 1.0)
    with World(WorldSettings(STEP, 150, supports=(table,))) as world:
        cube = world.add_convex([CUBE], 0.1, 0.5, collisionMargin=1e-4)
        world.place(cube, at(0.03, -0.02, top + 0.025 + h))
        world.step(480)
        T = world.pose(cube)
        speed = np.linalg.norm(world.velocities([cube])[0], axis=1)
    assert T[2, 3] - 0.025 == pytest.approx(top, abs=1e-3)
    assert T[:2, 3] == pytest.approx((0.03, -0.02), abs=1e-3)  # straight down, no roll
    assert np.all(speed < 1e-2)


def test_a_world_has_the_settings_it_was_given():
    gravity = (0.5, -0.25, -3.0)
    with World(WorldSettings(1.0 / 100.0, 37, gravity=gravity)) as world:
        read = world.p.getPhysicsEngineParameters(physicsClientId=world.client)
        assert read["fixedTimeStep"] == 1.0 / 100.0
        assert read["numSolverIterations"] == 37
        g = (read["gravityAccelerationX"], read["gravityAccelerationY"])
        assert (*g, read["gravityAccelerationZ"]) == pytest.approx(gravity)
        world.reset(WorldSettings(STEP, 150))  # a reset world is built anew, as given
        read = world.p.getPhysicsEngineParameters(physicsClientId=world.client)
        assert (read["fixedTimeStep"], read["numSolverIterations"]) == (STEP, 150)
        assert read["gravityAccelerationZ"] == pytest.approx(-9.81)


def test_supports_stand_where_their_boxes_say_in_order_and_the_client_is_closed():
    unit = [StaticBox.between(np.array([-0.2, -0.5, 0.0]), np.array([0.2, 0.5, 0.7]), 1.0)]
    table = StaticBox.table(0.0, (2.0, 2.0), 0.1, 1.0)
    assert table == StaticBox.between(np.array([-1.0, -1.0, -0.1]), np.array([1.0, 1.0, 0.0]), 1.0)
    with (
        World(WorldSettings(STEP, 10, supports=(table, *unit))) as world,
        World(WorldSettings(STEP, 10)) as other,
    ):
        assert world.client != other.client  # each world its own client
        assert len(world.supports) == 2 and other.supports == ()
        p = world.p
        assert world.pose(world.supports[1])[:3, 3] == pytest.approx((0.0, 0.0, 0.35))
        low, high = p.getAABB(world.supports[0], physicsClientId=world.client)
        assert low[2] == pytest.approx(-0.1, abs=0.05) and high[2] == pytest.approx(0.0, abs=0.05)
        client = world.client
    assert not p.getConnectionInfo(physicsClientId=client)["isConnected"]
    assert world.client == -1


# What builds a world: only workers/physics/physics.py calls these. render/tinyrenderer.py
# connects its own client to rasterise visual shapes (no physics: no gravity, no steps); it is
# the renderer's.
_WORLD_CALLS = {"connect", "setGravity", "setTimeStep", "setPhysicsEngineParameter"}
_RENDERER = {"connect", "resetSimulation"}
_ALLOWED = {Path("workers/physics/physics.py"): _WORLD_CALLS | {"resetSimulation"}}
_ALLOWED[Path("render/tinyrenderer.py")] = _RENDERER


def test_no_module_but_physics_builds_a_pybullet_world():
    offenders = []
    for path in sorted(PACKAGE.rglob("*.py")):
        relative = path.relative_to(PACKAGE)
        if relative.parts[0] in ("tests", "benchmarks", "build", "examples") or any(
            part.startswith(".") for part in relative.parts
        ):
            continue
        allowed = _ALLOWED.get(relative, set())
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
                name = node.func.attr
                if name in (_WORLD_CALLS | {"resetSimulation"}) - allowed:
                    offenders.append(f"{relative}:{node.lineno} {name}")
                if name == "createMultiBody" and _static(node) and relative not in _ALLOWED:
                    offenders.append(f"{relative}:{node.lineno} a static body (a support)")
    assert not offenders, "build pybullet worlds with workers.physics.physics.World: " + ", ".join(
        offenders
    )


def _static(call: ast.Call) -> bool:
    """Whether a ``createMultiBody`` call makes a massless (static) body: a support or a wall."""
    mass = call.args[0] if call.args else None
    mass = next((k.value for k in call.keywords if k.arg == "baseMass"), mass)
    return mass is None or (isinstance(mass, ast.Constant) and mass.value == 0)
