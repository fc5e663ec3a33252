"""How the agents move: each task becomes a list of phases (wait, move, dwell) planned from the
agent's current pose, with seeded log-normal timings, and a running task advances through its
phases by a time budget scaled by the safety monitor's speed factor.

Robot: a seeded planning pause, then minimum-jerk joint moves to the approach pose above the
target, down, grasp/release, and back up (a pick ends above the grasped cube, a place above its
slot). Human: a seeded reaction, then Fitts'-law hand moves on a small arc; a pick ends with the
cube lifted where it was grasped, a place withdraws the hand to rest. A held cube follows the
TCP / hand."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .config import CellConfig
from .errors import ConfigError
from .human import Posture, fitts_time, hand_path_length, interpolate, min_jerk
from .robot import JointMove
from .scene import Cube, Scene, Slot, Stock
from .tasks import TaskHandle, TaskSpec

_EPS = 1e-12  # time left in a step or a phase below which it counts as used up


@dataclass
class Phase:
    kind: str  # wait | move | dwell
    duration: float
    scaled: bool  # progress scaled by the agent's speed factor
    apply: Callable[[float], None] | None = None  # pose at fraction in [0, 1]
    on_end: Callable[["TaskRun"], None] | None = None
    length: Callable[[float], float] | None = None  # path length at fraction


@dataclass
class TaskRun:
    """A running task: its phases and how far it has got."""

    handle: TaskHandle
    spec: TaskSpec
    phases: list[Phase]
    k_start: int
    planning_time: float
    index: int = 0
    tau: float = 0.0  # nominal seconds into the current phase
    failed: str | None = None
    cube: str | None = None  # reserved at start
    slot: str | None = None
    wait_only: bool = False

    @property
    def done(self) -> bool:
        return self.index >= len(self.phases)

    @property
    def phase(self) -> str | None:
        return self.phases[self.index].kind if self.index < len(self.phases) else None

    def advance(self, dt: float, scale: float) -> None:
        """Spend `dt` seconds on the phases; a scaled phase progresses at `scale` of its speed."""
        budget = dt
        last: tuple[Phase, float] | None = None
        while budget > _EPS and self.index < len(self.phases):
            ph = self.phases[self.index]
            rate = scale if ph.scaled else 1.0
            if rate <= 0.0:
                break
            need = (ph.duration - self.tau) / rate  # wall-clock (sim) seconds to finish this phase
            if budget >= need - _EPS:
                budget -= max(need, 0.0)
                if ph.apply is not None:
                    ph.apply(1.0)
                last = None
                if ph.on_end is not None:
                    ph.on_end(self)
                self.index += 1
                self.tau = 0.0
            else:
                self.tau += budget * rate
                budget = 0.0
                last = (ph, self.tau / ph.duration if ph.duration > 0 else 1.0)
        if last is not None and last[0].apply is not None:
            last[0].apply(last[1])

    def path_length(self) -> float:
        """Metres the TCP / hand has travelled so far."""
        length = 0.0
        for i, ph in enumerate(self.phases):
            if ph.length is None:
                continue
            if i < self.index:
                length += ph.length(1.0)
            elif i == self.index and ph.duration > 0:
                length += ph.length(min(self.tau / ph.duration, 1.0))
        return length


def lognormal(rng: np.random.Generator, mean: float, std: float) -> float:
    if std <= 0.0:
        return float(mean)
    s2 = math.log(1.0 + (std / mean) ** 2)
    return float(rng.lognormal(math.log(mean) - s2 / 2.0, math.sqrt(s2)))


class Mover:
    """What robot and human share: the cube in hand, grasp and release, the pause task."""

    kind = ""

    def __init__(self, name: str, scene: Scene, moved: Callable[[], None]):
        self.name, self.scene, self._moved = name, scene, moved
        self.held: Cube | None = None

    def plan(self, spec: TaskSpec, cube: Cube | None, slot: Slot | None, duration: float | None,
             rng: np.random.Generator) -> tuple[list[Phase], float]:
        """Phases of `spec` from the current pose, and the planning/reaction time among them."""
        if spec.type == "pause":
            return [Phase("wait", float(duration), False)], 0.0
        target = cube.home if cube is not None else slot.pos if slot is not None else None
        return self._plan(spec, target, cube, slot, rng)

    def _plan(self, spec, target, cube, slot, rng) -> tuple[list[Phase], float]:
        raise NotImplementedError

    def reach(self, cube_center):
        """The pose(s) that grasp a cube centred at `cube_center` (ValueError if out of reach)."""
        raise NotImplementedError

    def position(self) -> np.ndarray:
        raise NotImplementedError

    def _grasp(self, cube: Cube, fail: bool) -> Callable[[TaskRun], None]:
        def grasp(run: TaskRun) -> None:
            cube.reserved_by = None
            if fail:
                run.failed = "grasp failed"
                return
            cube.where, cube.holder = "held", self.name
            self.held = cube
        return grasp

    def _release(self, slot: Slot) -> Callable[[TaskRun], None]:
        def release(run: TaskRun) -> None:
            cube = self.held
            cube.where, cube.holder, cube.slot = "placed", None, slot.id
            slot.occupant, slot.reserved_by = cube.id, None
            self.held = None
            self.scene.shapes.move(cube.body, slot.pos)
        return release


class RobotMotion(Mover):
    kind = "robot"

    def __init__(self, scene: Scene, cfg: CellConfig, moved: Callable[[], None]):
        super().__init__(cfg.robot.name, scene, moved)
        self.cfg, self.kin = cfg.robot, scene.robot.kinematics
        self.q = self.kin.home.copy()

    def reset(self) -> None:
        self.held = None
        self.to(self.kin.home.copy())

    def to(self, q: np.ndarray) -> None:
        self.q = q
        self.scene.robot.set(q)
        self._moved()
        if self.held is not None:
            tcp = self.scene.robot.tcp_position()
            self.scene.shapes.move(self.held.body, (tcp[0], tcp[1], tcp[2] - self.cfg.grasp_offset))

    def position(self) -> np.ndarray:
        return np.asarray(self.scene.robot.tcp_position())

    def reach(self, cube_center) -> tuple[np.ndarray, np.ndarray]:
        """Joints at the approach pose above the cube and at the grasp."""
        x, y, z = cube_center
        grasp = np.array([x, y, z + self.cfg.grasp_offset])
        approach = grasp + np.array([0.0, 0.0, self.cfg.approach_height])
        return self.kin.ik(approach), self.kin.ik(grasp)

    def snapshot(self) -> dict:
        return {"position": list(self.scene.robot.tcp_position()), "joints": [float(v) for v in self.q],
                "axis": float(self.q[0])}

    def _move(self, mv: JointMove) -> Phase:
        return Phase("move", mv.duration, True, apply=lambda f: self.to(mv.at(f)), length=mv.path_length)

    def _plan(self, spec, target, cube, slot, rng):
        rc, kin = self.cfg, self.kin
        planning = lognormal(rng, rc.planning_time.mean, rc.planning_time.std)
        phases = [Phase("wait", planning, False)]
        q_now = self.q.copy()
        if spec.type == "goto":
            phases.append(self._move(kin.move(q_now, kin.home)))
            return phases, planning
        q_app, q_grasp = self.reach(target)
        fail = spec.type == "pick" and rng.random() < rc.failure_probability
        mv_go = kin.move(q_now, q_app)
        mv_down = kin.move(q_app, q_grasp, tcp_velocity=rc.speed.tcp_velocity)
        mv_up = kin.move(q_grasp, q_app, tcp_velocity=rc.speed.tcp_velocity)
        phases += [self._move(mv_go), self._move(mv_down)]
        if spec.type == "pick":
            phases.append(Phase("dwell", rc.grasp_time, True, on_end=self._grasp(cube, fail)))
        else:
            phases.append(Phase("dwell", rc.release_time, True, on_end=self._release(slot)))
        phases.append(self._move(mv_up))
        return phases, planning


class HumanMotion(Mover):
    kind = "human"

    def __init__(self, scene: Scene, cfg: CellConfig, moved: Callable[[], None]):
        super().__init__(cfg.human.name, scene, moved)
        self.cfg, self.cube_size, self.kin = cfg.human, cfg.cube_size, scene.human.kinematics
        self.posture = self.kin.home_posture()
        self.hand = np.asarray(self.posture.hand)

    def reset(self) -> None:
        self.held = None
        self.to(self.kin.home_posture())

    def to(self, posture: Posture) -> None:
        self.posture = posture
        pose = self.kin.pose(posture)
        self.hand = pose.hand
        self.scene.human.set(pose)
        if self.held is not None:
            hp = pose.hand
            self.scene.shapes.move(self.held.body, (hp[0], hp[1], hp[2] - self.cfg.hand_radius - self.cube_size / 2))
        self._moved()

    def position(self) -> np.ndarray:
        return np.asarray(self.hand)

    def reach(self, cube_center) -> Posture:
        """Posture with the hand on top of the cube."""
        x, y, z = cube_center
        return self.kin.posture_for((x, y, z + self.cube_size / 2 + self.cfg.hand_radius))

    def snapshot(self) -> dict:
        return {"position": [float(v) for v in self.hand], "hip_x": float(self.posture.hip_x),
                "lean": float(self.posture.lean)}

    def _move(self, a: Posture, b: Posture, speed: float, lift: float) -> Phase:
        hc = self.cfg
        d = float(np.linalg.norm(np.asarray(b.hand) - np.asarray(a.hand)))
        t = fitts_time(d, hc.fitts.a, hc.fitts.b, hc.fitts.width) * speed
        t = max(t, abs(b.hip_x - a.hip_x) / hc.step_speed)
        lift = min(lift, 0.5 * d)
        length = hand_path_length(a, b, lift)
        return Phase("move", t, True, apply=lambda f: self.to(interpolate(a, b, min_jerk(f), lift)),
                     length=lambda f: length * min_jerk(f))

    def _plan(self, spec, target, cube, slot, rng):
        hc = self.cfg
        reaction = lognormal(rng, hc.reaction_time.mean, hc.reaction_time.std)
        speed = lognormal(rng, 1.0, hc.speed_cv)
        phases = [Phase("wait", reaction, False)]
        home, start = self.kin.home_posture(), self.posture
        if spec.type == "goto":
            phases.append(self._move(start, home, speed, hc.lift))
            return phases, reaction
        goal = self.reach(target)
        if spec.type == "pick":
            dwell = lognormal(rng, hc.grasp_time.mean, hc.grasp_time.std)
            fail = rng.random() < hc.failure_probability
            phases += [self._move(start, goal, speed, hc.lift),
                       Phase("dwell", dwell, False, on_end=self._grasp(cube, fail))]
            if fail:
                phases.append(self._move(goal, home, speed, hc.lift))
            else:
                # Straight up (no arc): the cube leaves the table vertically.
                lifted = Posture(goal.hip_x, goal.lean, (goal.hand[0], goal.hand[1], goal.hand[2] + hc.pick_lift))
                phases.append(self._move(goal, lifted, speed, 0.0))
            return phases, reaction
        dwell = lognormal(rng, hc.release_time.mean, hc.release_time.std)
        phases += [self._move(start, goal, speed, hc.lift), Phase("dwell", dwell, False, on_end=self._release(slot)),
                   self._move(goal, home, speed, hc.lift)]
        return phases, reaction


def check_reach(movers: dict[str, Mover], catalogue: dict[str, TaskSpec], stock: Stock) -> None:
    """Fail at start-up, with the offending slot named, if the geometry puts a cube or release slot
    out of reach of an agent that must handle it (instead of failing mid-plan)."""
    for cube in stock.cubes.values():
        agents = [a for spec in catalogue.values() if spec.type == "pick" and spec.color == cube.color
                  for a in spec.agents]
        for agent in agents:
            try:
                movers[agent].reach(cube.home)
            except ValueError as exc:
                raise ConfigError(f"cube {cube.id}: {exc}") from None
    for agent, mover in movers.items():
        for slot in stock.slots[agent]:
            try:
                mover.reach(slot.pos)
            except ValueError as exc:
                raise ConfigError(f"release slot {slot.id}: {exc}") from None
