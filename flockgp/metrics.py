"""Metrics of a run: shape error, velocity disagreement, Lyapunov function, flock motion.

All take recorded batch-major tensors of shape (R, B, n, d) and return per-record (R, B) series or
per-member (B,) values; :func:`summary` reduces them to the scalars of metrics.json (means
over the batch).
"""

from __future__ import annotations

import math
from enum import Enum

import torch

from flockgp.rigidity import relative_positions, squared_distance_error

__all__ = [
    "ACCELERATION",
    "LENGTH",
    "OBJECTIVES",
    "SPEED",
    "UNITS",
    "Objective",
    "shape_error",
    "velocity_disagreement",
    "lyapunov",
    "mean_velocity",
    "mean_neighbour_distance",
    "min_pairwise_distance",
    "settling_time",
    "force_rmse",
    "force_rmse_members",
    "series",
    "summary",
    "with_unit",
]

#: the units: the scenario's length unit (the paper gives its distances, ~300, without a
#: unit) and seconds; the forces are accelerations (unit masses)
LENGTH, SPEED, ACCELERATION = "length", "length/s", "length/s^2"
#: the units of the summary's metrics, by their key (e_k = |z_k|^2 - d_k^2 is an area)
UNITS = {
    "velocity_disagreement_final": SPEED,
    "shape_error_final": f"{LENGTH}^2",
    "mean_velocity_drift": SPEED,
    "force_rmse_disturbed": ACCELERATION,
    "force_rmse": ACCELERATION,
    "min_distance": LENGTH,
    "mean_neighbour_distance_final": LENGTH,
    "settling_time": "s",
}


def with_unit(label: str, key: str) -> str:
    """A metric's name with its unit, as the report's tables and figures give it.

    Args:
        label: the metric's name (``late |delta|``).
        key: its summary key (``velocity_disagreement_final``).

    Returns:
        str: ``label [unit]`` (:data:`UNITS`), or ``label`` for a metric without a unit.
    """
    unit = UNITS.get(key)
    return f"{label} [{unit}]" if unit else label


class Objective(str, Enum):
    """Scalars of :func:`summary` that a sweep may optimise (the ``objective`` config key)."""

    shape_error_final = "shape_error_final"
    velocity_disagreement_final = "velocity_disagreement_final"
    lyapunov_final = "lyapunov_final"
    lyapunov_normalized_final = "lyapunov_normalized_final"
    mean_velocity_drift = "mean_velocity_drift"
    mean_neighbour_distance_final = "mean_neighbour_distance_final"
    min_distance = "min_distance"
    settling_time = "settling_time"
    wall_time_s = "wall_time_s"
    steps_per_s = "steps_per_s"
    force_rmse = "force_rmse"
    force_rmse_disturbed = "force_rmse_disturbed"


#: the objectives' names
OBJECTIVES = tuple(o.value for o in Objective)

#: Above this many agents the minimum distance is taken over graph edges only.
ALL_PAIRS_MAX_N = 500


def shape_error(q: torch.Tensor, edges, distances) -> torch.Tensor:
    """The shape error |e|, with e_k = |z_k|^2 - d_k^2 of eq. (2).

    Args:
        q: positions (..., n, d), e.g. recorded (R, B, n, d).
        edges: (E, 2) long tensor of ordered pairs.
        distances: desired distances d_k (E,).

    Returns:
        |e| (...), in distance^2 units.
    """
    return torch.linalg.vector_norm(squared_distance_error(q, edges, distances), dim=-1)


def velocity_disagreement(v: torch.Tensor) -> torch.Tensor:
    """The velocity disagreement |delta|, with delta_i = v_i - mean(v) (Section 3).

    Args:
        v: velocities (..., n, d).

    Returns:
        |delta| (...), the norm over all agents and axes.
    """
    delta = v - v.mean(-2, keepdim=True)
    return torch.linalg.vector_norm(delta.flatten(-2), dim=-1)


def lyapunov(q: torch.Tensor, v: torch.Tensor, edges, distances) -> torch.Tensor:
    """The Lyapunov function V(e, delta) = 1/2 |e|^2 + |delta|^2, eq. (23) (Theorem 1's proof).

    Args:
        q: positions (..., n, d).
        v: velocities (..., n, d).
        edges: (E, 2) long tensor of ordered pairs.
        distances: desired distances d_k (E,).

    Returns:
        V (...).
    """
    return 0.5 * shape_error(q, edges, distances) ** 2 + velocity_disagreement(v) ** 2


def mean_velocity(v: torch.Tensor) -> torch.Tensor:
    """The flock's average velocity v_bar.

    Args:
        v: velocities (..., n, d).

    Returns:
        v_bar (..., d).
    """
    return v.mean(-2)


