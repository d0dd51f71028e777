"""bench/bench_soak.py: its arithmetic on made-up samples, and a one-minute run of the launched system (~20 s)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from bench.bench_soak import summarise
from tests.conftest import REPO

PROCESSES = {"launcher", "sim", "tracker", "explorer", "planner", "hmi", "participant"}


def test_growth_is_measured_after_warm_up_and_decay_per_simulated_second():
    # 40 samples 10 sim s apart: a process that doubles during warm-up then stays flat, one that leaks 1 MB a
    # sample; a key at 40 per sim s throughout, one that halves, one too rare to judge.
    samples = []
    for i in range(40):
        sim_s = 10.0 * i
        half = 40 * sim_s if i < 20 else 40 * 200 + 20 * (sim_s - 200)
        samples.append({"sim_s": sim_s, "rss_mb": {"flat": 100.0 if i < 10 else 200.0, "leaky": 100.0 + i, "gone": None},
                        "counts": {"scan": int(40 * sim_s), "slowing": int(half), "rare": i // 5}})
    result = summarise(samples, warmup_s=100.0)
    assert result["memory"]["flat"]["growth_pct"] == 0.0 and result["memory"]["flat"]["rss_after_warmup_mb"] == 200.0
    assert result["memory"]["leaky"]["growth_pct"] == pytest.approx(100 * (138.0 - 111.0) / 111.0, abs=0.01)
    assert result["memory"]["leaky"]["slope_mb_per_sim_hour"] == pytest.approx(360.0, rel=0.01)
    assert "gone" not in result["memory"] and "rare" not in result["rates"]
    assert result["rates"]["scan"]["decay_pct"] == 0.0 and result["rates"]["scan"]["first_quarter_per_sim_s"] == 40.0
    assert result["rates"]["slowing"]["decay_pct"] == pytest.approx(50.0, abs=1.0)
    assert result["rates"]["scan"]["trend_pct_per_sim_hour"] == pytest.approx(0.0, abs=1e-6)
    assert result["rates"]["slowing"]["trend_pct_per_sim_hour"] < -100.0  # halved within 0.1 sim hours
    assert result["rates"]["scan"]["windows_min_max_per_sim_s"] == [40.0, 40.0]


def test_a_short_soak_samples_every_process_and_every_busy_key(tmp_path):
    out = tmp_path / "soak.json"
    done = subprocess.run([sys.executable, "-m", "bench.bench_soak", "--sim-minutes", "1", "--speed", "8",
                           "--warmup-minutes", "0.2", "--sample-s", "0.5", "--max-wall-minutes", "2", "--out", str(out)],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    result = json.loads(out.read_text())
    assert result["finished"] and result["sim_minutes_run"] >= 1.0 and result["episodes"] >= 1, result
    assert set(result["memory"]) == PROCESSES and all(m["rss_after_warmup_mb"] > 30 for m in result["memory"].values())
    for key in ("srs/robot/r1/scan", "srs/sim/clock", "srs/robot/r1/cmd_vel", "srs/tracker/r1/people", "srs/human/h1/cmd_vel"):
        assert result["rates"][key]["first_quarter_per_sim_s"] > 1.0, (key, result["rates"])
    assert result["budget"] == {"memory_growth_pct": 5.0, "rate_decay_pct": 5.0} and result["machine"]["cpus"] >= 1
    assert len(result["every_sample"]) == result["samples"] >= 10
    assert all(0.1 < r <= 1.0 for r in result["ratios_first_last_quarter"]["tracker_people_per_scan"]), result
    assert len(result["load_first_last_quarter"]) == 2
