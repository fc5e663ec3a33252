"""The pybullet world of the cell: floor, table and painted areas, the cubes and release slots
(with who holds or has reserved what), the robot's body and the human's bodies, all built from
sim/cell.yaml. Bodies are placed here; where they go is decided by sim/motion.py."""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass

import numpy as np

from ._pybullet import connect, p, quiet
from .config import CellConfig, Grid
from .errors import NoFreeSlotError, RenderUnavailableError
from .human import BodyPose, HumanKinematics
from .robot import RobotKinematics, joint_indices
from .robot_urdf import build_urdf

_UPRIGHT = (0.0, 0.0, 0.0, 1.0)
_PARKED = (0.0, 0.0, -5.0)  # under the floor until first posed


@dataclass
class Cube:
    id: str
    color: str
    home: tuple[float, float, float]
    body: int
    where: str = "table"  # table | held | placed
    holder: str | None = None
    slot: str | None = None  # release slot when placed
    reserved_by: str | None = None


@dataclass
class Slot:
    id: str
    agent: str
    pos: tuple[float, float, float]
    occupant: str | None = None
    reserved_by: str | None = None


def quat_z_to(v: np.ndarray) -> tuple[float, float, float, float]:
    """Quaternion rotating +z onto the direction of v (capsules are built along z)."""
    n = math.sqrt(float(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]))
    if n < 1e-12:
        return _UPRIGHT
    x, y, z = float(v[0]) / n, float(v[1]) / n, float(v[2]) / n
    if z < -0.999999:
        return (1.0, 0.0, 0.0, 0.0)
    # half-way quaternion between z and v: (z x v, 1 + z.v), normalised
    qx, qy, qz, qw = -y, x, 0.0, 1.0 + z
    m = math.sqrt(qx * qx + qy * qy + qw * qw)
    return (qx / m, qy / m, qz / m, qw / m)


class Shapes:
    """Static multibodies (mass 0) in one client; `collision=False` makes a body drawn only."""

    def __init__(self, client: int):
        self.c = {"physicsClientId": client}

    def box(self, half, pos, rgba, collision: bool = True) -> int:
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=rgba, **self.c)
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, **self.c) if collision else -1
        return p.createMultiBody(0, col, vis, basePosition=pos, baseOrientation=_UPRIGHT, **self.c)

    def capsule(self, radius, length, rgba, collision: bool = True, visual_box=None) -> int:
        # Drawn as a cylinder (or a box): TinyRenderer tessellates capsules coarsely. The collision
        # shape, the one the safety monitor measures, stays a capsule.
        if visual_box is not None:
            vis = p.createVisualShape(p.GEOM_BOX, halfExtents=visual_box, rgbaColor=rgba, **self.c)
        else:
            vis = p.createVisualShape(p.GEOM_CYLINDER, radius=radius, length=length, rgbaColor=rgba, **self.c)
        col = p.createCollisionShape(p.GEOM_CAPSULE, radius=radius, height=length, **self.c) if collision else -1
        return p.createMultiBody(0, col, vis, basePosition=_PARKED, **self.c)

    def sphere(self, radius, rgba, collision: bool = True) -> int:
        vis = p.createVisualShape(p.GEOM_SPHERE, radius=radius, rgbaColor=rgba, **self.c)
        col = p.createCollisionShape(p.GEOM_SPHERE, radius=radius, **self.c) if collision else -1
        return p.createMultiBody(0, col, vis, basePosition=_PARKED, **self.c)

    def move(self, body: int, pos, orn=_UPRIGHT) -> None:
        p.resetBasePositionAndOrientation(body, pos, orn, **self.c)

    def position(self, body: int) -> list[float]:
        return [float(v) for v in p.getBasePositionAndOrientation(body, **self.c)[0]]


def build_fixtures(shapes: Shapes, cfg: CellConfig) -> int:
    """Floor, table (the one fixture with collision geometry, returned) and its legs, and the
    shared area painted on the top."""
    look = cfg.appearance
    tx, ty = cfg.table.center
    lx, ly = cfg.table.size
    top, th = cfg.table.height, cfg.table.thickness
    fl = look.floor
    shapes.box((fl.size[0] / 2, fl.size[1] / 2, fl.thickness / 2), (tx, ty, -fl.thickness / 2), fl.color,
               collision=False)
    table = shapes.box((lx / 2, ly / 2, th / 2), (tx, ty, top - th / 2), look.table_color)
    legs = look.table_legs
    for sx in (-1, 1):
        for sy in (-1, 1):
            shapes.box((legs.width / 2, legs.width / 2, (top - th) / 2),
                       (tx + sx * (lx / 2 - legs.inset), ty + sy * (ly / 2 - legs.inset), (top - th) / 2),
                       legs.color, collision=False)
    sa, paint = cfg.shared_area, look.paint
    shapes.box((sa.size[0] / 2, sa.size[1] / 2, paint.thickness / 2),
               (sa.center[0], sa.center[1], top + paint.shared_lift), look.area_colors.shared, collision=False)
    return table


