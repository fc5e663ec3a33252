"""Pictures of the cell: RGB images from pybullet's CPU TinyRenderer (no GPU or display needed) and
PNGs with a panel stating time, zone, speed scale and what each agent does."""

from __future__ import annotations

import io
from typing import Any

import numpy as np

from ._pybullet import p
from .config import CellConfig, RenderSettings


def check_size(width: int, height: int) -> None:
    if not (16 <= width <= 4096 and 16 <= height <= 4096):
        raise ValueError(f"image size {width}x{height} outside 16..4096")


def camera_image(client: int, rc: RenderSettings, width: int, height: int, *, yaw: float | None = None,
                 pitch: float | None = None, distance: float | None = None,
                 target: tuple[float, float, float] | None = None) -> Any:
    """pybullet's camera image (the raw getCameraImage tuple) from the configured camera, with any
    of its yaw, pitch, distance and target overridden."""
    view = p.computeViewMatrixFromYawPitchRoll(
        cameraTargetPosition=target or rc.camera_target,
        distance=distance or rc.camera_distance,
        yaw=rc.camera_yaw if yaw is None else yaw,
        pitch=rc.camera_pitch if pitch is None else pitch,
        roll=0, upAxisIndex=2,
    )
    proj = p.computeProjectionMatrixFOV(rc.fov, width / height, rc.clip[0], rc.clip[1])
    return p.getCameraImage(width, height, view, proj, renderer=p.ER_TINY_RENDERER,
                            shadow=1 if rc.shadows else 0, lightDirection=rc.light_direction,
                            physicsClientId=client)


def to_rgb(img: Any, width: int, height: int) -> np.ndarray:
    """height x width x 3 uint8 array of a camera image."""
    rgba = np.reshape(np.asarray(img[2], dtype=np.uint8), (height, width, 4))
    return rgba[:, :, :3].copy()


def _panel_lines(state: dict[str, Any], cfg: CellConfig) -> list[tuple[str, tuple[int, ...]]]:
    sf, ov = cfg.safety, cfg.render.overlay
    safety = state["safety"]
    zone = safety["zone"]
    lines = [
        (f"t = {state['sim_time']:.2f} s   zone {zone.upper()}   robot speed "
         f"{safety['speed_scale'] * 100:.0f} %   min human-robot distance "
         f"{safety['min_distance']:.2f} m", getattr(ov.zone_colors, zone)),
    ]
    for name, ag in state["agents"].items():
        what = ag["task"] or ag["status"]
        held = f"  (holding {ag['holding']})" if ag["holding"] else ""
        lines.append((f"{name}: {what}{held}", ov.text_color))
    lines.append((f"red < {sf.red_distance:.2f} m: stop   orange < {sf.orange_distance:.2f} m: "
                  f"{sf.orange_scale * 100:.0f} % speed   beyond: 100 %", ov.legend_color))
    return lines


def png(rgb: np.ndarray, cfg: CellConfig, state: dict[str, Any] | None = None) -> bytes:
    """PNG bytes of `rgb`; with `state` (Cell.state()) the text panel drawn on it."""
    from PIL import Image, ImageDraw, ImageFont

    im = Image.fromarray(rgb)
    if state is not None:
        ov = cfg.render.overlay
        lines = _panel_lines(state, cfg)
        size = max(ov.font_size[0], min(ov.font_size[1], rgb.shape[0] // ov.lines_per_height))
        try:
            font = ImageFont.load_default(size=size)
        except TypeError:  # Pillow < 10.1 has only the fixed bitmap font
            font = ImageFont.load_default()
        d = ImageDraw.Draw(im, "RGBA")
        pad, step = ov.padding, size + ov.line_gap
        box_w = max(d.textlength(text, font=font) for text, _ in lines) + 2 * pad
        d.rectangle((0, 0, box_w, pad * 2 + step * len(lines)), fill=ov.background)
        for i, (text, col) in enumerate(lines):
            d.text((pad, pad + i * step), text, fill=col, font=font)
    buf = io.BytesIO()
    im.save(buf, format="PNG")
    return buf.getvalue()