def mean_neighbour_distance(q: torch.Tensor, edges) -> torch.Tensor:
    """Average of |q_i - q_j| over the graph's edges (the paper's "average distance").

    Args:
        q: positions (..., n, d).
        edges: (E, 2) long tensor of ordered pairs.

    Returns:
        The mean edge length (...).
    """
    return torch.linalg.vector_norm(relative_positions(q, edges), dim=-1).mean(-1)


def min_pairwise_distance(q: torch.Tensor, edges) -> tuple[torch.Tensor, str]:
    """Minimum over the run of the distance between any two agents, per member.

    Uses all pairs for n <= ALL_PAIRS_MAX_N and the graph's edges beyond.

    Args:
        q: recorded positions (R, B, n, d).
        edges: (E, 2) long tensor of ordered pairs.

    Returns:
        tuple: (distance, scope), the minimum (B,) and "all_pairs" or "edges".
    """
    R, B, n, _ = q.shape
    if n <= ALL_PAIRS_MAX_N:
        iu = torch.triu_indices(n, n, 1)
        best = torch.full((B,), math.inf, dtype=q.dtype, device=q.device)
        for chunk in q.split(max(1, 200_000 // (n * n)), 0):  # bounded memory
            # differences, not |x|^2 + |y|^2 - 2 x.y (cdist's default beyond 25 points), which
            # cancels to nothing for a flock far from the origin in float32
            d = torch.cdist(chunk, chunk, compute_mode="donot_use_mm_for_euclid_dist")
            d = d[..., iu[0], iu[1]]
            best = torch.minimum(best, d.amin(dim=(0, 2)))
        return best, "all_pairs"
    d = torch.linalg.vector_norm(relative_positions(q, edges), dim=-1)
    return d.amin(dim=(0, 2)), "edges"


def settling_time(t: torch.Tensor, V_norm: torch.Tensor, tol: float) -> torch.Tensor:
    """First recorded time after which V/V(0) stays <= tol, per member.

    Args:
        t: record times (R,).
        V_norm: V/V(0) (R, B).
        tol: the settling threshold on V/V(0).

    Returns:
        The settling time (B,) of t's dtype; NaN where the last record is above ``tol``.
    """
    above = V_norm > tol  # (R, B)
    R = above.shape[0]
    idx = torch.arange(R, device=above.device).unsqueeze(1).expand_as(above)
    last_above = torch.where(above, idx, torch.full_like(idx, -1)).amax(0)  # (B,)
    out = torch.full(last_above.shape, math.nan, dtype=t.dtype, device=t.device)
    last_above = last_above.to(t.device)
    ok = last_above < R - 1
    out[ok] = t[(last_above[ok] + 1)]
    return out


def force_rmse(f_true: torch.Tensor, f_pred: torch.Tensor, t: torch.Tensor) -> dict:
    """RMS of f_true - f_pred and of f_true over the second half of the run, all agents/axes.

    Args:
        f_true: the recorded force (R, B, n, d).
        f_pred: the recorded f_hat + mu (R, B, n, d).
        t: record times (R,).

    Returns:
        Floats ``force_rmse`` and ``force_rms``; where some agent's force is not identically
        0, the same over those disturbed agents, ``force_rmse_disturbed`` and
        ``force_rms_disturbed``, and their ratio ``force_error_relative`` (else None).
    """
    half = t >= 0.5 * float(t[-1]) if len(t) else t.bool()
    ft, fp = f_true[half], f_pred[half]
    err = ft - fp
    out = {
        "force_rmse": float(err.pow(2).mean().sqrt()),
        "force_rms": float(ft.pow(2).mean().sqrt()),
    }
    disturbed = (f_true.abs().amax(dim=(0, 1, 3)) > 0) if len(t) else None
    if disturbed is not None and bool(disturbed.any()):
        out["force_rmse_disturbed"] = float(err[:, :, disturbed].pow(2).mean().sqrt())
        out["force_rms_disturbed"] = float(ft[:, :, disturbed].pow(2).mean().sqrt())
        out["force_error_relative"] = out["force_rmse_disturbed"] / out["force_rms_disturbed"]
    else:
        out["force_error_relative"] = None
    return out


def force_rmse_members(f_true: torch.Tensor, f_pred: torch.Tensor, t: torch.Tensor) -> dict:
    """:func:`force_rmse` per batch member.

    Args:
        f_true: the recorded force (R, B, n, d).
        f_pred: the recorded f_hat + mu (R, B, n, d).
        t: record times (R,).

    Returns:
        dict: {key: (B,) tensor}, the RMS over each member's records of the second half, agents and
        axes, under :func:`force_rmse`'s keys (the disturbed ones only where an agent is
        disturbed; ``force_error_relative`` their ratio).
    """
    half = t >= 0.5 * float(t[-1]) if len(t) else t.bool()
    ft, err = f_true[half], f_true[half] - f_pred[half]

    def rms(x):  # (R, B, k, d) -> (B,)
        return x.pow(2).mean(dim=(0, 2, 3)).sqrt()

    out = {"force_rmse": rms(err), "force_rms": rms(ft)}
    disturbed = (f_true.abs().amax(dim=(0, 1, 3)) > 0) if len(t) else None
    if disturbed is not None and bool(disturbed.any()):
        out["force_rmse_disturbed"] = rms(err[:, :, disturbed])
        out["force_rms_disturbed"] = rms(ft[:, :, disturbed])
        out["force_error_relative"] = out["force_rmse_disturbed"] / out["force_rms_disturbed"]
    return out


def series(res) -> dict[str, torch.Tensor]:
    """Per-record series of a SimResult.

    Args:
        res: a :class:`flockgp.simulate.SimResult`.

    Returns:
        ``shape_error``, ``velocity_disagreement``, ``lyapunov``, ``lyapunov_normalized``
        (V/V(0)) and ``mean_neighbour_distance``, each (R, B), and ``mean_velocity``
        (R, B, d).
    """
    fw = res.framework
    V = lyapunov(res.q, res.v, fw.edges, fw.distances)
    return {
        "shape_error": shape_error(res.q, fw.edges, fw.distances),
        "velocity_disagreement": velocity_disagreement(res.v),
        "lyapunov": V,
        "lyapunov_normalized": V / V[:1].clamp_min(torch.finfo(V.dtype).tiny),
        "mean_velocity": mean_velocity(res.v),
        "mean_neighbour_distance": mean_neighbour_distance(res.q, fw.edges),
    }


def summary(res, settle_tol: float = 1e-3) -> dict:
    """The scalars of metrics.json (means over the batch), and each member's under ``members``.

    The members of a batch are seeds of one scenario (their own perturbation, data and
    noise). The force RMSEs of ``members`` are each member's own RMS, so that their mean is
    not the pooled RMS of the scalar ``force_rmse``.

    Args:
        res: a :class:`flockgp.simulate.SimResult`.
        settle_tol: the threshold on V/V(0) of ``settling_time``.

    Returns:
        dict: JSON-ready, the batch means of the final and initial errors, the settling
        time (None where a member never settles), the force RMSEs (:func:`force_rmse`), the
        run's status and timing, and ``members``: {key: [B values]}, None for a non-finite
        one.
    """
    s = series(res)
    mv = s["mean_velocity"]
    drift = torch.linalg.vector_norm(mv[-1] - mv[0], dim=-1)
    mind, scope = min_pairwise_distance(res.q, res.framework.edges)
    settle = settling_time(res.t, s["lyapunov_normalized"], settle_tol)

    def m(x):
        return float(x.double().mean())

    out = {
        "shape_error_initial": m(s["shape_error"][0]),
        "shape_error_final": m(s["shape_error"][-1]),
        "velocity_disagreement_initial": m(s["velocity_disagreement"][0]),
        "velocity_disagreement_final": m(s["velocity_disagreement"][-1]),
        "lyapunov_final": m(s["lyapunov"][-1]),
        "lyapunov_normalized_final": m(s["lyapunov_normalized"][-1]),
        "mean_velocity_drift": m(drift),
        "mean_neighbour_distance_final": m(s["mean_neighbour_distance"][-1]),
        "min_distance": m(mind),
        "min_distance_scope": scope,
        "min_desired_distance": float(res.framework.distances.min()),
        "settling_time": m(settle) if bool(torch.isfinite(settle).all()) else None,
        "settle_tol": settle_tol,
        "t_final": round(float(res.t[-1]), 9),
        "steps": res.steps,
        "wall_time_s": res.wall_time_s,
        "steps_per_s": res.steps_per_s,
        "compiled": bool(res.compiled),
        "compile_time_s": res.compile_time_s,
        "batch": int(res.q.shape[1]),
        "status": res.status,
        "error": res.error,
        "stopped_at": res.stopped_at,
        "diverged": bool(res.diverged),
        "diverged_at": res.diverged_at,
        "controller": res.controller,
    }
    out.update(force_rmse(res.f_true, res.f_pred, res.t))
    per_member = {
        "shape_error_initial": s["shape_error"][0],
        "shape_error_final": s["shape_error"][-1],
        "velocity_disagreement_initial": s["velocity_disagreement"][0],
        "velocity_disagreement_final": s["velocity_disagreement"][-1],
        "lyapunov_final": s["lyapunov"][-1],
        "lyapunov_normalized_final": s["lyapunov_normalized"][-1],
        "mean_velocity_drift": drift,
        "mean_neighbour_distance_final": s["mean_neighbour_distance"][-1],
        "min_distance": mind,
        "settling_time": settle,  # None where that member never settled
        **force_rmse_members(res.f_true, res.f_pred, res.t),
    }
    out["members"] = {
        k: [v if math.isfinite(v) else None for v in x.double().tolist()]
        for k, x in per_member.items()
    }
    return out