class Stock:
    """The cubes on the table and the agents' release slots: where each cube is, who holds it, and
    the reservations that keep two agents from taking the same cube or slot."""

    def __init__(self, shapes: Shapes, cfg: CellConfig):
        self.shapes = shapes
        look, top, s = cfg.appearance, cfg.table.height, cfg.cube_size
        self.colors = tuple(name for name, _ in look.cube_colors)
        roles = {cfg.robot.name: look.area_colors.robot, cfg.human.name: look.area_colors.human}
        self.slots: dict[str, list[Slot]] = {}
        for agent, grid in cfg.release_areas.items():
            self._paint(grid, top + look.paint.release_lift, look.paint, roles.get(agent, look.area_colors.other))
            self.slots[agent] = [Slot(f"{agent}_release_{i + 1}", agent, (float(x), float(y), top + s / 2))
                                 for i, (x, y) in enumerate(grid.slots_xy())]
        self.cubes: dict[str, Cube] = {}
        for color, grid in cfg.cubes:
            for i, (x, y) in enumerate(grid.slots_xy()):
                home = (float(x), float(y), top + s / 2)
                body = shapes.box((s / 2, s / 2, s / 2), home, getattr(look.cube_colors, color))
                self.cubes[f"{color}_{i + 1}"] = Cube(f"{color}_{i + 1}", color, home, body)

    def _paint(self, grid: Grid, z: float, paint, rgba) -> None:
        xy = np.array(grid.slots_xy())
        lo, hi = xy.min(axis=0) - paint.release_margin, xy.max(axis=0) + paint.release_margin
        self.shapes.box(((hi[0] - lo[0]) / 2, (hi[1] - lo[1]) / 2, paint.thickness / 2),
                        ((hi[0] + lo[0]) / 2, (hi[1] + lo[1]) / 2, z), rgba, collision=False)

    def reset(self) -> None:
        """Every cube back on its table slot, every release slot empty."""
        for cube in self.cubes.values():
            cube.where, cube.holder, cube.slot, cube.reserved_by = "table", None, None, None
            self.shapes.move(cube.body, cube.home)
        for slots in self.slots.values():
            for slot in slots:
                slot.occupant = slot.reserved_by = None

    def nearest_cube(self, agent: str, color: str, here: np.ndarray) -> Cube:
        free = [c for c in self.cubes.values() if c.color == color and c.where == "table" and c.reserved_by is None]
        if not free:
            raise NoFreeSlotError(f"no free {color} cube left on the table for {agent}")
        return min(free, key=lambda c: (float(np.linalg.norm(np.asarray(c.home) - here)), c.id))

    def nearest_slot(self, agent: str, here: np.ndarray) -> Slot:
        free = [s for s in self.slots[agent] if s.occupant is None and s.reserved_by is None]
        if not free:
            raise NoFreeSlotError(f"the release area of {agent} is full")
        return min(free, key=lambda s: (float(np.linalg.norm(np.asarray(s.pos) - here)), s.id))

    def release_unused(self, agent: str, cube: str | None, slot: str | None) -> None:
        """Free the reservations a task made and did not use."""
        if cube is not None and self.cubes[cube].reserved_by == agent:
            self.cubes[cube].reserved_by = None
        if slot is not None:
            for s in self.slots[agent]:
                if s.id == slot and s.reserved_by == agent:
                    s.reserved_by = None

    def snapshot(self) -> dict:
        cubes = {c.id: {"color": c.color, "where": c.where, "holder": c.holder, "slot": c.slot,
                        "reserved_by": c.reserved_by, "position": self.shapes.position(c.body)}
                 for c in self.cubes.values()}
        return {
            "cubes": cubes,
            "free_cubes": {col: sum(1 for c in self.cubes.values()
                                    if c.color == col and c.where == "table" and c.reserved_by is None)
                           for col in self.colors},
            "free_release_slots": {ag: sum(1 for s in slots if s.occupant is None and s.reserved_by is None)
                                   for ag, slots in self.slots.items()},
        }


class RobotBody:
    """Rail + carriage + UR5e + gripper from a generated URDF, and its kinematics (a private
    collision-only copy in its own client)."""

    def __init__(self, client: int, cfg: CellConfig):
        rc, self.c = cfg.robot, {"physicsClientId": client}
        with tempfile.TemporaryDirectory(prefix="coworkcell-sim-") as tmp:
            urdf = os.path.join(tmp, "ur5_on_guide.urdf")
            with open(urdf, "w", encoding="utf-8") as f:
                f.write(build_urdf(rc, cfg.appearance.robot, cfg.sim.visual_meshes))
            with quiet():
                self.body = p.loadURDF(urdf, basePosition=rc.rail.origin, useFixedBase=True,
                                       flags=p.URDF_USE_MATERIAL_COLORS_FROM_MTL, **self.c)
            self.kinematics = RobotKinematics(urdf, rc, tuple(rc.rail.origin))
        self.joints, self.tcp_link = joint_indices(client, self.body)
        self.links = list(range(p.getNumJoints(self.body, **self.c)))
        look = cfg.appearance.robot
        for link in self.links:
            if p.getJointInfo(self.body, link, **self.c)[12].decode() in look.lightened_links:
                p.changeVisualShape(self.body, link, rgbaColor=look.link_color, **self.c)

    def set(self, q: np.ndarray) -> None:
        p.resetJointStatesMultiDof(self.body, self.joints, [[float(v)] for v in q], **self.c)

    def tcp_position(self) -> tuple[float, float, float]:
        ls = p.getLinkState(self.body, self.tcp_link, computeForwardKinematics=True, **self.c)
        return tuple(float(v) for v in ls[4])


