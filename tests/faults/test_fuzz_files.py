"""The command line fuzzed like the bus: every `hrc` command that reads a file, given each kind
of unusable file (binary, truncated, not UTF-8, UTF-16, 1 GiB sparse, deeply nested, empty, a
directory, missing, a pipe, a device, valid JSON of the wrong shape), answers with one readable
line on stderr and exit 2: no traceback, no hang, no stack started. The other files of each
command line are valid, and each command given only valid files succeeds (the control row).

Each command line runs in a fresh process forked from one that imported the CLI
(tests/support/cli_forks.py), so the whole matrix takes seconds, not an interpreter start per
case. The table of results is printed (-s) and written to cli-fuzz.md in the log folder."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from harness import REPO, SAFETY_AREAS, free_port
from services.runtime import extjson

GOAL = REPO / "services" / "planner" / "goals" / "mosaic24.yaml"
SOLUTION = SAFETY_AREAS / "solutions" / "baseline.yaml"
CELL_CONFIG = REPO / "sim" / "cell.yaml"
HANG = 20.0  # s: a case still running then is killed and counted as hung


def _cut_in_a_word(text: str) -> str:
    """The text cut at about 60 %, inside a word, as a copy or a download cut short leaves it
    (a cut between two lines of YAML could leave a shorter valid file)."""
    i = len(text) * 6 // 10
    while not text[i].isalpha():
        i += 1
    return text[: i + 1]


def corpus(tmp: Path) -> tuple[dict[str, Path], dict[str, dict[str, Path]]]:
    """Valid files by role, and for each role every kind of bad file."""
    results = extjson.read_documents(SAFETY_AREAS / "task_results.json")[:48]
    valid = {
        "results": tmp / "valid" / "task_results.json",
        "properties": SAFETY_AREAS / "task_properties.json",
        "durations": SAFETY_AREAS / "task_durations.json",
        "synergies": SAFETY_AREAS / "task_synergies.json",
        "goal": GOAL,
        "plan": tmp / "valid" / "plan.json",
        "config": CELL_CONFIG,
    }
    valid["results"].parent.mkdir(parents=True)
    extjson.write_documents(valid["results"], results)
    from services.planner import CellModel, load_goal, load_plan, load_task_properties, write_plan
    goal = load_goal(GOAL, load_task_properties(valid["properties"]))
    write_plan(valid["plan"], load_plan(SOLUTION, goal=goal, model=CellModel.from_files(valid["durations"])))

    wrong_fields = {"results": '[{"name": 5, "agent": ["x"], "t_start": "soon"}]',
                    "properties": '[{"name": "pick_blue_box", "agent": 7}]',
                    "durations": '[{"agent": "ur5_on_guide", "name": "pick_blue_box", "expected_duration": "long"}]',
                    "synergies": '[{"agent": 1, "synergy": [2]}]',
                    "goal": '{"tasks": [{"id": 1, "name": null, "precedence": "pick"}]}',
                    "plan": '{"tasks": [{"id": "a", "agent": 3, "t_start_planned": "x"}]}',
                    "config": "robot: 5\nhuman: [1, 2]\n"}
    fifo = tmp / "pipe.json"
    os.mkfifo(fifo)
    bad: dict[str, dict[str, Path]] = {}
    for role, path in valid.items():
        d = tmp / role
        d.mkdir()
        text = path.read_text(encoding="utf-8")
        kinds: dict[str, bytes | Path] = {
            "binary": bytes((i * 7919 + 13) % 256 for i in range(4096)),
            "truncated": _cut_in_a_word(text).encode(),
            "latin-1": text.replace("e", "é", 1).encode("latin-1"),
            "utf-16": text.encode("utf-16"),
            "huge (1 GiB sparse)": b"",  # made sparse below
            "nested 100k [": b"[" * 100_000,
            "nested YAML": b"- " * 100_000 + b"x",
            "empty": b"",
            "wrong type": b"[1, 2, 3]",
            "wrong fields": wrong_fields[role].encode(),
            "directory": d / "a_directory",
            "missing": d / "missing.json",
            "pipe": fifo,
            "device": Path("/dev/zero"),
        }
        bad[role] = {}
        for i, (kind, content) in enumerate(kinds.items()):
            if isinstance(content, Path):
                if kind == "directory":
                    content.mkdir()
                bad[role][kind] = content
            else:  # named as its valid file, which `hrc up --import` takes its collection from
                p = d / f"{i:02d}" / path.name
                p.parent.mkdir()
                p.write_bytes(content)
                if kind.startswith("huge"):
                    os.truncate(p, 1 << 30)  # 1 GiB long, no block written
                bad[role][kind] = p
    return valid, bad


def commands(v: dict[str, Path], out: Path) -> dict[str, tuple[str, list[str]]]:
    """name -> (role of the fuzzed file, argv with {F} where it goes); the rest valid."""
    model = ["--properties", str(v["properties"]), "--durations", str(v["durations"]), "--synergies", str(v["synergies"])]
    return {
        "stats fit": ("results", ["stats", "fit", "{F}", "--out", str(out / "fit.json")]),
        "stats charts": ("results", ["stats", "charts", "{F}", "--out-dir", str(out / "charts")]),
        "import": ("results", ["import", "{F}", "--collection", "task_results"]),
        "up --import": ("results", ["up", "--import", "{F}"]),
        "plan solve GOAL": ("goal", ["plan", "solve", "{F}", *model, "--time-limit", "1", "--out", str(out / "p.json")]),
        "plan solve --properties": ("properties", ["plan", "solve", str(v["goal"]), "--properties", "{F}",
                                                   "--durations", str(v["durations"]), "--synergies", str(v["synergies"]),
                                                   "--time-limit", "1", "--out", str(out / "p.json")]),
        "plan solve --durations": ("durations", ["plan", "solve", str(v["goal"]), "--properties", str(v["properties"]),
                                                 "--durations", "{F}", "--synergies", str(v["synergies"]),
                                                 "--time-limit", "1", "--out", str(out / "p.json")]),
        "plan solve --synergies": ("synergies", ["plan", "solve", str(v["goal"]), "--properties", str(v["properties"]),
                                                 "--durations", str(v["durations"]), "--synergies", "{F}",
                                                 "--time-limit", "1", "--out", str(out / "p.json")]),
        "plan evaluate PLAN": ("plan", ["plan", "evaluate", "{F}", "--durations", str(v["durations"]),
                                        "--synergies", str(v["synergies"])]),
        "plan evaluate --durations": ("durations", ["plan", "evaluate", str(v["plan"]), "--durations", "{F}"]),
        "plan evaluate --synergies": ("synergies", ["plan", "evaluate", str(v["plan"]), "--durations",
                                                    str(v["durations"]), "--synergies", "{F}"]),
        "plan evaluate --goal": ("goal", ["plan", "evaluate", str(SOLUTION), "--durations", str(v["durations"]),
                                          "--goal", "{F}", "--properties", str(v["properties"])]),
        "plan evaluate --properties": ("properties", ["plan", "evaluate", str(SOLUTION), "--durations",
                                                      str(v["durations"]), "--goal", str(v["goal"]), "--properties", "{F}"]),
        "experiment compare --goal": ("goal", ["experiment", "compare", "--goal", "{F}", "--out", str(out / "cmp"),
                                               "--no-docs"]),
        "sim tasks --config": ("config", ["sim", "tasks", "--config", "{F}"]),
        "sim render --config": ("config", ["sim", "render", str(out / "cell.png"), "--width", "32", "--height", "32",
                                           "--scene", "home", "--config", "{F}"]),
        "sim coupling --config": ("config", ["sim", "coupling", "-n", "1", "--config", "{F}"]),
        "sim run-plan --config": ("config", ["sim", "run-plan", "--config", "{F}"]),
        "sim experiment-check --config": ("config", ["sim", "experiment-check", "--plans", "1", "--config", "{F}"]),
    }


# commands whose run with valid files is quick and needs no stack: the control row
CONTROLS = ("stats fit", "plan solve GOAL", "plan evaluate PLAN", "plan evaluate --goal", "sim tasks --config",
            "sim render --config")


def run_cases(cases: list[dict], env: dict[str, str]) -> dict[str, dict]:
    single = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    r = subprocess.run([sys.executable, str(REPO / "tests" / "support" / "cli_forks.py")], input=json.dumps(cases),
                       capture_output=True, text=True, timeout=1800, env={**os.environ, **env, **single}, cwd=REPO)
    assert r.returncode == 0, r.stderr[-3000:]
    return {row["id"]: row for row in map(json.loads, r.stdout.splitlines())}


def verdict(row: dict) -> str:
    lines = row["stderr"].strip().splitlines()
    if row["left"]:
        return f"{row['left']} processes left"
    if row["hung"]:
        return "HUNG"
    if "Traceback" in row["stderr"]:
        return "TRACEBACK"
    if row["code"] != 2:
        return f"exit {row['code']}"
    if len(lines) != 1 or not lines[0].startswith("error: "):
        return f"{len(lines)} lines"
    return "ok"


def test_every_command_refuses_every_bad_file_in_one_line(tmp_path, logdir):
    valid, bad = corpus(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    cmds = commands(valid, out)
    # Free ports, own data: should a command get past its file it must not meet anyone's stack.
    env = {"HRC_DATA_DIR": str(tmp_path / "hrc"), "HRC_ZENOH_CONNECT": f"tcp/127.0.0.1:{free_port()}",
           "HRC_MONGO_URL": f"mongodb://127.0.0.1:{free_port()}", "HRC_API_PORT": str(free_port()),
           "HRC_HMI_PORT": str(free_port()), "HRC_CELL": "fuzzfiles"}
    cases = []
    for name, (role, argv) in cmds.items():
        for kind, path in bad[role].items():
            cases.append({"id": f"{name}|{kind}", "argv": [str(path) if a == "{F}" else a for a in argv], "timeout": HANG})
        if name in CONTROLS:
            cases.append({"id": f"{name}|valid", "argv": [str(valid[role]) if a == "{F}" else a for a in argv],
                          "timeout": 120})
    rows = run_cases(cases, env)
    kinds = list(next(iter(bad.values())))
    table = ["| command | " + " | ".join(kinds) + " | valid |", "|---|" + "---|" * (len(kinds) + 1)]
    failures, slowest = [], 0.0
    for name in cmds:
        cells = []
        for kind in kinds:
            row = rows[f"{name}|{kind}"]
            v = verdict(row)
            slowest = max(slowest, row["elapsed"])
            cells.append("2" if v == "ok" else f"**{v}**")
            if v != "ok":
                failures.append((name, kind, v, row["stderr"][-600:]))
        control = rows.get(f"{name}|valid")
        if control is not None:
            cells.append(str(control["code"]))
            if control["code"] != 0:
                failures.append((name, "valid", f"exit {control['code']}", control["stderr"][-600:]))
        else:
            cells.append("–")
        table.append(f"| {name} | " + " | ".join(cells) + " |")
    tracebacks = sum(1 for r in rows.values() if "Traceback" in r["stderr"])
    hangs = sum(1 for r in rows.values() if r["hung"])
    summary = (f"{len(rows)} command lines ({len(cmds)} commands x {len(kinds)} bad files, and "
               f"{len(CONTROLS)} with valid files): {tracebacks} tracebacks, {hangs} hangs, slowest bad-file case "
               f"{max(r['elapsed'] for k, r in rows.items() if not k.endswith('|valid')):.2f} s")
    text = "\n".join(table) + "\n\n" + summary + "\n"
    (logdir / "cli-fuzz.md").write_text(text)
    (logdir / "cli-fuzz.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows.values()))
    print("\n" + text)
    for row in rows.values():
        if row["id"].endswith("|huge (1 GiB sparse)"):
            assert "larger than" in row["stderr"], row  # refused by its size, not read
    assert not failures, "\n".join(f"{n} | {k}: {v}\n{e}" for n, k, v, e in failures)


def test_hrc_script_refuses_a_file_that_is_not_utf8(tmp_path):
    """The issue's example, through the installed `hrc` script itself."""
    path = tmp_path / "results.json"
    path.write_bytes((SAFETY_AREAS / "task_results.json").read_text().replace("pick", "pické", 1).encode("latin-1"))
    r = subprocess.run([str(Path(sys.executable).with_name("hrc")), "stats", "fit", str(path)], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "not UTF-8" in r.stderr, r.stderr


@pytest.mark.parametrize("limit, says", [("512M", "is not a number of bytes"), ("100", "larger than the 100 bytes")])
def test_input_size_limit_from_the_environment_is_checked_when_a_file_is_read(tmp_path, limit, says):
    """HRC_MAX_INPUT_BYTES was parsed at import: a value like `512M` ended every command, even
    one reading no file, in a traceback. A bad value is now one error line of a command that reads
    a file, and a good one applies to the file read."""
    env = {**os.environ, "HRC_MAX_INPUT_BYTES": limit}
    r = subprocess.run([sys.executable, "-m", "services.hrc.main", "stats", "fit", str(SAFETY_AREAS / "task_results.json")],
                       capture_output=True, text=True, timeout=120, env=env, cwd=REPO)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and says in r.stderr, r.stderr
