"""Run logs (`algos/logging.py`): CSV readable without TensorBoard, trimmed on resume, progress line."""

import io
import math

from algos.logging import RunLogger, read_csv_log


def test_csv_rows_resume_trim_and_progress(tmp_path):
    stream = io.StringIO()
    logger = RunLogger(tmp_path, total_steps=100, tensorboard=True, stream=stream)
    logger.log({"train/episode_success_rate": 0.25, "update/loss_qvalue": 1.5}, env_steps=10)
    logger.log({"eval/all/success_rate": 0.5, "eval/all/procedure_time_s": math.nan}, env_steps=20)
    logger.progress(20, updates=3, steps_per_s=12.0, updates_per_s=1.5)
    logger.log({"train/episode_success_rate": 0.75}, env_steps=30)
    logger.close()
    rows = read_csv_log(tmp_path / "metrics.csv")
    got = [(r["env_steps"], r["name"]) for r in rows]
    expected = [
        (10, "train/episode_success_rate"),
        (10, "update/loss_qvalue"),
        (20, "eval/all/success_rate"),
        (20, "eval/all/procedure_time_s"),
        (30, "train/episode_success_rate"),
    ]
    assert got == expected, f"csv rows {got}, expected {expected}"
    assert math.isnan(rows[3]["value"]) and rows[2]["value"] == 0.5, rows
    line = stream.getvalue()
    assert "12.0 steps/s" in line and "success train 0.25 eval 0.50" in line, f"progress line: {line!r}"
    assert list((tmp_path / "tensorboard").glob("events.*")), "no TensorBoard event file"
    resumed = RunLogger(tmp_path, total_steps=100, tensorboard=False, resume_step=20, stream=io.StringIO())
    resumed.log({"train/episode_success_rate": 1.0}, env_steps=25)
    resumed.close()
    steps = [r["env_steps"] for r in read_csv_log(tmp_path / "metrics.csv")]
    assert steps == [10, 10, 20, 20, 25], f"after resuming at 20 the log holds steps {steps}"
