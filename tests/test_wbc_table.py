"""`umi wbc table`: evaluations side by side in Table 1's order, from the files umi wbc eval / wbc_job write."""

from __future__ import annotations

import json

from helpers import umi_cli


def _eval(pos: float, orn: float, surv: float, variant: str | None = None, iterations: int | None = None) -> dict:
    ev = {"pos_err_cm": pos, "orn_err_deg": orn, "survival_pct": surv, "power_w": 1500.0 + pos, "episodes": 500}
    if variant:
        ev["variant"] = variant
    if iterations:
        ev["train"] = {"iterations": iterations}
    return ev


def test_table_takes_a_jobs_training_result_beside_the_controllers_recorded_training(tmp_path):
    ev = {**_eval(1.38, 2.43, 99.8, "ours"), "train": {"iterations": 3900},
          "train_result": {"iterations": 6150, "pos_err_m": 0.03, "orn_err_rad": 0.0720}}
    (tmp_path / "eval_toss.json").write_text(json.dumps(ev))
    out = umi_cli("wbc", "table", str(tmp_path / "eval_toss.json"), "--json")
    assert out.returncode == 0, out.stderr
    (row,) = json.loads(out.stdout)
    assert row["iterations"] == 6150 and row["train_ema_cm_deg"] == "3.0 / 4.1"


def test_table_orders_rows_as_table_1_and_names_runs_of_one_variant(tmp_path):
    # An ablation file (wbc_job.py: name -> evaluation, with a non-evaluation entry) and a run directory.
    (tmp_path / "ablation.json").write_text(json.dumps({
        "env_bench": {"ratio": 0.3},
        "deepwbc": _eval(17.4, 13.9, 99.8, "deepwbc", 50),
        "ours": _eval(9.66, 9.39, 82.4, "ours", 50),
        "body_frame": _eval(14.4, 9.38, 90.8, "body_frame", 50)}))
    run = tmp_path / "long_run"
    run.mkdir()
    (run / "eval_toss.json").write_text(json.dumps(_eval(4.24, 5.60, 96.4, "ours", 650)))
    out = umi_cli("wbc", "table", str(tmp_path / "ablation.json"), str(run), "--markdown")
    assert out.returncode == 0, out.stderr
    rows = [line for line in out.stdout.splitlines() if line.startswith("| ") and "variant" not in line]
    assert [r.split(" | ")[0] for r in rows] == [
        "| ours (ablation)", "| ours (long_run)", "| (-) task-space (body frame)", "| DeepWBC-like"]
    assert rows[1].split(" | ")[1:4] == ["4.24", "5.60", "96.4"] and rows[1].split(" | ")[5] == "650"
    js = json.loads(umi_cli("wbc", "table", str(run), "--json").stdout)
    assert js[0]["name"] == "ours" and js[0]["pos_err_cm"] == 4.24


def test_table_names_an_eval_file_by_its_controllers_recorded_variant(tmp_path):
    # `umi wbc eval --json` has no top-level variant: the controller's training record ("train") names it.
    (tmp_path / "eval_cpu500_a.json").write_text(json.dumps({**_eval(2.34, 3.70, 98.8),
                                                            "train": {"variant": "no_preview", "iterations": 1050}}))
    (tmp_path / "eval_cpu500_b.json").write_text(json.dumps(_eval(2.04, 2.91, 98.6)))  # nothing recorded: its name
    js = json.loads(umi_cli("wbc", "table", str(tmp_path / "eval_cpu500_b.json"),
                            str(tmp_path / "eval_cpu500_a.json"), "--json").stdout)
    assert [(r["name"], r["label"], r["iterations"]) for r in js] == [
        ("no_preview", "(-) preview", 1050), ("eval_cpu500_b", "eval_cpu500_b", None)]


def test_table_refuses_what_is_not_an_evaluation_in_one_sentence(tmp_path):
    (tmp_path / "notes.json").write_text("not json")
    (tmp_path / "config.json").write_text(json.dumps({"variant": "ours", "num_envs": 4096}))
    for path, says in ((tmp_path / "missing.json", "not found"), (tmp_path / "notes.json", "is not JSON"),
                       (tmp_path / "config.json", "holds no evaluation")):
        out = umi_cli("wbc", "table", str(path))
        assert out.returncode != 0
        msg = (out.stderr + out.stdout).strip()
        assert says in msg and str(path) in msg and len(msg.splitlines()) == 1, msg
