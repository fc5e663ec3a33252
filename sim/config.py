"""Typed, validated view of `sim/cell.yaml` (see that file for the meaning of every field)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from services.runtime.files import InputFileError, read_text, safe_yaml

from .errors import ConfigError

DEFAULT_CONFIG_PATH = Path(__file__).with_name("cell.yaml")

Pos = Annotated[float, Field(gt=0)]
NonNeg = Annotated[float, Field(ge=0)]
Prob = Annotated[float, Field(ge=0, le=1)]
Unit = Annotated[float, Field(ge=0, le=1)]
RGBA = tuple[Unit, Unit, Unit, Unit]  # body colours, 0-1
Byte = Annotated[int, Field(ge=0, le=255)]
RGB8 = tuple[Byte, Byte, Byte]  # image colours, 0-255
Pixels = Annotated[int, Field(ge=0, le=200)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SimSettings(_Model):
    time_step: Annotated[float, Field(gt=0, le=0.1)] = 0.01
    task_timeout: Pos = 120.0
    visual_meshes: bool = True


class TableSettings(_Model):
    center: tuple[float, float]
    size: tuple[Pos, Pos]
    height: Pos
    thickness: Pos = 0.04


class Grid(_Model):
    origin: tuple[float, float]
    rows: Annotated[int, Field(ge=1, le=20)]
    cols: Annotated[int, Field(ge=1, le=20)]
    pitch: tuple[Pos, Pos]

    @property
    def count(self) -> int:
        return self.rows * self.cols

    def slots_xy(self) -> list[tuple[float, float]]:
        return [
            (self.origin[0] + c * self.pitch[0], self.origin[1] + r * self.pitch[1])
            for r in range(self.rows)
            for c in range(self.cols)
        ]


class CubeGrids(_Model):
    white: Grid
    blue: Grid
    orange: Grid


class Area(_Model):
    center: tuple[float, float]
    size: tuple[Pos, Pos]


class RailSettings(_Model):
    origin: tuple[float, float, float]
    length: Pos
    travel: Pos
    height: Pos
    carriage: tuple[Pos, Pos, Pos]

    @model_validator(mode="after")
    def _travel_fits(self) -> "RailSettings":
        if self.travel > self.length:
            raise ValueError(f"rail travel {self.travel} exceeds rail length {self.length}")
        return self


class LogNormalSetting(_Model):
    mean: Pos
    std: NonNeg


class RobotSpeed(_Model):
    joint_velocity: Pos
    joint_acceleration: Pos
    axis_velocity: Pos
    axis_acceleration: Pos
    tcp_velocity: Pos
    min_segment_time: NonNeg = 0.3


class RobotSettings(_Model):
    name: str = "ur5_on_guide"
    rail: RailSettings
    gripper_length: Pos
    gripper_width: Pos
    finger_length: Pos
    home: tuple[float, float, float, float, float, float, float]
    speed: RobotSpeed
    approach_height: Pos
    grasp_offset: NonNeg
    grasp_time: NonNeg
    release_time: NonNeg
    planning_time: LogNormalSetting
    failure_probability: Prob = 0.0

    @model_validator(mode="after")
    def _home_on_rail(self) -> "RobotSettings":
        if not 0.0 <= self.home[0] <= self.rail.travel:
            raise ValueError(f"robot home axis position {self.home[0]} outside [0, {self.rail.travel}]")
        if self.finger_length >= self.gripper_length:
            raise ValueError("finger_length must be shorter than gripper_length")
        return self


class Capsule(_Model):
    length: Pos
    radius: Pos


class Fitts(_Model):
    a: NonNeg
    b: Pos
    width: Pos


class Caution(_Model):
    red: Annotated[float, Field(gt=0, le=1)] = 1.0
    orange: Annotated[float, Field(gt=0, le=1)] = 1.0


class HumanSettings(_Model):
    name: str = "human_right_arm"
    stand_y: float
    hip_height: Pos
    home_x: float
    x_range: tuple[float, float]
    max_lean: Annotated[float, Field(ge=0, le=1.2)]
    rest_hand: tuple[float, float, float]
    torso: Capsule
    head_radius: Pos
    neck: Pos
    shoulder: tuple[float, float, float]
    upper_arm: Capsule
    forearm: Capsule
    hand_radius: Pos
    hand_offset: NonNeg
    elbow_hint: tuple[float, float, float]
    step_x_offset: float
    step_speed: Pos = 0.8
    reaction_time: LogNormalSetting
    grasp_time: LogNormalSetting
    release_time: LogNormalSetting
    fitts: Fitts
    speed_cv: NonNeg
    lift: NonNeg
    pick_lift: Annotated[float, Field(ge=0, le=0.3)] = 0.06
    caution: Caution = Caution()
    failure_probability: Prob = 0.0

    @model_validator(mode="after")
    def _ranges(self) -> "HumanSettings":
        lo, hi = self.x_range
        if lo >= hi:
            raise ValueError(f"human x_range {self.x_range} is empty")
        if not lo <= self.home_x <= hi:
            raise ValueError(f"human home_x {self.home_x} outside x_range {self.x_range}")
        return self


class SafetySettings(_Model):
    red_distance: Pos
    orange_distance: Pos
    orange_scale: Annotated[float, Field(gt=0, le=1)] = 0.5
    # After a protective stop the robot restarts automatically only this long after the separation
    # is restored (0: at once).
    resume_delay: Annotated[float, Field(ge=0, le=10)] = 0.0
    report_distance: Pos

    @model_validator(mode="after")
    def _order(self) -> "SafetySettings":
        if self.red_distance >= self.orange_distance:
            raise ValueError("safety.red_distance must be smaller than safety.orange_distance")
        return self


class ZoneColors(_Model):
    green: RGB8
    orange: RGB8
    red: RGB8


class Overlay(_Model):
    zone_colors: ZoneColors
    text_color: RGB8
    legend_color: RGB8
    background: tuple[Byte, Byte, Byte, Byte]
    font_size: tuple[Annotated[int, Field(ge=6, le=200)], Annotated[int, Field(ge=6, le=200)]]
    lines_per_height: Annotated[int, Field(ge=1)]
    padding: Pixels
    line_gap: Pixels

    @model_validator(mode="after")
    def _font_range(self) -> "Overlay":
        if self.font_size[0] > self.font_size[1]:
            raise ValueError(f"font_size {self.font_size}: the minimum exceeds the maximum")
        return self


class RenderSettings(_Model):
    camera_target: tuple[float, float, float] = (1.3, 0.0, 0.8)
    camera_distance: Pos = 3.3
    camera_yaw: float = 35.0
    camera_pitch: float = -45.0
    fov: Annotated[float, Field(gt=1, lt=170)] = 50.0
    clip: tuple[Pos, Pos]
    light_direction: tuple[float, float, float]
    shadows: bool
    overlay: Overlay

    @model_validator(mode="after")
    def _clip_order(self) -> "RenderSettings":
        if self.clip[0] >= self.clip[1]:
            raise ValueError(f"render.clip {self.clip}: the near plane must be closer than the far one")
        return self


class FloorLook(_Model):
    size: tuple[Pos, Pos]
    thickness: Pos
    color: RGBA


class TableLegs(_Model):
    width: Pos
    inset: NonNeg
    color: RGBA


class Paint(_Model):
    thickness: Pos
    shared_lift: NonNeg
    release_lift: NonNeg
    release_margin: NonNeg


class AreaColors(_Model):
    shared: RGBA
    robot: RGBA
    human: RGBA
    other: RGBA


class CubeColors(_Model):
    white: RGBA
    orange: RGBA
    blue: RGBA


class RobotLook(_Model):
    link_color: RGBA
    lightened_links: tuple[str, ...]
    rail_color: RGBA
    carriage_color: RGBA
    gripper_color: RGBA
    rail_beam: tuple[Pos, Pos]
    rail_posts: Pos
    gripper_radius: Pos
    finger_size: tuple[Pos, Pos]
    finger_offset: NonNeg


class HumanLook(_Model):
    skin: RGBA
    shirt: RGBA
    jeans: RGBA
    torso_box: tuple[Pos, Pos, Pos]
    leg_radius: Pos
    leg_gap: NonNeg
    leg_spread: NonNeg
    left_arm: Capsule
    left_arm_offset: tuple[float, float, float]


class Appearance(_Model):
    floor: FloorLook
    table_color: RGBA
    table_legs: TableLegs
    paint: Paint
    area_colors: AreaColors
    cube_colors: CubeColors
    robot: RobotLook
    human: HumanLook


class CellConfig(_Model):
    sim: SimSettings = SimSettings()
    table: TableSettings
    cube_size: Pos
    cubes: CubeGrids
    release_areas: dict[str, Grid]
    shared_area: Area
    robot: RobotSettings
    human: HumanSettings
    safety: SafetySettings
    render: RenderSettings
    appearance: Appearance

    @model_validator(mode="after")
    def _areas_per_agent(self) -> "CellConfig":
        for agent in (self.robot.name, self.human.name):
            if agent not in self.release_areas:
                raise ValueError(f"release_areas has no entry for agent {agent!r}")
        if self.robot.name == self.human.name:
            raise ValueError("robot and human need different names")
        return self

    @model_validator(mode="after")
    def _legs_fit(self) -> "CellConfig":
        if self.human.hip_height <= 2 * self.appearance.human.leg_gap:
            raise ValueError("appearance.human.leg_gap leaves no leg below human.hip_height")
        return self


def load_config(path: str | Path | None = None) -> CellConfig:
    """Read and validate a cell config; `None` reads the packaged `sim/cell.yaml`.

    Raises ConfigError with a one-line reason for a missing file, bad YAML or a bad field."""
    p = Path(path) if path is not None else DEFAULT_CONFIG_PATH
    try:
        text = read_text(p)
    except InputFileError as exc:
        raise ConfigError(f"cannot read cell config {exc}") from None
    try:
        raw = safe_yaml(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"cell config {p} is not valid YAML: {' '.join(str(exc).split())[:300]}") from None
    except RecursionError:
        raise ConfigError(f"cell config {p} is nested too deeply") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"cell config {p} must be a mapping at top level")
    try:
        return CellConfig.model_validate(raw)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(x) for x in first["loc"]) or "<root>"
        raise ConfigError(
            f"cell config {p}: {where}: {first['msg']} ({exc.error_count()} problem(s))"
        ) from None