class HumanBody:
    """The human's torso, head, upper arm, forearm and hand (collision bodies: what the safety
    monitor measures) and its drawn-only legs and left arm."""

    def __init__(self, shapes: Shapes, cfg: CellConfig):
        hc, look = cfg.human, cfg.appearance.human
        self.shapes, self.cfg, self.look = shapes, hc, look
        self.kinematics = HumanKinematics(hc)
        r, ln, box = hc.torso.radius, hc.torso.length, look.torso_box
        self.parts = {
            "torso": shapes.capsule(r, ln, look.shirt, visual_box=(box[0] * r, box[1] * r, ln / 2 + box[2] * r)),
            "head": shapes.sphere(hc.head_radius, look.skin),
            "upper_arm": shapes.capsule(hc.upper_arm.radius, hc.upper_arm.length, look.shirt),
            "forearm": shapes.capsule(hc.forearm.radius, hc.forearm.length, look.skin),
            "hand": shapes.sphere(hc.hand_radius, look.skin),
        }
        self.part_bodies = list(self.parts.values())
        # Bounding-sphere radius of each part (capsule: half its straight length + its radius).
        self.part_radius = np.array([
            hc.torso.length / 2 + hc.torso.radius, hc.head_radius,
            hc.upper_arm.length / 2 + hc.upper_arm.radius, hc.forearm.length / 2 + hc.forearm.radius,
            hc.hand_radius,
        ])
        self.part_centers = np.zeros((5, 3))
        leg_len = hc.hip_height - 2 * look.leg_gap
        self.legs = [shapes.capsule(look.leg_radius, leg_len, look.jeans, collision=False) for _ in range(2)]
        self.left_arm = shapes.capsule(look.left_arm.radius, look.left_arm.length, look.shirt, collision=False)

    def set(self, pose: BodyPose) -> None:
        hc, look, c = self.cfg, self.look, self.shapes.c
        move = p.resetBasePositionAndOrientation  # directly: nine calls per human step
        torso, head, upper, fore, hand = self.part_bodies
        ax = pose.chest_axis
        # Torso capsule: its straight part starts a radius above the hip.
        torso_c = pose.hip + ax * (hc.torso.radius + hc.torso.length / 2)
        orn = quat_z_to(ax)
        move(torso, torso_c.tolist(), orn, **c)
        move(head, pose.head.tolist(), orn, **c)
        se = pose.elbow - pose.shoulder
        move(upper, ((pose.shoulder + pose.elbow) / 2).tolist(), quat_z_to(se), **c)
        eh = pose.hand - pose.elbow
        n = float(np.linalg.norm(eh))
        wrist = pose.elbow + eh * (hc.forearm.length / self.kinematics.l2) if n > 1e-9 else pose.elbow
        move(fore, ((pose.elbow + wrist) / 2).tolist(), quat_z_to(eh), **c)
        move(hand, pose.hand.tolist(), _UPRIGHT, **c)
        self.part_centers = np.array([torso_c, pose.head, (pose.shoulder + pose.elbow) / 2,
                                      (pose.elbow + wrist) / 2, pose.hand])
        leg_z = (hc.hip_height - 2 * look.leg_gap) / 2 + look.leg_gap
        for side, leg in zip((-1, 1), self.legs):
            move(leg, (pose.hip[0] + side * look.leg_spread, pose.hip[1], leg_z), _UPRIGHT, **c)
        ls, off = pose.left_shoulder, look.left_arm_offset
        move(self.left_arm, (ls[0] + off[0], ls[1] + off[1], ls[2] + off[2]), _UPRIGHT, **c)


class Scene:
    """The whole world in one pybullet client (DIRECT, or GUI where a display exists)."""

    def __init__(self, cfg: CellConfig, gui: bool = False):
        if gui and not os.environ.get("DISPLAY"):
            raise RenderUnavailableError("gui=True needs a display (DISPLAY is not set); use gui=False")
        self.client = connect(p.GUI if gui else p.DIRECT)
        self.robot: RobotBody | None = None
        try:
            p.configureDebugVisualizer(p.COV_ENABLE_GUI, 0, physicsClientId=self.client)
            self.shapes = Shapes(self.client)
            self.table = build_fixtures(self.shapes, cfg)
            self.stock = Stock(self.shapes, cfg)
            self.robot = RobotBody(self.client, cfg)
            self.human = HumanBody(self.shapes, cfg)
        except Exception:
            self.close()
            raise

    def close(self) -> None:
        if self.client < 0:
            return
        if self.robot is not None:
            self.robot.kinematics.close()
        try:
            p.disconnect(physicsClientId=self.client)
        except p.error:
            pass
        self.client = -1
