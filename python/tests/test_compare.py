"""The comparison's arithmetic against the grid report's own (computed in Rust)."""

import json
import pathlib

import pytest

from gps_biped import compare

ROOT = pathlib.Path(__file__).resolve().parents[2]
PAPER_GRID = ROOT / "experiments/results/paper-grid/results.json"
TUNING = ROOT / "experiments/results/future-work/tuning/cells"


def test_gps_intervals_are_the_grid_reports():
    rows = {(r["network"], r["units"]): r for r in compare.read_gps(PAPER_GRID)}
    assert len(rows) == 12
    groups = json.loads(PAPER_GRID.read_text())["groups"]
    for g in groups:
        if g["train_terrains"] != 10:
            continue
        row = rows[(g["network"], g["units"])]
        assert row["seeds"] == g["seeds"] == [0, 1, 2]
        for key in ("train_success", "val_success", "test_success"):
            for end in ("mean", "low", "high"):
                assert row[key][end] == pytest.approx(g[key][end], abs=1e-9), (g["network"], key, end)


def test_gps_step_range_holds_the_recorded_counts():
    low, high = compare.gps_step_range()
    assert (low, high) == ((800 + 1100) * 700, (800 + 2100) * 700)
    counted = [json.loads(p.read_text()) for p in TUNING.glob("*-f64-t10-s*/result.json")]
    assert counted, "the tuning record's f64 cells count their on-policy samples"
    for cell in counted:
        steps = (800 + cell["on_policy_samples"]) * 700
        assert low <= steps <= high, cell["id"]


def test_an_unfinished_run_is_refused(tmp_path):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "progress.json").write_text("{}")
    with pytest.raises(SystemExit, match="has not finished"):
        compare.record_run(tmp_path / "run", tmp_path / "record")
    assert not (tmp_path / "record").exists()


def test_cached_ddp_steps_are_refused(tmp_path):
    rows = [dict(terrain=f"train-{k:02}", simulator_steps=1000) for k in range(10)]
    path = tmp_path / "ddp-steps.json"
    path.write_text(json.dumps(rows))
    assert compare.read_ddp(path) == 10_000
    rows[3]["simulator_steps"] = None
    path.write_text(json.dumps(rows))
    with pytest.raises(SystemExit, match="cache"):
        compare.read_ddp(path)
    path.write_text(json.dumps(rows[:9]))
    with pytest.raises(SystemExit, match="training terrains"):
        compare.read_ddp(path)
