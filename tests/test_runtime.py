"""flockgp.runtime: the memory check of a run's states and records, against its arithmetic by
hand, on a device of a memory set by the test."""

from __future__ import annotations

import pytest

from flockgp import runtime
from flockgp.errors import ParameterError
from flockgp.simulate import SimConfig

GIB = 2**30


def _numbers(batch: int, n: int, steps: int, record_every: int, variants: int) -> tuple:
    """(states, records) in numbers, by hand: 64 an agent state; 8 arrays of (R, B, n, 3)."""
    records = steps // record_every + 1 + (steps % record_every != 0)
    return batch * n * 64, 8 * records * batch * n * 3 * variants


@pytest.mark.parametrize(
    ("batch", "record_every", "variants", "refused"),
    [(5_000_000, 1, 1, "record_every"),  # 9.5 GiB of states + 14.3 of records > 19.2; 2 fit
     (7_000_000, 3, 1, "batch"),  # 13.4 + 10.0 at 2 records already: the batch is named
     (1_000_000, 1, 2, None),  # 1.9 + 5.7: runs
     (5_000_000, 3, 1, None)],  # 2 records: 9.5 + 7.2, below 80% of 24 GiB: runs
)  # fmt: skip
def test_a_run_is_refused_where_its_states_and_records_together_exceed_memory(
    monkeypatch, batch, record_every, variants, refused
):
    monkeypatch.setattr(runtime, "available_bytes", lambda device=None: 24 * GIB)
    sim = SimConfig(T=0.003, dt=1e-3, batch=batch, record_every=record_every)
    states, records = _numbers(batch, 4, 3, record_every, variants)
    need = 8 * (states + records)
    assert (need > 0.8 * 24 * GIB) is (refused is not None)
    if refused is None:
        runtime.check_run_memory(sim, 4, 3, variants)
        return
    with pytest.raises(ParameterError) as info:
        runtime.check_run_memory(sim, 4, 3, variants)
    assert info.value.param == refused
    assert f"{need / GIB:.3g} GiB of 24 GiB" in str(info.value)
    assert max(states, records) * 8 < 0.8 * 24 * GIB  # neither share alone is refused


@pytest.mark.parametrize("dtype,refused", [("float64", True), ("float32", False)])
def test_the_memory_check_counts_the_dtype(monkeypatch, dtype, refused):
    """float32 halves the bytes: the 16.7 GiB of float64 fit 80% of 16 GiB only in float32."""
    monkeypatch.setattr(runtime, "available_bytes", lambda device=None: 16 * GIB)
    sim = SimConfig(T=0.003, dt=1e-3, batch=5_000_000, record_every=3, dtype=dtype)
    if refused:
        with pytest.raises(ParameterError):
            runtime.check_run_memory(sim, 4, 3, 1)
    else:
        runtime.check_run_memory(sim, 4, 3, 1)


@pytest.mark.parametrize(("dim", "variants", "refused"), [(3, 1, True), (2, 1, False),
                                                         (2, 3, True)])  # fmt: skip
def test_the_records_are_counted_in_the_space_dimension_and_per_variant(
    monkeypatch, dim, variants, refused
):
    """8 arrays of (R, B, n, d) per variant: 4 records of 5e6 x 4 agents are 14.3 GiB at d = 3
    and 9.5 at d = 2, beside 9.5 GiB of states; 3 variants in 2D are 28.6. The message names
    the variants and offers fewer where there are several."""
    monkeypatch.setattr(runtime, "available_bytes", lambda device=None: 24 * GIB)
    sim = SimConfig(T=0.003, dt=1e-3, batch=5_000_000, record_every=1)
    want = 8 * 5_000_000 * 4 * (64 + 8 * 4 * dim * variants)
    assert (want > 0.8 * 24 * GIB) is refused
    if not refused:
        runtime.check_run_memory(sim, 4, dim, variants)
        return
    with pytest.raises(ParameterError) as info:
        runtime.check_run_memory(sim, 4, dim, variants)
    text = str(info.value)
    assert f"{want / GIB:.3g} GiB" in text and f"{variants} variant" in text
    assert ("compare fewer variants" in text) is (variants > 1)
