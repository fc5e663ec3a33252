"""The simulated ETFA workcell: a UR5e on a linear axis and a kinematic human sharing a table.

Time never leaks: the world advances only inside `advance_until_event`, and only when every agent
is accounted for, i.e. either executing a task (`start_task`) or declared idle (`set_idle`). When a
task ends its agent becomes *undetermined* again, so whoever drives the cell (the robot executor,
the simulated-human bridge, a test) must say what that agent does next before time moves on.

Safety (ISO/TS 15066 speed and separation monitoring): after every step the minimum distance
between the human's body (torso, head, upper arm, forearm, hand) and the robot's moving links
selects a zone — red below `safety.red_distance` (protective stop), orange below
`safety.orange_distance` (reduced speed), green otherwise — and the robot's progress along its
trajectory in the next step is scaled by the zone's factor. Slowdowns therefore come from geometry.
"""

from __future__ import annotations

import io
import math
import os
import tempfile
import threading
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
from ._pybullet import connect, p, quiet

from .config import CellConfig, load_config
from .errors import (
    NoFreeSlotError,
    NothingToWaitForError,
    RenderUnavailableError,
    SimError,
    TaskNotAllowedError,
    UndeterminedAgentError,
    UnknownAgentError,
    UnknownTaskError,
)
from .human import HumanKinematics, Posture, fitts_time, hand_path_length, interpolate, min_jerk
from .robot import JointMove, RobotKinematics, joint_indices
from .robot_urdf import RailGeometry, build_urdf

ZONE_GREEN, ZONE_ORANGE, ZONE_RED = "green", "orange", "red"
STATUS_BUSY, STATUS_IDLE, STATUS_UNDETERMINED = "busy", "idle", "undetermined"

COLORS = {
    "white": (0.96, 0.96, 0.96, 1.0),
    "orange": (1.0, 0.48, 0.05, 1.0),
    "blue": (0.12, 0.32, 0.92, 1.0),
}


# ------------------------------------------------------------------------------------------------
# Public records
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TaskSpec:
    """A task of the catalogue, in the shape of the authors' task properties."""

    name: str
    type: str  # pick | place | goto | pause
    agents: tuple[str, ...]
    goal: tuple[str, ...]
    color: str | None = None  # cube colour a pick takes / a place requires
    description: str = ""

    def to_properties(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "type": self.type,
            "description": self.description,
            "agent": list(self.agents),
            "goal": list(self.goal),
        }


@dataclass(frozen=True)
class TaskEvent:
    """End of a task. Times are simulated seconds plus the cell's epoch (so epoch=time.time()
    gives plausible epoch stamps); `duration` = t_end - t_start."""

    task_id: int
    agent: str
    task: str
    type: str
    t_start: float
    t_end: float
    duration: float
    outcome: int  # 1 success, 0 failure
    path_length: float  # metres travelled by the TCP (robot) or the hand centre (human)
    planning_time: float  # robot: motion planning; human: reaction time (no motion meanwhile)
    cube: str | None = None  # cube picked or placed
    slot: str | None = None  # cube id for a pick (its table slot), release-slot id for a place
    reason: str | None = None  # why outcome is 0: "timeout", "grasp failed", "cancelled"

    def to_result(self) -> dict[str, Any]:
        """Fields of an authors'-style task result (the caller adds recipe, date, planned times)."""
        return {
            "name": self.task,
            "type": self.type,
            "outcome": self.outcome,
            "agent": self.agent,
            "t_start": self.t_start,
            "t_end": self.t_end,
            "duration_real": self.duration,
            "planning_time": self.planning_time,
            "path_length": self.path_length,
        }

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


class TaskHandle:
    """Returned by `Cell.start_task`; `event` is set once the task has ended."""

    __slots__ = ("task_id", "agent", "task", "t_start", "cube", "slot", "planning_time", "_event")

    def __init__(self, task_id: int, agent: str, task: str, t_start: float, cube: str | None, slot: str | None):
        self.planning_time = 0.0  # robot planning / human reaction: the first, motionless phase
        self.task_id = task_id
        self.agent = agent
        self.task = task
        self.t_start = t_start
        self.cube = cube
        self.slot = slot
        self._event: TaskEvent | None = None

    @property
    def done(self) -> bool:
        return self._event is not None

    @property
    def event(self) -> TaskEvent | None:
        return self._event

    def __repr__(self) -> str:
        state = f"done outcome={self._event.outcome}" if self._event else "running"
        return f"TaskHandle(#{self.task_id} {self.agent}:{self.task} {state})"


def build_catalogue(robot: str = "ur5_on_guide", human: str = "human_right_arm") -> dict[str, TaskSpec]:
    """The cell's tasks, named as in the authors' data; `end` is their alias of `go_home`."""
    r, h = robot, human
    specs = [
        TaskSpec("pick_orange_box", "pick", (r,), ("orange_box",), "orange"),
        TaskSpec("place_orange_box", "place", (r,), ("robot_group",), "orange"),
        TaskSpec("pick_white_box", "pick", (h,), ("white_box",), "white"),
        TaskSpec("place_white_box", "place", (h,), ("human_group",), "white"),
        TaskSpec("pick_blue_box", "pick", (r, h), ("blue_box",), "blue"),
        TaskSpec(f"place_blue_box_{r}", "place", (r,), ("robot_group",), "blue"),
        TaskSpec(f"place_blue_box_{h}", "place", (h,), ("human_group",), "blue"),
        TaskSpec("go_home", "goto", (r, h), ("ur5_away", "human_home")),
        TaskSpec("end", "goto", (r, h), ("ur5_away", "human_home"), description="same as go_home"),
        TaskSpec("wait", "pause", (r, h), (), description="stand still for `duration` seconds"),
    ]
    return {s.name: s for s in specs}


# ------------------------------------------------------------------------------------------------
# Internal state
# ------------------------------------------------------------------------------------------------
@dataclass
class _Cube:
    id: str
    color: str
    home: tuple[float, float, float]
    body: int
    where: str = "table"  # table | held | placed
    holder: str | None = None
    slot: str | None = None  # release slot when placed
    reserved_by: str | None = None


@dataclass
class _Slot:
    id: str
    agent: str
    pos: tuple[float, float, float]
    occupant: str | None = None
    reserved_by: str | None = None


@dataclass
class _Phase:
    kind: str  # wait | move | dwell
    duration: float
    scaled: bool  # robot only: progress scaled by the safety zone
    apply: Callable[[float], None] | None = None  # pose at fraction in [0, 1]
    on_end: Callable[[], None] | None = None
    length: Callable[[float], float] | None = None  # path length at fraction


