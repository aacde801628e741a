"""A short soak (bench/soak.py at 150 frames, 2× rate): vo_node survives, its RSS stays flat, it still answers."""

import json
import os
import subprocess
import sys
from pathlib import Path

SOAK = Path(__file__).resolve().parents[1] / "bench" / "soak.py"


def test_short_soak_has_no_crash_bounded_rss_growth_and_the_node_still_answers(tmp_path):
    result_path = tmp_path / "soak.json"
    run = subprocess.run([sys.executable, str(SOAK), "--frames", "150", "--warmup-frames", "5", "--timeout", "150",
                          "--work", str(tmp_path), "--json", str(result_path)],
                         capture_output=True, text=True, timeout=240, env=dict(os.environ))
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    result = json.loads(result_path.read_text())
    assert result["published_images"] == 2 * 150
    # Every pair is accounted for: processed, or dropped because a newer one came (measured: 73 of 150
    # processed on a 2-core machine, 19 while another soak ran beside it), or rejected; best-effort input may
    # lose a few more.
    assert result["processed"] >= 8 and result["processed"] + result["dropped"] + result["rejected"] <= 150
    # The monitor subscribes before replay starts; allow for a first message sent while it was still matching.
    assert result["processed"] - 2 <= result["odometry_messages"] <= result["processed"]
    assert result["non_finite_odometry"] == 0
    # Measured: 4.6 MiB after warm-up over 150 frames (allocator noise); the bound is 50 MB.
    assert result["rss_growth_mib"] < 50.0
    assert result["node_answered"] and result["node_exit_code"] == 0
    assert float(result["latency_p95_ms"]) > 0
