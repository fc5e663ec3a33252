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

`Cell` is the front: it owns the clock, the agents' task state and the lock, over the world
(sim/scene.py), the agents' motions (sim/motion.py), the monitor (sim/safety.py) and the pictures
(sim/render.py).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from . import render
from .config import CellConfig, load_config
from .errors import NothingToWaitForError, SimError, TaskNotAllowedError, UndeterminedAgentError, UnknownAgentError
from .human import Posture
from .motion import HumanMotion, Mover, RobotMotion, TaskRun, check_reach
from .safety import SafetyMonitor
from .scene import Scene
from .tasks import (
    STATUS_BUSY,
    STATUS_IDLE,
    STATUS_UNDETERMINED,
    TaskEvent,
    TaskHandle,
    TaskSpec,
    build_catalogue,
    check_start,
    tasks_of,
)

_TIMEOUT_SLACK = 1e-9  # a task ends by timeout only once its time exceeds the limit beyond rounding


@dataclass
class _Agent:
    mover: Mover
    rng: np.random.Generator
    status: str = STATUS_UNDETERMINED
    running: TaskRun | None = None

    @property
    def name(self) -> str:
        return self.mover.name

    @property
    def holding(self) -> str | None:
        return self.mover.held.id if self.mover.held is not None else None


class Cell:
    """Simulated workcell. See the module docstring for the time and safety rules.

    Parameters: `config_path` (None: the packaged sim/cell.yaml), `seed` (same seed and same calls
    give the same durations), `epoch` (added to every reported time), `gui` (open pybullet's GUI;
    needs a display), `config` (a CellConfig instead of a file)."""

    def __init__(self, config_path: str | Path | None = None, seed: int = 0, epoch: float = 0.0,
                 gui: bool = False, config: CellConfig | None = None):
        self.config = cfg = config if config is not None else load_config(config_path)
        self.dt = cfg.sim.time_step
        self._lock = threading.RLock()
        self._seed, self._epoch, self._k, self._next_task_id = int(seed), float(epoch), 0, 1
        self.robot_name, self.human_name = cfg.robot.name, cfg.human.name
        self.tasks: dict[str, TaskSpec] = build_catalogue(self.robot_name, self.human_name)
        self._closed = True  # nothing to close until the scene exists (Scene cleans up after itself)
        self._scene = Scene(cfg, gui)
        self._closed = False
        try:
            self._safety = SafetyMonitor(self._scene, cfg, self.dt)
            self._robot = RobotMotion(self._scene, cfg, self._safety.robot_moved)
            self._human = HumanMotion(self._scene, cfg, self._safety.human_moved)
            self._movers: dict[str, Mover] = {self.robot_name: self._robot, self.human_name: self._human}
            check_reach(self._movers, self.tasks, self._scene.stock)
        except Exception:
            self.close()
            raise
        self._agents: dict[str, _Agent] = {}
        self.reset(seed=seed, epoch=epoch)

    # --- lifecycle -----------------------------------------------------------------------------
    def close(self) -> None:
        with self._lock:
            if getattr(self, "_closed", True):
                return
            self._closed = True
            self._scene.close()

    def __enter__(self) -> "Cell":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass

    def _check_open(self) -> None:
        if self._closed:
            raise SimError("the cell has been closed")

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
                epoch = self.now if self._agents else self._epoch
            self._epoch = float(epoch)
            self._k = 0
            if seed is not None or not self._agents:
                self._seed = int(self._seed if seed is None else seed)
                streams = [np.random.default_rng(s) for s in np.random.SeedSequence(self._seed).spawn(2)]
            else:
                streams = [a.rng for a in self._agents.values()]
            self._agents = {name: _Agent(mover, rng) for (name, mover), rng in zip(self._movers.items(), streams)}
            self._scene.stock.reset()
            for mover in self._movers.values():
                mover.reset()
            self._safety.reset()
            self._safety.update(self._k)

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
        return tasks_of(self.tasks, agent)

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
        return self._safety.zone

    @property
    def speed_scale(self) -> float:
        """The robot's speed factor now (0 during a protective stop and its restart delay)."""
        return self._safety.robot_scale(self._k)

    def holding(self, agent: str) -> str | None:
        return self._agent(agent).holding

    def min_distance(self, cutoff: float | None = None) -> float:
        """Minimum distance (m) between the human's body and the robot's links, or `cutoff`
        (default `safety.report_distance`) if everything is farther than that."""
        with self._lock:
            return self._safety.distance(self.config.safety.report_distance if cutoff is None else cutoff)

    def tcp_position(self) -> tuple[float, float, float]:
        return self._scene.robot.tcp_position()

    def hand_position(self) -> tuple[float, float, float]:
        return tuple(float(v) for v in self._human.hand)

    def state(self) -> dict[str, Any]:
        """Snapshot as plain JSON-able data: time, safety, both agents, every cube."""
        with self._lock:
            self._check_open()
            agents = {}
            for a in self._agents.values():
                r = a.running
                agents[a.name] = {"status": a.status, "task": r.spec.name if r else None,
                                  "task_id": r.handle.task_id if r else None, "phase": r.phase if r else None,
                                  "holding": a.holding, **a.mover.snapshot()}
            safety = {"zone": self.zone, "speed_scale": self.speed_scale, "min_distance": self.min_distance()}
            return {"now": self.now, "sim_time": self.sim_time, "safety": safety, "agents": agents,
                    **self._scene.stock.snapshot()}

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

    def await_decision(self, agent: str) -> None:
        """An idle agent becomes undetermined again, so time holds until it gets a task or is declared
        idle anew. For a driver that learns asynchronously what a task's end released: an agent idle
        only until another agent's task ends must not watch the cell run on while its next task is
        on the way (at hundreds of times real time a message's milliseconds are seconds of cell)."""
        with self._lock:
            self._check_open()
            a = self._agent(agent)
            if a.status == STATUS_IDLE:
                a.status = STATUS_UNDETERMINED

    def start_task(self, agent: str, task_name: str, duration: float | None = None) -> TaskHandle:
        """Start `task_name` for `agent` now. The cube or release slot is the free one nearest to
        the agent's hand/TCP. `duration` is only for the `wait` task (seconds to stand still).

        Raises UnknownAgentError, UnknownTaskError, TaskNotAllowedError (agent cannot do it, is
        busy, empty hand for a place, full hand for a pick, wrong colour in hand) or
        NoFreeSlotError (no such cube left / release area full)."""
        with self._lock:
            self._check_open()
            a = self._agent(agent)
            held = a.mover.held
            spec = check_start(self.tasks, agent, task_name, duration, a.running and a.running.handle,
                               (held.id, held.color) if held else None, self.config.sim.task_timeout)
            stock, cube, slot = self._scene.stock, None, None
            if spec.type == "pick":
                cube = stock.nearest_cube(agent, spec.color, a.mover.position())
            elif spec.type == "place":
                slot = stock.nearest_slot(agent, a.mover.position())
            handle = TaskHandle(self._next_task_id, agent, task_name, self.now,
                                cube.id if cube else (a.holding if slot else None),
                                cube.id if cube else (slot.id if slot else None))
            phases, planning = a.mover.plan(spec, cube, slot, duration, a.rng)
            # Reserve only once planning has succeeded, so a failure leaves nothing half-claimed.
            if cube is not None:
                cube.reserved_by = agent
            if slot is not None:
                slot.reserved_by = agent
            handle.planning_time = planning
            self._next_task_id += 1
            a.running = TaskRun(handle, spec, phases, self._k, planning, cube=cube.id if cube else None,
                                slot=slot.id if slot else None, wait_only=spec.type == "pause")
            a.status = STATUS_BUSY
            return handle

    def _check_not_busy(self, name: str) -> None:
        a = self._agents[name]
        if a.status == STATUS_BUSY:
            raise TaskNotAllowedError(f"{a.name} is executing {a.running.spec.name}; cannot pose it")

    def pose_human(self, hand: tuple[float, float, float], hip_x: float | None = None,
                   lean: float | None = None) -> str:
        """Put the (not busy) human's hand at `hand`, stepping/leaning as needed unless `hip_x` /
        `lean` are given; returns the safety zone that results. For tests and what-if queries;
        time does not move."""
        with self._lock:
            self._check_open()
            self._check_not_busy(self.human_name)
            human = self._human
            target = tuple(float(v) for v in hand)
            if len(target) != 3 or not all(math.isfinite(v) for v in target):
                raise ValueError(f"hand must be three finite coordinates, got {hand!r}")
            if hip_x is None and lean is None:
                posture = human.kin.posture_for(target)
            else:
                posture = Posture(human.posture.hip_x if hip_x is None else float(hip_x),
                                  0.0 if lean is None else float(lean), target)
            human.to(posture)
            self._safety.update(self._k)
            return self.zone

    def pose_robot(self, joints) -> str:
        """Set the (not busy) robot's joints [axis, 6 arm joints]; returns the resulting zone."""
        with self._lock:
            self._check_open()
            self._check_not_busy(self.robot_name)
            q = np.asarray(joints, dtype=float)
            if q.shape != (7,) or not np.all(np.isfinite(q)):
                raise ValueError(f"joints must be 7 finite values [axis, 6 arm joints], got {joints!r}")
            if not 0.0 <= q[0] <= self.config.robot.rail.travel:
                raise ValueError(f"axis position {q[0]} outside [0, {self.config.robot.rail.travel}]")
            self._robot.to(q)
            self._safety.update(self._k)
            return self.zone

    def robot_ik(self, tcp: tuple[float, float, float]) -> list[float]:
        """Joints [axis, 6 arm joints] that put the TCP at `tcp` with the tool pointing down
        (ValueError if out of reach)."""
        with self._lock:
            return [float(v) for v in self._robot.kin.ik(tuple(float(v) for v in tcp))]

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

    # --- time ----------------------------------------------------------------------------------
    def advance_until_event(self, max_sim_time: float | None = None) -> list[TaskEvent]:
        """Step the world until at least one task ends, and return the events of that step.

        `max_sim_time`: at most this many simulated seconds in this call, rounded down to whole
        steps (returns [] if no task ended by then); needed when no task is running (everyone
        idle).
        Raises UndeterminedAgentError if an agent is neither busy nor idle, and
        NothingToWaitForError if no task runs and no limit is given."""
        with self._lock:
            self._check_open()
            max_steps = self._steps_allowed(max_sim_time)
            steps = 0
            while max_steps is None or steps < max_steps:
                events = self._step()
                steps += 1
                if events:
                    return events
            return []

    def _steps_allowed(self, max_sim_time: float | None) -> int | None:
        undetermined = self.undetermined_agents
        if undetermined:
            raise UndeterminedAgentError(
                "time cannot advance: " + ", ".join(undetermined)
                + (" is" if len(undetermined) == 1 else " are")
                + " neither executing a task nor idle; call start_task() or set_idle() first"
            )
        if max_sim_time is None:
            if not any(a.status == STATUS_BUSY for a in self._agents.values()):
                raise NothingToWaitForError("no task is running, so no event can come; start a task or pass max_sim_time")
            return None
        if not (max_sim_time >= 0 and math.isfinite(max_sim_time)):
            raise ValueError(f"max_sim_time must be a finite number >= 0, got {max_sim_time!r}")
        return int(math.floor(max_sim_time / self.dt + 1e-9))

    def _step(self) -> list[TaskEvent]:
        """One time step: every running task advances (the robot's at the monitor's reading from
        the current geometry, the human's at its caution factor), then the monitor reads anew."""
        dt, timeout = self.dt, self.config.sim.task_timeout
        scales = {"robot": self._safety.robot_scale(self._k), "human": self._safety.human_scale}
        self._k += 1
        finished = []
        for a in self._agents.values():
            r = a.running
            if r is None:
                continue
            r.advance(dt, scales[a.mover.kind])
            if r.done:
                finished.append(a)
            elif not r.wait_only and (self._k - r.k_start) * dt > timeout + _TIMEOUT_SLACK:
                r.failed = "timeout"
                finished.append(a)
        self._safety.update(self._k)
        return [self._finish(a) for a in finished]

    def _finish(self, a: _Agent) -> TaskEvent:
        r = a.running
        length = r.path_length()
        self._scene.stock.release_unused(a.name, r.cube, r.slot)
        ev = TaskEvent(
            task_id=r.handle.task_id, agent=a.name, task=r.spec.name, type=r.spec.type,
            t_start=self._epoch + r.k_start * self.dt, t_end=self.now, duration=(self._k - r.k_start) * self.dt,
            outcome=0 if r.failed else 1, path_length=length, planning_time=r.planning_time,
            cube=r.handle.cube, slot=r.handle.slot, reason=r.failed,
        )
        r.handle._event = ev
        a.running = None
        a.status = STATUS_UNDETERMINED
        return ev

    # --- pictures ------------------------------------------------------------------------------
    def render_rgb(self, width: int = 960, height: int = 600, *, yaw: float | None = None,
                   pitch: float | None = None, distance: float | None = None,
                   target: tuple[float, float, float] | None = None) -> np.ndarray:
        """RGB image (height x width x 3, uint8) from pybullet's CPU TinyRenderer."""
        render.check_size(width, height)
        with self._lock:
            self._check_open()
            img = render.camera_image(self._scene.client, self.config.render, width, height,
                                      yaw=yaw, pitch=pitch, distance=distance, target=target)
        return render.to_rgb(img, width, height)

    def render_png(self, width: int = 960, height: int = 600, annotate: bool = True, **camera) -> bytes:
        """PNG bytes of the scene; `annotate` writes time, zone, speed scale and tasks on it."""
        rgb = self.render_rgb(width, height, **camera)
        return render.png(rgb, self.config, self.state() if annotate else None)