@dataclass
class _Running:
    handle: TaskHandle
    spec: TaskSpec
    phases: list[_Phase]
    k_start: int
    planning_time: float
    index: int = 0
    tau: float = 0.0
    failed: str | None = None
    cube: str | None = None
    slot: str | None = None
    wait_only: bool = False


@dataclass
class _Agent:
    name: str
    kind: str  # robot | human
    status: str = STATUS_UNDETERMINED
    running: _Running | None = None
    holding: str | None = None
    rng: np.random.Generator = field(default_factory=np.random.default_rng)


def _lognormal(rng: np.random.Generator, mean: float, std: float) -> float:
    if std <= 0.0:
        return float(mean)
    s2 = math.log(1.0 + (std / mean) ** 2)
    return float(rng.lognormal(math.log(mean) - s2 / 2.0, math.sqrt(s2)))


def _quat_z_to(v: np.ndarray) -> tuple[float, float, float, float]:
    """Quaternion rotating +z onto the direction of v (capsules are built along z)."""
    n = math.sqrt(float(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]))
    if n < 1e-12:
        return (0.0, 0.0, 0.0, 1.0)
    x, y, z = float(v[0]) / n, float(v[1]) / n, float(v[2]) / n
    if z < -0.999999:
        return (1.0, 0.0, 0.0, 0.0)
    # half-way quaternion between z and v: (z x v, 1 + z.v), normalised
    qx, qy, qz, qw = -y, x, 0.0, 1.0 + z
    m = math.sqrt(qx * qx + qy * qy + qw * qw)
    return (qx / m, qy / m, qz / m, qw / m)


