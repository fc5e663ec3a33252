"""The paper's Fig. 5 finding, checked on the robot's synergy matrix (rows: the robot's tasks,
columns: the human's), by `python -m sim experiment-check` and by `hrc experiment learn`.

Every robot task stretches (s > 1) while the human works with a blue cube, in its pick or its
place at least: not both, because fetching an orange cube from the far end of the axis is barely
slowed by a blue pick (as in the authors' data, s = 1.03), and the paper's least-squares fit puts
such harmless pairs slightly below 1. And none does (s <= WHITE_LIMIT) while the human handles
white cubes.
"""
from __future__ import annotations

from typing import Any

WHITE_LIMIT = 1.05
FIG5_FINDING = ("every robot task has s > 1 while the human picks or places blue (one of the two at least), "
                f"and s <= {WHITE_LIMIT} while the human handles white cubes")


def fig5_violations(robot_matrix: dict[str, Any]) -> list[str]:
    """What contradicts the finding in a `synergy_matrix` of the robot while the human works;
    a pair never seen together cannot confirm it and is reported too."""
    if not any("blue" in c for c in robot_matrix["cols"]):
        return ["no synergy of the robot while the human handles blue (never concurrent)"]
    problems = []
    for r, values in zip(robot_matrix["rows"], robot_matrix["synergy"]):
        blue = {}
        for c, s in zip(robot_matrix["cols"], values):
            if s is None:
                problems.append(f"no synergy for robot {r} while the human does {c} (never concurrent)")
            elif "blue" in c:
                blue[c] = s
            elif not s <= WHITE_LIMIT:
                problems.append(f"robot {r} while the human does {c}: s = {s:.3f}, expected <= {WHITE_LIMIT}")
        if blue and not max(blue.values()) > 1.0:
            problems.append(f"robot {r} while the human handles blue: s = "
                            + ", ".join(f"{s:.3f} ({c})" for c, s in blue.items()) + ", expected one > 1")
    return problems
