"""Config loading: the packaged file is valid; bad files fail with a one-line reason."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from sim import Cell, ConfigError, load_config
from sim.config import DEFAULT_CONFIG_PATH


def _write(tmp_path: Path, mutate) -> Path:
    raw = yaml.safe_load(DEFAULT_CONFIG_PATH.read_text())
    mutate(raw)
    path = tmp_path / "cell.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def test_packaged_config_loads():
    cfg = load_config()
    assert cfg.robot.name == "ur5_on_guide" and cfg.human.name == "human_right_arm"
    assert cfg.robot.rail.travel == pytest.approx(2.4)
    assert cfg.cubes.white.count == cfg.cubes.orange.count == cfg.cubes.blue.count == 6
    assert cfg.safety.red_distance < cfg.safety.orange_distance


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot read cell config"):
        load_config(tmp_path / "nope.yaml")


def test_bad_yaml(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("table: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(path)


def test_thresholds_out_of_order(tmp_path):
    path = _write(tmp_path, lambda r: r["safety"].update(red_distance=1.2))
    with pytest.raises(ConfigError, match="red_distance must be smaller"):
        load_config(path)


def test_unknown_field_is_rejected(tmp_path):
    path = _write(tmp_path, lambda r: r["safety"].update(yellow_distance=0.7))
    with pytest.raises(ConfigError, match="safety.yellow_distance"):
        load_config(path)


def test_unreachable_cube_fails_at_startup(tmp_path):
    path = _write(tmp_path, lambda r: r["cubes"]["orange"].update(origin=[2.3, -0.39]))
    with pytest.raises(ConfigError, match="cube orange_.*robot cannot reach"):
        Cell(config_path=path)


@pytest.mark.parametrize("mutate, message", [
    (lambda r: r.pop("appearance"), "appearance: Field required"),
    (lambda r: r["render"].update(clip=[20.0, 0.05]), "near plane must be closer"),
    (lambda r: r["render"]["overlay"].update(font_size=[30, 10]), "minimum exceeds the maximum"),
    (lambda r: r["appearance"]["human"].update(leg_gap=0.5), "leaves no leg"),
    (lambda r: r["appearance"]["cube_colors"]["blue"].__setitem__(0, 1.5), "appearance.cube_colors.blue.0"),
])
def test_scene_look_is_validated(tmp_path, mutate, message):
    with pytest.raises(ConfigError, match=message):
        load_config(_write(tmp_path, mutate))
