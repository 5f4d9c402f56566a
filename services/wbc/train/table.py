"""Evaluation results as one table (the paper's Table 1 layout): ``umi wbc table``.

Reads what ``umi wbc eval --json`` and ``tools/device/wbc_job.py`` write, so a table in docs/ is printed by a
command from the files beside it rather than copied by hand.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from umi_wbc.train.variants import PAPER_ROW_NAMES, VARIANTS

EVAL_KEYS = ("pos_err_cm", "orn_err_deg", "survival_pct", "power_w")


class TableError(ValueError):
    pass


def _is_eval(d: object) -> bool:
    return isinstance(d, dict) and all(isinstance(d.get(k), (int, float)) for k in EVAL_KEYS)


def read_rows(sources: list[str | Path]) -> list[dict]:
    """One row per evaluation found in ``sources``: a run directory (its eval_toss.json), a JSON file of one
    evaluation, or a JSON object of name -> evaluation (wbc_job's ablation.json; other entries are skipped).
    Rows of the paper's variants come in Table 1's order, the others after them as given."""
    rows: list[dict] = []
    for src in map(Path, sources):
        path = src / "eval_toss.json" if src.is_dir() else src
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise TableError(f"{path} not found: give a run directory with eval_toss.json or an eval JSON "
                             "file") from None
        except ValueError as exc:
            raise TableError(f"{path} is not JSON ({exc}): give what `umi wbc eval --json` wrote") from None
        if _is_eval(data):
            # wbc_job.py names its variant; `umi wbc eval --json` records the controller's training ("train").
            recorded = data.get("train") if isinstance(data.get("train"), dict) else {}
            found = {data.get("variant") or recorded.get("variant") or (src.name if src.is_dir() else src.stem): data}
        elif isinstance(data, dict) and any(_is_eval(v) for v in data.values()):
            found = {k: v for k, v in data.items() if _is_eval(v)}
        else:
            raise TableError(f"{path} holds no evaluation (keys {', '.join(EVAL_KEYS)}): give what "
                             "`umi wbc eval --json` or wbc_job.py wrote")
        for name, ev in found.items():
            # wbc_job.py's training result: "train_result" (beside the eval's own "train", the controller's
            # recorded training); in job files before it, "train".
            train = ev.get("train_result") or ev.get("train") or {}
            # The training's error EMAs at its end (with pushes and transports), where the job recorded them.
            ema = ((f"{100 * train['pos_err_m']:.1f} / {math.degrees(train['orn_err_rad']):.1f}")
                   if isinstance(train.get("pos_err_m"), float) and isinstance(train.get("orn_err_rad"), float)
                   else "")
            rows.append({"name": name, **{k: float(ev[k]) for k in EVAL_KEYS}, "episodes": ev.get("episodes"),
                         "iterations": train.get("iterations"), "train_ema_cm_deg": ema, "source": str(path)})
    names = [r["name"] for r in rows]
    for r in rows:  # the same variant from several runs: say which run each row is
        r["label"] = PAPER_ROW_NAMES.get(r["name"], r["name"])
        if names.count(r["name"]) > 1:
            path = Path(r["source"])
            r["label"] += f" ({path.parent.name if path.name == 'eval_toss.json' else path.stem})"
    order = {v: i for i, v in enumerate(VARIANTS)}
    return sorted(rows, key=lambda r: order.get(r["name"], len(order)))


COLUMNS = ("variant", "pos err cm", "orn err deg", "survival %", "power W", "iterations", "episodes",
           "training EMA at the end: pos cm / orn deg")


def cells(r: dict) -> list[str]:
    """One row as COLUMNS' text (the Markdown table and the console's)."""
    return [r["label"], f"{r['pos_err_cm']:.2f}", f"{r['orn_err_deg']:.2f}", f"{r['survival_pct']:.1f}",
            f"{r['power_w']:.0f}", str(r["iterations"] or ""), str(r["episodes"] or ""), r["train_ema_cm_deg"]]


def markdown(rows: list[dict]) -> str:
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(cells(r)) + " |" for r in rows]
    return "\n".join(lines)
