"""Speed and separation monitoring (ISO/TS 15066): the minimum distance between the human's body
and the robot's links picks the zone (red: protective stop, orange: reduced speed, green), the
zone the robot's and the human's speed factors, and a stop ends only `safety.resume_delay` after
the zone has left red."""

from __future__ import annotations

import numpy as np

from ._pybullet import p
from .config import CellConfig
from .scene import Scene

ZONE_GREEN, ZONE_ORANGE, ZONE_RED = "green", "orange", "red"


def link_spheres(scene: Scene) -> tuple[list[int], np.ndarray]:
    """Bounding sphere of each robot link that has collision geometry, centred on the link's frame
    origin so that it holds in any orientation: radius = farthest corner of the link's world AABB
    (taken at the current pose) from that origin. Returns the links and the radii."""
    robot, c = scene.robot.body, {"physicsClientId": scene.client}
    links, radii = [], []
    for link in scene.robot.links:
        if not p.getCollisionShapeData(robot, link, **c):
            continue
        lo, hi = (np.asarray(v) for v in p.getAABB(robot, link, **c))
        origin = np.asarray(p.getLinkState(robot, link, computeForwardKinematics=True, **c)[4])
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        links.append(link)
        radii.append(float(np.linalg.norm(corners - origin, axis=1).max()))
    return links, np.array(radii)


class SafetyMonitor:
    """The zone and speed factors, recomputed (by `update`) only after a body has moved."""

    def __init__(self, scene: Scene, cfg: CellConfig, dt: float):
        self.scene, self.cfg, self.dt = scene, cfg.safety, dt
        self._c = {"physicsClientId": scene.client}
        self._caution = {ZONE_RED: cfg.human.caution.red, ZONE_ORANGE: cfg.human.caution.orange}
        self._links, self._radius = link_spheres(scene)  # at the URDF's zero pose, before any move
        self._centers: np.ndarray | None = None
        self.reset()

    def reset(self) -> None:
        self.zone, self._scale, self.human_scale = ZONE_GREEN, 1.0, 1.0
        self._resume_k = 0
        self._dirty = True

    def robot_moved(self) -> None:
        self._centers = None  # the bounding spheres moved with the links
        self._dirty = True

    def human_moved(self) -> None:
        self._dirty = True

    def robot_scale(self, k: int) -> float:
        """The robot's speed factor at step k: the zone's, but 0 until `safety.resume_delay` has
        passed since the zone last left red (the automatic restart after a protective stop)."""
        return 0.0 if k < self._resume_k else self._scale

    def update(self, k: int) -> None:
        """Zone and speed factors for the current geometry (reached at step k)."""
        if not self._dirty:
            return
        s = self.cfg
        d = self.distance(s.orange_distance)
        was_red = self.zone == ZONE_RED
        if d < s.red_distance:
            self.zone, self._scale = ZONE_RED, 0.0
        elif d < s.orange_distance:
            self.zone, self._scale = ZONE_ORANGE, s.orange_scale
        else:
            self.zone, self._scale = ZONE_GREEN, 1.0
        if was_red and self.zone != ZONE_RED and s.resume_delay > 0:
            self._resume_k = k + int(round(s.resume_delay / self.dt))
        self.human_scale = self._caution.get(self.zone, 1.0)
        self._dirty = False

    def _robot_centers(self) -> np.ndarray:
        if self._centers is None:
            states = p.getLinkStates(self.scene.robot.body, self._links, computeForwardKinematics=True, **self._c)
            self._centers = np.array([st[4] for st in states])
        return self._centers

    def distance(self, cutoff: float) -> float:
        """Exact minimum human-robot distance (pybullet getClosestPoints) up to `cutoff`. Bounding
        spheres give a lower bound per human part first, so parts that cannot be within the
        cutoff (the common case) cost no collision query."""
        human, robot = self.scene.human, self.scene.robot.body
        centers = self._robot_centers()
        gaps = (np.linalg.norm(human.part_centers[:, None, :] - centers[None, :, :], axis=2)
                - self._radius[None, :] - human.part_radius[:, None]).min(axis=1)
        best = cutoff
        for i in np.argsort(gaps):
            if gaps[i] >= best:
                break
            for pt in p.getClosestPoints(human.part_bodies[i], robot, best, **self._c):
                if pt[8] < best:
                    best = pt[8]
        return max(best, 0.0)

    def distance_exhaustive(self, cutoff: float) -> float:
        """Reference for tests: every part against the robot, no culling."""
        best = cutoff
        for body in self.scene.human.part_bodies:
            for pt in p.getClosestPoints(body, self.scene.robot.body, cutoff, **self._c):
                best = min(best, pt[8])
        return max(best, 0.0)
