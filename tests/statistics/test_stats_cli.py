"""`hrc stats fit` / `hrc stats charts` through typer's CliRunner."""
import json
import re

import pytest
from typer.testing import CliRunner

from services.statistics.cli import app

runner = CliRunner()

DURATION_FIELDS = {"agent", "name", "expected_duration", "duration_stddev", "counter", "success_rate",
                   "min", "max", "median"}
SYNERGY_FIELDS = {"agent", "concurrent_agent", "agent_skill", "concurrent_skill", "synergy", "std_err",
                  "counter", "success_rate"}


def test_fit_default_paper(results_path, published_synergies):
    res = runner.invoke(app, ["fit", str(results_path)])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert set(out) == {"task_durations", "task_synergies"}
    assert len(out["task_durations"]) == 8 and len(out["task_synergies"]) == 32
    assert all(set(d) == DURATION_FIELDS for d in out["task_durations"])
    assert all(set(d) == SYNERGY_FIELDS for d in out["task_synergies"])
    negative = [d for d in out["task_synergies"] if d["synergy"] < 0]
    assert len(negative) == 1  # least squares, no prior


def test_fit_bayes_to_file(results_path, tmp_path):
    target = tmp_path / "fit.json"
    res = runner.invoke(app, ["fit", str(results_path), "--method", "bayes", "--out", str(target)])
    assert res.exit_code == 0, res.output
    assert res.stdout == ""
    out = json.loads(target.read_text())
    assert all(d["synergy"] > 0 for d in out["task_synergies"])


def test_fit_json_lines_and_outliers(results, tmp_path):
    from services.runtime.extjson import to_plain

    path = tmp_path / "results.jsonl"
    path.write_text("\n".join(json.dumps(to_plain(d)) for d in results) + "\n")
    plain = runner.invoke(app, ["fit", str(path), "--no-outliers"])
    forest = runner.invoke(app, ["fit", str(path), "--outliers"])
    assert plain.exit_code == 0 and forest.exit_code == 0
    assert json.loads(plain.stdout) != json.loads(forest.stdout)


def write(tmp_path, docs):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(docs))
    return path


def record(i, **kw):
    d = {"_id": {"$oid": f"{i:024x}"}, "name": "pick", "agent": "robot", "outcome": 1, "recipe": "r",
         "t_start": 1.0 + 10 * i, "t_end": 3.0 + 10 * i}
    d.update(kw)
    return d


@pytest.mark.parametrize("bad,reason", [
    (record(1, t_end=0.0), "t_end 0.0 < t_start"),
    (record(1, t_start="soon"), "must be a number"),
    ({k: v for k, v in record(1).items() if k != "recipe"}, "missing field 'recipe'"),
])
def test_bad_record_exit_2_one_line(tmp_path, bad, reason):
    path = write(tmp_path, [record(0), bad, record(2)])
    res = runner.invoke(app, ["fit", str(path)])
    assert res.exit_code == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1
    assert "record 1 (_id 000000000000000000000001)" in lines[0] and reason in lines[0]
    assert res.stdout == ""


def test_nan_in_file_exit_2(tmp_path):
    path = tmp_path / "nan.json"
    path.write_text('[{"name": "pick", "agent": "robot", "outcome": 1, "recipe": "r", '
                    '"t_start": NaN, "t_end": 3.0}]')
    res = runner.invoke(app, ["fit", str(path)])
    assert res.exit_code == 2
    assert "record 0" in res.stderr and "not finite" in res.stderr


def test_skip_invalid_reports_count(tmp_path):
    path = write(tmp_path, [record(0), record(1, outcome=5), record(2), record(3, t_end=-1.0)])
    res = runner.invoke(app, ["fit", str(path), "--skip-invalid"])
    assert res.exit_code == 0
    assert "skipped 2 invalid record(s)" in res.stderr
    out = json.loads(res.stdout)
    assert out["task_durations"][0]["counter"] == 2


@pytest.mark.parametrize("content", ["[{not json", ""])
def test_unreadable_file_exit_2(tmp_path, content):
    path = tmp_path / "broken.json"
    path.write_text(content)
    res = runner.invoke(app, ["fit", str(path)])
    assert res.exit_code == 2  # an empty file too: an empty collection is exported as []
    assert len(res.stderr.strip().splitlines()) == 1


def test_missing_file_and_bad_method(tmp_path):
    res = runner.invoke(app, ["fit", str(tmp_path / "nope.json")])
    assert res.exit_code == 2 and "nope.json" in res.stderr
    res = runner.invoke(app, ["fit", str(tmp_path / "nope.json"), "--method", "magic"])
    assert res.exit_code == 2


def test_every_method_takes_the_outlier_option(results_path):
    for method in ("paper", "bayes", "rate", "robust"):
        res = runner.invoke(app, ["fit", str(results_path), "--method", method, "--outliers"])
        assert res.exit_code == 0, (method, res.stderr)
        out = json.loads(res.stdout)
        assert out["task_synergies"] and all(d["synergy"] is not None for d in out["task_synergies"])
        assert ("cell_model" in out) == (method == "robust")
    # the help says what the option does for each method and why robust needs none
    help_text = " ".join(re.sub(r"[│╭╮╰╯─]", " ", runner.invoke(app, ["fit", "--help"]).stdout).split())
    assert "robust needs no such step" in help_text


def test_charts_command(results_path, tmp_path):
    res = runner.invoke(app, ["charts", str(results_path), "--out-dir", str(tmp_path), "--format", "svg"])
    assert res.exit_code == 0, res.output
    names = sorted(p.name for p in tmp_path.iterdir())
    assert "durations.svg" in names and "synergy_bars.svg" in names
    assert "synergy_heatmap_ur5_on_guide.svg" in names and "synergy_heatmap_human_right_arm.svg" in names
    assert any(n.startswith("timeline_SAFETY_AREA") for n in names)
