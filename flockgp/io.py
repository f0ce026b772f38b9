"""Artifacts: atomic writes of metrics.json, trajectory.npz and gp.npz."""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["atomic_write", "write_json", "write_npz", "trajectory_arrays", "load_trajectory"]


def atomic_write(path: str | os.PathLike, write) -> Path:
    """Call ``write(tmp_path)`` and move the result onto ``path`` atomically (same folder)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp's 0600 would make results private
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _clean(x):
    """JSON-safe: non-finite floats become null, numpy scalars become Python numbers."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def write_json(path, obj: dict) -> Path:
    def w(tmp):
        with open(tmp, "w") as fh:
            json.dump(_clean(obj), fh, indent=2, sort_keys=False)
            fh.write("\n")

    return atomic_write(path, w)


def write_npz(path, arrays: dict[str, np.ndarray]) -> Path:
    def w(tmp):
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)

    return atomic_write(path, w)


def trajectory_arrays(res) -> dict[str, np.ndarray]:
    """t (T,); q, v, u, f_true, f_pred, f_std (T, B, n, d); edges (E, 2); distances (E,)."""
    out = {"t": res.t.cpu().numpy()}
    for k in ("q", "v", "u", "f_true", "f_pred", "f_std"):
        out[k] = getattr(res, k).detach().cpu().numpy()
    out["edges"] = res.framework.edges.cpu().numpy()
    out["distances"] = res.framework.distances.cpu().numpy()
    if res.framework.shape is not None:
        out["shape"] = res.framework.shape.cpu().numpy()
    return out


def load_trajectory(path) -> dict[str, np.ndarray]:
    with np.load(path) as z:
        return {k: z[k] for k in z.files}
