"""benchmarks/gpu_check.py, the prepared GPU check, run as it runs where no GPU is (``--device cpu
--size tiny``): its files and rows, the loop rate each run reports against its own agents and
steps, and a clear refusal of ``--device cuda`` without a CUDA device (no speed is asserted)."""

from __future__ import annotations

import json

import pytest
import torch

from benchmarks import gpu_check as gpu


@pytest.mark.slow  # three learning runs in subprocesses
def test_the_cpu_dry_run_writes_every_row(tmp_path):
    assert gpu.main(["--size", "tiny", "--device", "cpu", "--out", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "gpu.json").read_text())
    assert report["error"] is None and report["device"] == "cpu"
    rows = {r["case"]: r for r in report["rows"]}
    assert rows["tests/test_gpu.py"]["met"] is True
    (tetra,) = [r for c, r in rows.items() if c.startswith("tetra learning")]
    for run in (tetra["extra"]["device"], tetra["extra"]["cpu"]):
        assert run["status"] == "ok" and run["agents"] == 4 * 8 and run["steps"] == 60
        assert run["agent_steps_per_s"] == pytest.approx(4 * 8 * 60 / run["loop_s"])
        assert run["fits"] >= 1  # the GPs were fitted: the dry run takes the GP path
    (big,) = [r for c, r in rows.items() if c.startswith("learning run, n = 50")]
    assert big["extra"]["status"] == "ok" and big["extra"]["peak_device_mib"] is None
    assert big["extra"]["fits"] >= 1
    text = (tmp_path / "gpu.md").read_text()
    assert text.count("\n| gpu |") == len(report["rows"]) == 3


@pytest.mark.skipif(torch.cuda.is_available(), reason="a CUDA device is here")
def test_cuda_without_a_device_is_refused(capsys):
    with pytest.raises(SystemExit) as exc:
        gpu.main(["--device", "cuda"])
    assert exc.value.code == 2
    assert "--device='cuda': no CUDA device here" in capsys.readouterr().err