# ------------------------------------------------------------------------------------------------
# The cell
# ------------------------------------------------------------------------------------------------
class Cell:
    """Simulated workcell. See the module docstring for the time and safety rules.

    Parameters: `config_path` (None: the packaged sim/cell.yaml), `seed` (same seed and same calls
    give the same durations), `epoch` (added to every reported time), `gui` (open pybullet's GUI;
    needs a display)."""

    def __init__(
        self,
        config_path: str | Path | None = None,
        seed: int = 0,
        epoch: float = 0.0,
        gui: bool = False,
        config: CellConfig | None = None,
    ):
        self.config = config if config is not None else load_config(config_path)
        cfg = self.config
        self.dt = cfg.sim.time_step
        self._lock = threading.RLock()
        self._seed = int(seed)
        self._epoch = float(epoch)
        self._k = 0
        self._next_task_id = 1
        self.robot_name = cfg.robot.name
        self.human_name = cfg.human.name
        self._build_catalogue()

        if gui:
            if not os.environ.get("DISPLAY"):
                raise RenderUnavailableError("gui=True needs a display (DISPLAY is not set); use gui=False")
            self._client = connect(p.GUI)
        else:
            self._client = connect(p.DIRECT)
        self._closed = False
        try:
            self._build_scene()
        except Exception:
            self.close()
            raise
        self.reset(seed=seed, epoch=epoch)

    # --- construction --------------------------------------------------------------------------
    def _build_catalogue(self) -> None:
        self.tasks: dict[str, TaskSpec] = build_catalogue(self.robot_name, self.human_name)

    def _c(self) -> dict[str, int]:
        return {"physicsClientId": self._client}

    def _box(self, half, pos, rgba, collision=True, orn=(0, 0, 0, 1)) -> int:
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=rgba, **self._c())
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, **self._c()) if collision else -1
        return p.createMultiBody(0, col, vis, basePosition=pos, baseOrientation=orn, **self._c())

    def _capsule(self, radius, length, rgba, collision=True, visual_box=None) -> int:
        # Drawn as a cylinder (or a box): TinyRenderer tessellates capsules coarsely. The collision
        # shape, the one the safety monitor measures, stays a capsule.
        if visual_box is not None:
            vis = p.createVisualShape(p.GEOM_BOX, halfExtents=visual_box, rgbaColor=rgba, **self._c())
        else:
            vis = p.createVisualShape(p.GEOM_CYLINDER, radius=radius, length=length, rgbaColor=rgba, **self._c())
        col = p.createCollisionShape(p.GEOM_CAPSULE, radius=radius, height=length, **self._c()) if collision else -1
        return p.createMultiBody(0, col, vis, basePosition=(0, 0, -5), **self._c())

    def _sphere(self, radius, rgba, collision=True) -> int:
        vis = p.createVisualShape(p.GEOM_SPHERE, radius=radius, rgbaColor=rgba, **self._c())
        col = p.createCollisionShape(p.GEOM_SPHERE, radius=radius, **self._c()) if collision else -1
        return p.createMultiBody(0, col, vis, basePosition=(0, 0, -5), **self._c())

    def _build_scene(self) -> None:
        cfg = self.config
        c = self._c()
        p.configureDebugVisualizer(p.COV_ENABLE_GUI, 0, **c)
        # Floor and table.
        self._box((2.5, 1.6, 0.005), (cfg.table.center[0], 0.0, -0.005), (0.82, 0.82, 0.8, 1), collision=False)
        tx, ty = cfg.table.center
        lx, ly = cfg.table.size
        top = cfg.table.height
        th = cfg.table.thickness
        self._table = self._box((lx / 2, ly / 2, th / 2), (tx, ty, top - th / 2), (0.72, 0.6, 0.45, 1))
        for sx in (-1, 1):
            for sy in (-1, 1):
                self._box((0.03, 0.03, (top - th) / 2),
                          (tx + sx * (lx / 2 - 0.06), ty + sy * (ly / 2 - 0.06), (top - th) / 2),
                          (0.4, 0.4, 0.42, 1), collision=False)
        # Painted areas (visual only, a hair above the top so they render).
        sa = cfg.shared_area
        self._box((sa.size[0] / 2, sa.size[1] / 2, 0.001), (sa.center[0], sa.center[1], top + 0.001),
                  (0.62, 0.74, 0.95, 1), collision=False)
        area_rgba = {self.robot_name: (0.62, 0.85, 0.62, 1), self.human_name: (0.95, 0.9, 0.55, 1)}
        s = cfg.cube_size
        self._slots: dict[str, list[_Slot]] = {}
        for agent, grid in cfg.release_areas.items():
            xy = np.array(grid.slots_xy())
            lo, hi = xy.min(axis=0) - 0.045, xy.max(axis=0) + 0.045
            self._box(((hi[0] - lo[0]) / 2, (hi[1] - lo[1]) / 2, 0.001),
                      ((hi[0] + lo[0]) / 2, (hi[1] + lo[1]) / 2, top + 0.0015),
                      area_rgba.get(agent, (0.8, 0.8, 0.8, 1)), collision=False)
            self._slots[agent] = [
                _Slot(f"{agent}_release_{i + 1}", agent, (float(x), float(y), top + s / 2))
                for i, (x, y) in enumerate(grid.slots_xy())
            ]
        # Cubes.
        self._cubes: dict[str, _Cube] = {}
        for color in ("white", "blue", "orange"):
            grid = getattr(cfg.cubes, color)
            for i, (x, y) in enumerate(grid.slots_xy()):
                home = (float(x), float(y), top + s / 2)
                body = self._box((s / 2, s / 2, s / 2), home, COLORS[color])
                cid = f"{color}_{i + 1}"
                self._cubes[cid] = _Cube(cid, color, home, body)

        # Robot: rail + carriage + UR5e + gripper, from a generated URDF.
        rc = cfg.robot
        geom = RailGeometry(
            length=rc.rail.length, travel=rc.rail.travel, rail_height=rc.rail.height,
            carriage_size=tuple(rc.rail.carriage), axis_velocity=rc.speed.axis_velocity,
            gripper_length=rc.gripper_length, finger_length=rc.finger_length,
            use_visual_meshes=cfg.sim.visual_meshes,
        )
        with tempfile.TemporaryDirectory(prefix="coworkcell-sim-") as tmp:
            urdf = os.path.join(tmp, "ur5_on_guide.urdf")
            with open(urdf, "w", encoding="utf-8") as f:
                f.write(build_urdf(geom))
            with quiet():
                self._robot = p.loadURDF(urdf, basePosition=rc.rail.origin, useFixedBase=True,
                                         flags=p.URDF_USE_MATERIAL_COLORS_FROM_MTL, **c)
            self._kin = RobotKinematics(urdf, rc, tuple(rc.rail.origin))
        self._joints, self._tcp_link = joint_indices(self._client, self._robot)
        self._robot_links = list(range(p.getNumJoints(self._robot, **c)))
        self._init_link_spheres()
        # UR's mtl colours are very dark; lighten the big links to the familiar UR blue-grey.
        for link in self._robot_links:
            name = p.getJointInfo(self._robot, link, **c)[12].decode()
            if name in ("upper_arm_link", "forearm_link"):
                p.changeVisualShape(self._robot, link, rgbaColor=(0.62, 0.72, 0.8, 1), **c)

        # Human: collision bodies used by the safety monitor, plus visual-only legs and left arm.
        hc = cfg.human
        self._hk = HumanKinematics(hc)
        self._human_caution = {ZONE_RED: hc.caution.red, ZONE_ORANGE: hc.caution.orange}
        skin, shirt, jeans = (0.93, 0.76, 0.62, 1), (0.16, 0.5, 0.36, 1), (0.2, 0.25, 0.45, 1)
        r, ln = hc.torso.radius, hc.torso.length
        self._h_torso = self._capsule(r, ln, shirt, visual_box=(1.1 * r, 0.7 * r, ln / 2 + 0.8 * r))
        self._h_head = self._sphere(hc.head_radius, skin)
        self._h_upper = self._capsule(hc.upper_arm.radius, hc.upper_arm.length, shirt)
        self._h_fore = self._capsule(hc.forearm.radius, hc.forearm.length, skin)
        self._h_hand = self._sphere(hc.hand_radius, skin)
        self._human_parts = {
            "torso": self._h_torso, "head": self._h_head, "upper_arm": self._h_upper,
            "forearm": self._h_fore, "hand": self._h_hand,
        }
        self._part_bodies = list(self._human_parts.values())
        # Bounding-sphere radius of each part (capsule: half its straight length + its radius).
        self._part_radius = np.array([
            hc.torso.length / 2 + hc.torso.radius, hc.head_radius,
            hc.upper_arm.length / 2 + hc.upper_arm.radius, hc.forearm.length / 2 + hc.forearm.radius,
            hc.hand_radius,
        ])
        self._part_center = np.zeros((5, 3))
        leg_len = hc.hip_height - 0.12
        self._h_legs = [self._capsule(0.07, leg_len, jeans, collision=False) for _ in range(2)]
        self._h_left = self._capsule(0.045, 0.5, shirt, collision=False)

        self._check_reachability()

    def _check_reachability(self) -> None:
        """Fail at start-up, with the offending slot named, if the geometry puts a target out of
        an agent's reach (instead of failing mid-plan)."""
        from .errors import ConfigError

        s = self.config.cube_size
        for cube in self._cubes.values():
            agents = [a for spec in self.tasks.values() if spec.type == "pick" and spec.color == cube.color
                      for a in spec.agents]
            for agent in agents:
                try:
                    self._reach_targets(agent, cube.home, s)
                except ValueError as exc:
                    raise ConfigError(f"cube {cube.id}: {exc}") from None
        for agent, slots in self._slots.items():
            for slot in slots:
                try:
                    self._reach_targets(agent, slot.pos, s)
                except ValueError as exc:
                    raise ConfigError(f"release slot {slot.id}: {exc}") from None

    def _reach_targets(self, agent: str, cube_center, s: float):
        x, y, z = cube_center
        if agent == self.robot_name:
            grasp = np.array([x, y, z + 0.01])
            approach = grasp + np.array([0.0, 0.0, self.config.robot.approach_height])
            return self._kin.ik(approach), self._kin.ik(grasp)
        hand = (x, y, z + s / 2 + self.config.human.hand_radius)
        return self._hk.posture_for(hand)

    # --- lifecycle -----------------------------------------------------------------------------
    def close(self) -> None:
        with self._lock:
            if getattr(self, "_closed", True):
                return
            self._closed = True
            if hasattr(self, "_kin"):
                self._kin.close()
            try:
                p.disconnect(physicsClientId=self._client)
            except p.error:
                pass

    def __enter__(self) -> "Cell":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass

    def reset(self, seed: int | None = None, epoch: float | None = None) -> None:
        """Start a new plan run: every cube back on its table slot, release areas empty, both
        agents at home and undetermined, sim time 0.

        `seed`: re-seed the random variability (None keeps the current random streams going, so
        successive runs differ but the whole sequence is reproducible from the constructor's seed).
        `epoch`: reported times restart at this value (None: continue from the current `now`,
        so timestamps keep increasing across runs)."""
        with self._lock:
            self._check_open()
            if epoch is None:
                epoch = self.now if hasattr(self, "_agents") else self._epoch
            self._epoch = float(epoch)
            self._k = 0
            if seed is not None or not hasattr(self, "_agents"):
                self._seed = int(self._seed if seed is None else seed)
                ss = np.random.SeedSequence(self._seed)
                r_seq, h_seq = ss.spawn(2)
                rngs = {self.robot_name: np.random.default_rng(r_seq), self.human_name: np.random.default_rng(h_seq)}
            else:
                rngs = {a.name: a.rng for a in self._agents.values()}
            self._agents = {
                self.robot_name: _Agent(self.robot_name, "robot", rng=rngs[self.robot_name]),
                self.human_name: _Agent(self.human_name, "human", rng=rngs[self.human_name]),
            }
            for cube in self._cubes.values():
                cube.where, cube.holder, cube.slot, cube.reserved_by = "table", None, None, None
                p.resetBasePositionAndOrientation(cube.body, cube.home, (0, 0, 0, 1), **self._c())
            for slots in self._slots.values():
                for slot in slots:
                    slot.occupant = slot.reserved_by = None
            self._q = self._kin.home.copy()
            self._set_robot(self._q)
            self._posture = self._hk.home_posture()
            self._set_human(self._posture)
            self._zone_dirty = True
            self._resume_k = 0
            self._zone = ZONE_GREEN
            self._update_zone()

    def _check_open(self) -> None:
        if self._closed:
            raise SimError("the cell has been closed")

    # --- queries -------------------------------------------------------------------------------
    @property
    def agents(self) -> tuple[str, ...]:
        return (self.robot_name, self.human_name)

    @property
    def now(self) -> float:
        """Current time: epoch + simulated seconds since the last reset."""
        return self._epoch + self._k * self.dt

    @property
    def sim_time(self) -> float:
        """Simulated seconds since the last reset."""
        return self._k * self.dt

    def tasks_of(self, agent: str) -> tuple[str, ...]:
        self._agent(agent)
        return tuple(n for n, s in self.tasks.items() if agent in s.agents)

    def task_properties(self) -> list[dict[str, Any]]:
        """The catalogue in the authors' task-properties shape (name, type, description, agent, goal)."""
        return [s.to_properties() for s in self.tasks.values()]

    @property
    def undetermined_agents(self) -> tuple[str, ...]:
        """Agents that need a start_task() or set_idle() before time can advance."""
        return tuple(a.name for a in self._agents.values() if a.status == STATUS_UNDETERMINED)

    def status(self, agent: str) -> str:
        """'busy', 'idle' or 'undetermined'."""
        return self._agent(agent).status

    @property
    def zone(self) -> str:
        return self._zone

    @property
    def speed_scale(self) -> float:
        return self._robot_scale()

    def _robot_scale(self) -> float:
        """The monitor's speed factor for the robot: the zone's, but 0 until `safety.resume_delay`
        has passed since the zone last left red (the automatic restart after a protective stop)."""
        return 0.0 if self._k < self._resume_k else self._scale

    def holding(self, agent: str) -> str | None:
        return self._agent(agent).holding

    def min_distance(self, cutoff: float = 5.0) -> float:
        """Minimum distance (m) between the human's body and the robot's links, or `cutoff` if
        everything is farther than that."""
        with self._lock:
            return self._query_distance(cutoff)

    def tcp_position(self) -> tuple[float, float, float]:
        ls = p.getLinkState(self._robot, self._tcp_link, computeForwardKinematics=True, **self._c())
        return tuple(float(v) for v in ls[4])

    def hand_position(self) -> tuple[float, float, float]:
        return tuple(float(v) for v in self._hand_now)

    def state(self) -> dict[str, Any]:
        """Snapshot as plain JSON-able data: time, safety, both agents, every cube."""
        with self._lock:
            self._check_open()
            agents = {}
            for a in self._agents.values():
                r = a.running
                entry: dict[str, Any] = {
                    "status": a.status,
                    "task": r.spec.name if r else None,
                    "task_id": r.handle.task_id if r else None,
                    "phase": (r.phases[r.index].kind if r and r.index < len(r.phases) else None),
                    "holding": a.holding,
                }
                if a.kind == "robot":
                    entry["position"] = list(self.tcp_position())
                    entry["joints"] = [float(v) for v in self._q]
                    entry["axis"] = float(self._q[0])
                else:
                    entry["position"] = [float(v) for v in self._hand_now]
                    entry["hip_x"] = float(self._posture.hip_x)
                    entry["lean"] = float(self._posture.lean)
                agents[a.name] = entry
            cubes = {
                c.id: {
                    "color": c.color,
                    "where": c.where,
                    "holder": c.holder,
                    "slot": c.slot,
                    "reserved_by": c.reserved_by,
                    "position": [float(v) for v in p.getBasePositionAndOrientation(c.body, **self._c())[0]],
                }
                for c in self._cubes.values()
            }
            return {
                "now": self.now,
                "sim_time": self.sim_time,
                "safety": {
                    "zone": self._zone,
                    "speed_scale": self._robot_scale(),
                    "min_distance": self._query_distance(5.0),
                },
                "agents": agents,
                "cubes": cubes,
                "free_cubes": {
                    col: sum(1 for c in self._cubes.values() if c.color == col and c.where == "table" and c.reserved_by is None)
                    for col in COLORS
                },
                "free_release_slots": {
                    ag: sum(1 for s in slots if s.occupant is None and s.reserved_by is None)
                    for ag, slots in self._slots.items()
                },
            }

    def _agent(self, agent: str) -> _Agent:
        try:
            return self._agents[agent]
        except KeyError:
            raise UnknownAgentError(f"unknown agent {agent!r}; the cell's agents are {list(self.agents)}") from None

    # --- commands ------------------------------------------------------------------------------
    def set_idle(self, agent: str) -> None:
        """Declare the agent idle: it stands still until its next `start_task`."""
        with self._lock:
            self._check_open()
            a = self._agent(agent)
            if a.status == STATUS_BUSY:
                raise TaskNotAllowedError(
                    f"{agent} is executing {a.running.spec.name} (task #{a.running.handle.task_id}); "
                    "cancel it before declaring the agent idle"
                )
            a.status = STATUS_IDLE

    def start_task(self, agent: str, task_name: str, duration: float | None = None) -> TaskHandle:
        """Start `task_name` for `agent` now. The cube or release slot is the free one nearest to
        the agent's hand/TCP. `duration` is only for the `wait` task (seconds to stand still).

        Raises UnknownAgentError, UnknownTaskError, TaskNotAllowedError (agent cannot do it, is
        busy, empty hand for a place, full hand for a pick, wrong colour in hand) or
        NoFreeSlotError (no such cube left / release area full)."""
        with self._lock:
            self._check_open()
            a = self._agent(agent)
            spec = self.tasks.get(task_name)
            if spec is None:
                raise UnknownTaskError(
                    f"unknown task {task_name!r}; known tasks: {', '.join(self.tasks)}"
                )
            if agent not in spec.agents:
                raise TaskNotAllowedError(
                    f"{agent} cannot perform {task_name} (it is a task of {', '.join(spec.agents)}); "
                    f"{agent} can do: {', '.join(self.tasks_of(agent))}"
                )
            if a.status == STATUS_BUSY:
                raise TaskNotAllowedError(
                    f"{agent} is already executing {a.running.spec.name} (task #{a.running.handle.task_id})"
                )
            if spec.type == "pause":
                limit = self.config.sim.task_timeout
                if duration is None or not (duration > 0 and math.isfinite(duration)):
                    raise TaskNotAllowedError(f"task 'wait' needs a positive finite duration, got {duration!r}")
                if duration > limit:
                    raise TaskNotAllowedError(
                        f"wait of {duration} s exceeds the task timeout ({limit} s); use set_idle() to idle indefinitely"
                    )
            elif duration is not None:
                raise TaskNotAllowedError(f"only the 'wait' task takes a duration, not {task_name}")
            cube = slot = None
            if spec.type == "pick":
                if a.holding is not None:
                    raise TaskNotAllowedError(f"{agent} already holds {a.holding}; place it before picking again")
                cube = self._nearest_cube(a, spec.color)
            elif spec.type == "place":
                if a.holding is None:
                    raise TaskNotAllowedError(f"{agent} holds no cube: {task_name} has nothing to place")
                held = self._cubes[a.holding]
                if held.color != spec.color:
                    raise TaskNotAllowedError(
                        f"{task_name} places a {spec.color} cube but {agent} holds {held.id} ({held.color})"
                    )
                slot = self._nearest_slot(a)
            handle = TaskHandle(self._next_task_id, agent, task_name, self.now,
                                cube.id if cube else (a.holding if slot else None),
                                cube.id if cube else (slot.id if slot else None))
            if a.kind == "robot":
                phases, planning = self._plan_robot(a, spec, cube, slot, duration)
            else:
                phases, planning = self._plan_human(a, spec, cube, slot, duration)
            # Reserve only once planning has succeeded, so a failure leaves nothing half-claimed.
            if cube is not None:
                cube.reserved_by = agent
            if slot is not None:
                slot.reserved_by = agent
            handle.planning_time = planning
            self._next_task_id += 1
            a.running = _Running(handle, spec, phases, self._k, planning,
                                 cube=cube.id if cube else None, slot=slot.id if slot else None,
                                 wait_only=spec.type == "pause")
            a.status = STATUS_BUSY
            return handle

    def pose_human(self, hand: tuple[float, float, float], hip_x: float | None = None,
                   lean: float | None = None) -> str:
        """Put the (not busy) human's hand at `hand`, stepping/leaning as needed unless `hip_x` /
        `lean` are given; returns the safety zone that results. For tests and what-if queries;
        time does not move."""
        with self._lock:
            self._check_open()
            a = self._agents[self.human_name]
            if a.status == STATUS_BUSY:
                raise TaskNotAllowedError(f"{a.name} is executing {a.running.spec.name}; cannot pose it")
            target = tuple(float(v) for v in hand)
            if len(target) != 3 or not all(math.isfinite(v) for v in target):
                raise ValueError(f"hand must be three finite coordinates, got {hand!r}")
            if hip_x is None and lean is None:
                posture = self._hk.posture_for(target)
            else:
                posture = Posture(self._posture.hip_x if hip_x is None else float(hip_x),
                                  0.0 if lean is None else float(lean), target)
            self._human_to(posture)
            self._update_zone()
            return self._zone

    def pose_robot(self, joints) -> str:
        """Set the (not busy) robot's joints [axis, 6 arm joints]; returns the resulting zone."""
        with self._lock:
            self._check_open()
            a = self._agents[self.robot_name]
            if a.status == STATUS_BUSY:
                raise TaskNotAllowedError(f"{a.name} is executing {a.running.spec.name}; cannot pose it")
            q = np.asarray(joints, dtype=float)
            if q.shape != (7,) or not np.all(np.isfinite(q)):
                raise ValueError(f"joints must be 7 finite values [axis, 6 arm joints], got {joints!r}")
            if not 0.0 <= q[0] <= self.config.robot.rail.travel:
                raise ValueError(f"axis position {q[0]} outside [0, {self.config.robot.rail.travel}]")
            self._robot_to(q)
            self._update_zone()
            return self._zone

    def robot_ik(self, tcp: tuple[float, float, float]) -> list[float]:
        """Joints [axis, 6 arm joints] that put the TCP at `tcp` with the tool pointing down
        (ValueError if out of reach)."""
        with self._lock:
            return [float(v) for v in self._kin.ik(tuple(float(v) for v in tcp))]

    def cancel(self, agent: str) -> TaskEvent:
        """Stop the agent's running task where it is (outcome 0, reason "cancelled"). A cube
        already grasped stays in hand; a reservation not yet used is released. The agent becomes
        undetermined."""
        with self._lock:
            self._check_open()
            a = self._agent(agent)
            if a.status != STATUS_BUSY:
                raise TaskNotAllowedError(f"{agent} has no running task to cancel")
            a.running.failed = "cancelled"
            return self._finish(a)

    def advance_until_event(self, max_sim_time: float | None = None) -> list[TaskEvent]:
        """Step the world until at least one task ends, and return the events of that step.

        `max_sim_time`: at most this many simulated seconds in this call, rounded down to whole
        steps (returns [] if no task ended by then); needed when no task is running (everyone
        idle).
        Raises UndeterminedAgentError if an agent is neither busy nor idle, and
        NothingToWaitForError if no task runs and no limit is given."""
        with self._lock:
            self._check_open()
            undetermined = self.undetermined_agents
            if undetermined:
                raise UndeterminedAgentError(
                    "time cannot advance: " + ", ".join(undetermined)
                    + (" is" if len(undetermined) == 1 else " are")
                    + " neither executing a task nor idle; call start_task() or set_idle() first"
                )
            busy = any(a.status == STATUS_BUSY for a in self._agents.values())
            if max_sim_time is None:
                if not busy:
                    raise NothingToWaitForError(
                        "no task is running, so no event can come; start a task or pass max_sim_time"
                    )
                max_steps = None
            else:
                if not (max_sim_time >= 0 and math.isfinite(max_sim_time)):
                    raise ValueError(f"max_sim_time must be a finite number >= 0, got {max_sim_time!r}")
                max_steps = int(math.floor(max_sim_time / self.dt + 1e-9))
            steps = 0
            while max_steps is None or steps < max_steps:
                events = self._step()
                steps += 1
                if events:
                    return events
            return []

    # --- slots ---------------------------------------------------------------------------------
    def _effector(self, a: _Agent) -> np.ndarray:
        return np.asarray(self.tcp_position()) if a.kind == "robot" else np.asarray(self._hand_now)

    def _nearest_cube(self, a: _Agent, color: str) -> _Cube:
        free = [c for c in self._cubes.values() if c.color == color and c.where == "table" and c.reserved_by is None]
        if not free:
            raise NoFreeSlotError(f"no free {color} cube left on the table for {a.name}")
        here = self._effector(a)
        return min(free, key=lambda c: (float(np.linalg.norm(np.asarray(c.home) - here)), c.id))

    def _nearest_slot(self, a: _Agent) -> _Slot:
        free = [s for s in self._slots[a.name] if s.occupant is None and s.reserved_by is None]
        if not free:
            raise NoFreeSlotError(f"the release area of {a.name} is full")
        here = self._effector(a)
        return min(free, key=lambda s: (float(np.linalg.norm(np.asarray(s.pos) - here)), s.id))

    # --- planning ------------------------------------------------------------------------------
    def _plan_robot(self, a: _Agent, spec: TaskSpec, cube: _Cube | None, slot: _Slot | None, duration):
        rc = self.config.robot
        if spec.type == "pause":
            return [_Phase("wait", float(duration), False)], 0.0
        planning = _lognormal(a.rng, rc.planning_time.mean, rc.planning_time.std)
        phases = [_Phase("wait", planning, False)]
        q_now = self._q.copy()

        def move_phase(mv: JointMove) -> _Phase:
            return _Phase("move", mv.duration, True, apply=lambda f, mv=mv: self._robot_to(mv.at(f)),
                          length=mv.path_length)

        if spec.type == "goto":
            phases.append(move_phase(self._kin.move(q_now, self._kin.home)))
            return phases, planning
        target = cube.home if cube is not None else slot.pos
        q_app, q_grasp = self._reach_targets(a.name, target, self.config.cube_size)
        fail = spec.type == "pick" and a.rng.random() < rc.failure_probability
        mv_go = self._kin.move(q_now, q_app)
        mv_down = self._kin.move(q_app, q_grasp, tcp_velocity=rc.speed.tcp_velocity)
        mv_up = self._kin.move(q_grasp, q_app, tcp_velocity=rc.speed.tcp_velocity)
        phases += [move_phase(mv_go), move_phase(mv_down)]
        if spec.type == "pick":
            phases.append(_Phase("dwell", rc.grasp_time, True, on_end=lambda: self._grasp(a, cube, fail)))
        else:
            phases.append(_Phase("dwell", rc.release_time, True, on_end=lambda: self._release(a, slot)))
        phases.append(move_phase(mv_up))
        return phases, planning

    def _plan_human(self, a: _Agent, spec: TaskSpec, cube: _Cube | None, slot: _Slot | None, duration):
        """Human phases. A pick reaches the cube, grasps it and lifts it a little: the task ends
        with the cube in hand where it was grasped (a failed grasp withdraws the empty hand to
        rest instead). A place starts wherever the hand is (after a pick: at the cube's old spot),
        carries the cube to the release slot, lets go and withdraws the hand to rest. go_home
        moves to rest from wherever the human is."""
        hc = self.config.human
        rng = a.rng
        if spec.type == "pause":
            return [_Phase("wait", float(duration), False)], 0.0
        reaction = _lognormal(rng, hc.reaction_time.mean, hc.reaction_time.std)
        speed = _lognormal(rng, 1.0, hc.speed_cv)
        phases = [_Phase("wait", reaction, False)]
        home = self._hk.home_posture()
        start = self._posture

        def move_phase(a_: Posture, b_: Posture, lift: float = hc.lift) -> _Phase:
            d = float(np.linalg.norm(np.asarray(b_.hand) - np.asarray(a_.hand)))
            t = fitts_time(d, hc.fitts.a, hc.fitts.b, hc.fitts.width) * speed
            t = max(t, abs(b_.hip_x - a_.hip_x) / hc.step_speed)
            lift = min(lift, 0.5 * d)
            length = hand_path_length(a_, b_, lift)
            return _Phase("move", t, True, apply=lambda f: self._human_to(interpolate(a_, b_, min_jerk(f), lift)),
                          length=lambda f: length * min_jerk(f))

        if spec.type == "goto":
            phases.append(move_phase(start, home))
            return phases, reaction
        target = cube.home if cube is not None else slot.pos
        goal = self._reach_targets(a.name, target, self.config.cube_size)
        if spec.type == "pick":
            dwell = _lognormal(rng, hc.grasp_time.mean, hc.grasp_time.std)
            fail = rng.random() < hc.failure_probability
            phases += [move_phase(start, goal),
                       _Phase("dwell", dwell, False, on_end=lambda: self._grasp(a, cube, fail))]
            if fail:
                phases.append(move_phase(goal, home))
            else:
                # Straight up (no arc): the cube leaves the table vertically.
                lifted = Posture(goal.hip_x, goal.lean, (goal.hand[0], goal.hand[1], goal.hand[2] + hc.pick_lift))
                phases.append(move_phase(goal, lifted, lift=0.0))
            return phases, reaction
        dwell = _lognormal(rng, hc.release_time.mean, hc.release_time.std)
        phases += [move_phase(start, goal), _Phase("dwell", dwell, False, on_end=lambda: self._release(a, slot)),
                   move_phase(goal, home)]
        return phases, reaction

    def _grasp(self, a: _Agent, cube: _Cube, fail: bool) -> None:
        cube.reserved_by = None
        if fail:
            a.running.failed = "grasp failed"
            return
        cube.where, cube.holder = "held", a.name
        a.holding = cube.id
        a.running.cube = cube.id

    def _release(self, a: _Agent, slot: _Slot) -> None:
        cube = self._cubes[a.holding]
        cube.where, cube.holder, cube.slot = "placed", None, slot.id
        slot.occupant, slot.reserved_by = cube.id, None
        a.holding = None
        p.resetBasePositionAndOrientation(cube.body, slot.pos, (0, 0, 0, 1), **self._c())

    # --- kinematics ----------------------------------------------------------------------------
    def _set_robot(self, q: np.ndarray) -> None:
        p.resetJointStatesMultiDof(self._robot, self._joints, [[float(v)] for v in q], **self._c())
        self._link_centers = None  # bounding spheres moved with the links

    def _robot_to(self, q: np.ndarray) -> None:
        self._q = q
        self._set_robot(q)
        self._zone_dirty = True
        held = self._agents[self.robot_name].holding
        if held is not None:
            tcp = self.tcp_position()
            p.resetBasePositionAndOrientation(self._cubes[held].body, (tcp[0], tcp[1], tcp[2] - 0.01),
                                              (0, 0, 0, 1), **self._c())

    def _set_human(self, posture: Posture) -> None:
        hc = self.config.human
        c = self._c()
        pose = self._hk.pose(posture)
        self._hand_now = pose.hand
        ax = pose.chest_axis
        # Torso capsule: its straight part starts a radius above the hip.
        torso_c = pose.hip + ax * (hc.torso.radius + hc.torso.length / 2)
        orn = _quat_z_to(ax)
        p.resetBasePositionAndOrientation(self._h_torso, torso_c.tolist(), orn, **c)
        p.resetBasePositionAndOrientation(self._h_head, pose.head.tolist(), orn, **c)
        se = pose.elbow - pose.shoulder
        p.resetBasePositionAndOrientation(self._h_upper, ((pose.shoulder + pose.elbow) / 2).tolist(), _quat_z_to(se), **c)
        eh = pose.hand - pose.elbow
        n = float(np.linalg.norm(eh))
        wrist = pose.elbow + eh * (hc.forearm.length / self._hk.l2) if n > 1e-9 else pose.elbow
        p.resetBasePositionAndOrientation(self._h_fore, ((pose.elbow + wrist) / 2).tolist(), _quat_z_to(eh), **c)
        p.resetBasePositionAndOrientation(self._h_hand, pose.hand.tolist(), (0, 0, 0, 1), **c)
        self._part_center = np.array([torso_c, pose.head, (pose.shoulder + pose.elbow) / 2,
                                      (pose.elbow + wrist) / 2, pose.hand])
        leg_half = (hc.hip_height - 0.12) / 2 + 0.06
        for side, leg in zip((-1, 1), self._h_legs):
            p.resetBasePositionAndOrientation(
                leg, (pose.hip[0] + side * 0.09, pose.hip[1], leg_half), (0, 0, 0, 1), **c
            )
        ls = pose.left_shoulder
        p.resetBasePositionAndOrientation(self._h_left, (ls[0] - 0.03, ls[1], ls[2] - 0.27), (0, 0, 0, 1), **c)
        held = self._agents[self.human_name].holding if hasattr(self, "_agents") else None
        if held is not None:
            s = self.config.cube_size
            hp = pose.hand
            p.resetBasePositionAndOrientation(self._cubes[held].body,
                                              (hp[0], hp[1], hp[2] - hc.hand_radius - s / 2), (0, 0, 0, 1), **c)

    def _human_to(self, posture: Posture) -> None:
        self._posture = posture
        self._set_human(posture)
        self._zone_dirty = True

    # --- safety --------------------------------------------------------------------------------
    def _init_link_spheres(self) -> None:
        """Bounding sphere of each robot link that has collision geometry, centred on the link's
        frame origin so that it holds in any orientation: radius = farthest corner of the link's
        world AABB (taken at the current pose) from that origin."""
        c = self._c()
        links, radii = [], []
        for link in self._robot_links:
            if not p.getCollisionShapeData(self._robot, link, **c):
                continue
            lo, hi = (np.asarray(v) for v in p.getAABB(self._robot, link, **c))
            origin = np.asarray(p.getLinkState(self._robot, link, computeForwardKinematics=True, **c)[4])
            corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
            links.append(link)
            radii.append(float(np.linalg.norm(corners - origin, axis=1).max()))
        self._sphere_links = links
        self._sphere_radius = np.array(radii)
        self._link_centers = None

    def _robot_spheres(self) -> np.ndarray:
        if self._link_centers is None:
            states = p.getLinkStates(self._robot, self._sphere_links, computeForwardKinematics=True, **self._c())
            self._link_centers = np.array([st[4] for st in states])
        return self._link_centers

    def _query_distance(self, cutoff: float) -> float:
        """Exact minimum human-robot distance (pybullet getClosestPoints) up to `cutoff`. Bounding
        spheres give a lower bound per human part first, so parts that cannot be within the
        cutoff (the common case) cost no collision query."""
        centers = self._robot_spheres()
        gaps = (np.linalg.norm(self._part_center[:, None, :] - centers[None, :, :], axis=2)
                - self._sphere_radius[None, :] - self._part_radius[:, None]).min(axis=1)
        best = cutoff
        c = self._c()
        for i in np.argsort(gaps):
            if gaps[i] >= best:
                break
            for pt in p.getClosestPoints(self._part_bodies[i], self._robot, best, **c):
                if pt[8] < best:
                    best = pt[8]
        return max(best, 0.0)

    def _query_distance_exhaustive(self, cutoff: float) -> float:
        """Reference for tests: every part against the robot, no culling."""
        best = cutoff
        for body in self._part_bodies:
            for pt in p.getClosestPoints(body, self._robot, cutoff, **self._c()):
                best = min(best, pt[8])
        return max(best, 0.0)

    def _update_zone(self) -> None:
        if not self._zone_dirty:
            return
        s = self.config.safety
        d = self._query_distance(s.orange_distance)
        was_red = self._zone == ZONE_RED
        if d < s.red_distance:
            self._zone, self._scale = ZONE_RED, 0.0
        elif d < s.orange_distance:
            self._zone, self._scale = ZONE_ORANGE, s.orange_scale
        else:
            self._zone, self._scale = ZONE_GREEN, 1.0
        if was_red and self._zone != ZONE_RED and s.resume_delay > 0:
            self._resume_k = self._k + int(round(s.resume_delay / self.dt))
        self._human_scale = self._human_caution.get(self._zone, 1.0)
        self._zone_dirty = False

    # --- stepping ------------------------------------------------------------------------------
    def _step(self) -> list[TaskEvent]:
        dt = self.dt
        scale = self._robot_scale()  # the monitor's reading from the current geometry
        self._k += 1
        finished = []
        timeout = self.config.sim.task_timeout
        for a in self._agents.values():
            r = a.running
            if r is None:
                continue
            self._progress(a, r, dt, scale if a.kind == "robot" else self._human_scale)
            if r.index >= len(r.phases):
                finished.append(a)
            elif not r.wait_only and (self._k - r.k_start) * dt > timeout + 1e-9:
                r.failed = "timeout"
                finished.append(a)
        self._update_zone()
        return [self._finish(a) for a in finished]

    def _progress(self, a: _Agent, r: _Running, dt: float, scale: float) -> None:
        budget = dt
        last: tuple[_Phase, float] | None = None
        while budget > 1e-12 and r.index < len(r.phases):
            ph = r.phases[r.index]
            rate = scale if ph.scaled else 1.0
            if rate <= 0.0:
                break
            need = (ph.duration - r.tau) / rate  # wall-clock (sim) seconds to finish this phase
            if budget >= need - 1e-12:
                budget -= max(need, 0.0)
                if ph.apply is not None:
                    ph.apply(1.0)
                last = None
                if ph.on_end is not None:
                    ph.on_end()
                r.index += 1
                r.tau = 0.0
            else:
                r.tau += budget * rate
                budget = 0.0
                last = (ph, r.tau / ph.duration if ph.duration > 0 else 1.0)
        if last is not None and last[0].apply is not None:
            last[0].apply(last[1])

    def _finish(self, a: _Agent) -> TaskEvent:
        r = a.running
        length = 0.0
        for i, ph in enumerate(r.phases):
            if ph.length is None:
                continue
            if i < r.index:
                length += ph.length(1.0)
            elif i == r.index and ph.duration > 0:
                length += ph.length(min(r.tau / ph.duration, 1.0))
        # Free what the task reserved but did not use.
        if r.cube is not None:
            cube = self._cubes[r.cube]
            if cube.reserved_by == a.name:
                cube.reserved_by = None
        if r.slot is not None:
            for s in self._slots[a.name]:
                if s.id == r.slot and s.reserved_by == a.name:
                    s.reserved_by = None
        t_start = self._epoch + r.k_start * self.dt
        t_end = self.now
        ev = TaskEvent(
            task_id=r.handle.task_id,
            agent=a.name,
            task=r.spec.name,
            type=r.spec.type,
            t_start=t_start,
            t_end=t_end,
            duration=(self._k - r.k_start) * self.dt,
            outcome=0 if r.failed else 1,
            path_length=length,
            planning_time=r.planning_time,
            cube=r.handle.cube,
            slot=r.handle.slot,
            reason=r.failed,
        )
        r.handle._event = ev
        a.running = None
        a.status = STATUS_UNDETERMINED
        return ev

    # --- rendering -----------------------------------------------------------------------------
    def render_rgb(self, width: int = 960, height: int = 600, *, yaw: float | None = None,
                   pitch: float | None = None, distance: float | None = None,
                   target: tuple[float, float, float] | None = None) -> np.ndarray:
        """RGB image (height x width x 3, uint8) from pybullet's CPU TinyRenderer."""
        if not (16 <= width <= 4096 and 16 <= height <= 4096):
            raise ValueError(f"image size {width}x{height} outside 16..4096")
        rc = self.config.render
        with self._lock:
            self._check_open()
            view = p.computeViewMatrixFromYawPitchRoll(
                cameraTargetPosition=target or rc.camera_target,
                distance=distance or rc.camera_distance,
                yaw=rc.camera_yaw if yaw is None else yaw,
                pitch=rc.camera_pitch if pitch is None else pitch,
                roll=0, upAxisIndex=2,
            )
            proj = p.computeProjectionMatrixFOV(rc.fov, width / height, 0.05, 20.0)
            img = p.getCameraImage(width, height, view, proj, renderer=p.ER_TINY_RENDERER,
                                   shadow=1, lightDirection=(0.6, -1.0, 2.0), **self._c())
        rgba = np.reshape(np.asarray(img[2], dtype=np.uint8), (height, width, 4))
        return rgba[:, :, :3].copy()

    def render_png(self, width: int = 960, height: int = 600, annotate: bool = True, **camera) -> bytes:
        """PNG bytes of the scene; `annotate` writes time, zone, speed scale and tasks on it."""
        from PIL import Image, ImageDraw, ImageFont

        rgb = self.render_rgb(width, height, **camera)
        im = Image.fromarray(rgb)
        if annotate:
            st = self.state()
            sf = self.config.safety
            zone = st["safety"]["zone"]
            zcol = {"green": (20, 140, 40), "orange": (225, 115, 0), "red": (210, 20, 20)}[zone]
            lines = [
                (f"t = {st['sim_time']:.2f} s   zone {zone.upper()}   robot speed "
                 f"{st['safety']['speed_scale'] * 100:.0f} %   min human-robot distance "
                 f"{st['safety']['min_distance']:.2f} m", zcol),
            ]
            for name, ag in st["agents"].items():
                what = ag["task"] or ag["status"]
                held = f"  (holding {ag['holding']})" if ag["holding"] else ""
                lines.append((f"{name}: {what}{held}", (25, 25, 25)))
            lines.append((f"red < {sf.red_distance:.2f} m: stop   orange < {sf.orange_distance:.2f} m: "
                          f"{sf.orange_scale * 100:.0f} % speed   beyond: 100 %", (90, 90, 90)))
            size = max(10, min(22, height // 38))
            try:
                font = ImageFont.load_default(size=size)
            except TypeError:  # Pillow < 10.1 has only the fixed bitmap font
                font = ImageFont.load_default()
            d = ImageDraw.Draw(im, "RGBA")
            pad, step = 6, size + 5
            box_w = max(d.textlength(text, font=font) for text, _ in lines) + 2 * pad
            d.rectangle((0, 0, box_w, pad * 2 + step * len(lines)), fill=(255, 255, 255, 200))
            for i, (text, col) in enumerate(lines):
                d.text((pad, pad + i * step), text, fill=col, font=font)
        buf = io.BytesIO()
        im.save(buf, format="PNG")
        return buf.getvalue()
