"""``mpm bench --json`` keeps its contract (figures only, no timed assertions)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from monitor.bench.suite import MONITOR_KEYS


def test_bench_json_has_the_promised_fields() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "monitor.cli", "bench", "--json", "--steps", "500", "--quick"],
        capture_output=True,
        text=True,
        check=False,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    bench = json.loads(proc.stdout)
    assert bench["default_backend"] == "daqp"
    assert set(bench["backends"]) == {"daqp", "osqp"}
    for figures in bench["backends"].values():
        assert 0 < figures["mpc_step_ms_median"] <= figures["mpc_step_ms_p95"]
        # LOAD's bound (equal to its set-point) must be active in part of the loop.
        assert 0 < figures["qp_solved_fraction"] < 1
    assert bench["mpc_step_ms_median"] == bench["backends"]["daqp"]["mpc_step_ms_median"]
    assert bench["mpc_steps_timed"] >= 500
    assert bench["qp"]["variables"] == 63
    assert bench["qp"]["constraints"] == 3 + 60 + 2 * bench["qp"]["cv_rows_per_side"]
    assert set(bench["detection_s_by_detector"]) >= {"sensitivity", "partial_correlation"}
    assert bench["detection_s"] == bench["detection_s_by_detector"]["sensitivity"]
    assert set(bench["update_s"]) == {"sqp", "closed_loop_id"}
    assert all(v > 0 for v in bench["update_s"].values())
    assert bench["study_wall_s"] > 0 and bench["study_repeats"] == 1  # --quick
    rate = bench["sim_publish_samples_per_s"]
    assert rate > 0 and bench["sim_publish_values_per_s"] == 9 * rate
    for key in MONITOR_KEYS:  # the monitor daemon's figures, also under "monitor"
        assert bench[key] == bench["monitor"][key] and bench[key] > 0, key
    assert bench["latency_ms_p50"] <= bench["latency_ms_p99"]
    assert bench["monitor"]["analyses_during_latency_run"] >= 1
    with_rrd = bench["monitor"]["ingest_samples_per_s_with_rrd"]
    assert with_rrd > 0
    assert bench["monitor"]["ingest_rrd_ratio"] == with_rrd / bench["ingest_samples_per_s"]
    assert bench["plants_served"] == min(
        bench["monitor"]["plants_by_analysis"], bench["monitor"]["plants_by_ingest"]
    )
    assert 0 < bench["review_logging_s"] < bench["study_rrd_wall_s"]
    assert bench["review_overhead"] == bench["review_logging_s"] / bench["study_wall_s"]
    ref = bench["ingest_reference"]  # the daemon beside bare subscribers, same run
    for n in ("1", "many"):
        for bare in ("bare_callback", "bare_fifo"):
            rate = ref[f"{bare}_{n}_values_per_s"]
            assert (
                rate > 0 and ref[f"daemon_{n}_vs_{bare}"] == ref[f"daemon_{n}_values_per_s"] / rate
            )
    assert ref["daemon_rows_values_per_s"] > 0 and ref["repeats"] == 1  # --quick


def test_live_bench_json_keys_on_a_tiny_run() -> None:
    cmd = [sys.executable, "-m", "monitor.cli", "bench", "--live-only", "--quick", "--json"]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False, timeout=600)
    assert proc.returncode == 0, proc.stderr
    bench = json.loads(proc.stdout)
    for key in MONITOR_KEYS:  # the same keys as mpm bench
        assert bench[key] > 0, key
    m = bench["multi_plant"]
    assert m["ingest_samples_per_s_at_rest"] > 0 and m["ingest_samples_per_s_while_analysing"] > 0
    assert 0 < m["ingest_accepted_at_rest"] <= m["ingest_values_at_rest"]
    assert m["ingest_path_us_per_value"] > 0
    assert 0 < m["latency_ms_p50"] <= m["latency_ms_p99"]
    assert m["latency_values"] > 0 and m["latency_analyses_during"] > 0
    runs = m["plants_served_runs"]
    assert runs[0]["equivalent_plants"] == max(bench["plants_served"], runs[0]["plants"])
    kept = [int(r["equivalent_plants"]) for r in runs if r["kept_up"]]
    assert m["plants_served_scaled"] == (max(kept) if kept else 0)
    assert m["rss_mb_per_plant_over_zenoh"] > 0
    c = m["scaled_check"]
    assert c["equivalent_plants"] == pytest.approx(c["plants"] * c["speed"])
    assert c["values_ingested"] >= c["values_published"] > 0
    assert c["analyses"] > 0 and c["analysis_workers"] >= 1 and c["backlog_samples"]
    assert c["backlog_max"] == max(c["backlog_samples"])
    assert c["kept_up"] == (c["backlog_bounded"] and c["ingest_drop_free"] and c["latency_ok"])
    assert c["rss_mb_per_plant"] == m["rss_mb_per_plant_over_zenoh"]
    s = m["members"]
    assert s["members"] == 3 and s["equivalent_plants"] == pytest.approx(s["plants"] * s["speed"])
    assert s["verdicts_expected"] == s["windows_per_plant"] * s["plants"]
    assert s["no_verdict_lost"] == (s["verdicts_lost"] == 0 and s["verdicts_twice"] == 0)
