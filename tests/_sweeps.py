"""Hand-made sweep dirs for the report's tests (the tables and the figures): a job's
.hydra/overrides.yaml with its metrics.json or error.json."""

from __future__ import annotations

import json

import numpy as np
import yaml


def make_job(root, name, overrides, metrics=None, error=None):
    job = root / str(name)
    (job / ".hydra").mkdir(parents=True)
    (job / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(list(overrides)))
    if metrics is not None:
        (job / "metrics.json").write_text(json.dumps(metrics))
    if error is not None:
        (job / "error.json").write_text(json.dumps(error))
    return job


def run_metrics(
    values: dict, status="ok", fit_time=None, nominal=None, batch=True, compare=None
) -> dict:
    """metrics.json of a run whose members hold ``values`` (key -> list); scalars: means."""
    m = {k: float(np.mean(v)) for k, v in values.items()}
    m.update(status=status, controller="learning", error=None, stopped_at=None)
    if batch:
        m["members"] = {k: list(v) for k, v in values.items()}
    if fit_time is not None:
        m["gp"] = {"fit_time_s": fit_time}
    if nominal is not None:
        m["compare"] = {"nominal": nominal}
    if compare is not None:  # {variant: its metrics.json entry}
        m["compare"] = {**m.get("compare", {}), **compare}
    return m
