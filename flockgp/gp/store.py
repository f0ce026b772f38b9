"""A learned GP model saved to a file and loaded back: the model's kind and settings, its kernel's
structure, its state (data, hyperparameters, normalization and posterior) and reference
predictions that the loaded model must reproduce.

The file holds plain data and tensors only (``torch.load(weights_only=True)`` reads it), never
pickled code: a kernel is saved by its structure (:func:`kernel_spec`) when it is built from
gpytorch's RBF, Matern, RQ, Scale, Additive and Product kernels with their default
constraints; any other kernel is refused at saving, and a loaded model whose predictions
differ from the saved ones is refused at loading.
"""

from __future__ import annotations

from pathlib import Path

import gpytorch
import torch
from torch import Tensor

from flockgp.errors import ParameterError
from flockgp.files import atomic_write
from flockgp.gp.features import Inputs
from flockgp.gp.fit import MAX_ITERS, FitOptions
from flockgp.gp.model import GPModel, ModelKind

__all__ = ["FORMAT", "kernel_factory", "kernel_spec", "load_model", "save_model"]

#: the format tag of a saved model
FORMAT = "flockgp.gp.model/1"

_LEAVES = {"rbf": gpytorch.kernels.RBFKernel, "rq": gpytorch.kernels.RQKernel}
_DEFAULT_CONSTRAINT = gpytorch.constraints.Positive


def kernel_spec(kernel: gpytorch.kernels.Kernel) -> dict:
    """The structure of a gpytorch kernel as plain data, e.g. ``{"scale": {"matern": 2.5}}``.

    Args:
        kernel: a gpytorch kernel of RBF, Matern, RQ leaves under Scale, Additive and
            Product, with default constraints.

    Returns:
        dict: nested, one key each (``scale``, the child's spec; ``sum`` or ``product``, a list
        of specs; ``matern``, nu; ``rbf`` or ``rq``, None).

    Raises:
        ParameterError: ``kernel``, for a kernel this format cannot hold (another class,
            active dims, priors, or constraints other than the default).
    """
    k = gpytorch.kernels
    if kernel.active_dims is not None or any(True for _ in kernel.named_priors()):
        raise ParameterError(
            "kernel", type(kernel).__name__, "with active dims or priors cannot be saved"
        )
    for _, _, constraint in kernel.named_parameters_and_constraints():
        if constraint is not None and type(constraint) is not _DEFAULT_CONSTRAINT:
            raise ParameterError(
                "kernel",
                type(kernel).__name__,
                "with a constraint other than Positive cannot be saved",
            )
    if isinstance(kernel, k.ScaleKernel):
        return {"scale": kernel_spec(kernel.base_kernel)}
    if isinstance(kernel, k.AdditiveKernel | k.ProductKernel):
        name = "product" if isinstance(kernel, k.ProductKernel) else "sum"
        return {name: [kernel_spec(c) for c in kernel.kernels]}
    if type(kernel) is k.MaternKernel:
        return {"matern": float(kernel.nu)}
    for name, cls in _LEAVES.items():
        if type(kernel) is cls:
            return {name: None}
    raise ParameterError(
        "kernel",
        type(kernel).__name__,
        "cannot be saved (only RBF, Matern, RQ and their scale, sum and product)",
    )


def _build(spec: dict, batch_shape, ard_num_dims):
    ((name, arg),) = spec.items()
    k = gpytorch.kernels
    bs = torch.Size(batch_shape)
    if name == "scale":
        return k.ScaleKernel(_build(arg, bs, ard_num_dims), batch_shape=bs)
    if name in ("sum", "product"):
        parts = [_build(c, bs, ard_num_dims) for c in arg]
        return (k.ProductKernel if name == "product" else k.AdditiveKernel)(*parts)
    if name == "matern":
        return k.MaternKernel(nu=float(arg), batch_shape=bs, ard_num_dims=ard_num_dims)
    return _LEAVES[name](batch_shape=bs, ard_num_dims=ard_num_dims)


def kernel_factory(spec: dict):
    """A kernel factory ``f(batch_shape=..., ard_num_dims=...)`` of a :func:`kernel_spec`.

    Args:
        spec: what :func:`kernel_spec` returned.

    Returns:
        The factory, building a fresh kernel of that structure (default hyperparameters).
    """

    def factory(batch_shape=(), ard_num_dims=None):
        return _build(spec, batch_shape, ard_num_dims)

    return factory


def _reference_inputs(model: GPModel) -> Tensor:
    """Raw inputs (n, B, p) at which a saved model's predictions are recorded: the first
    training slot, shifted by a tenth of the input scale (off the data)."""
    return model.train_x[..., 0, :] + 0.1 * model.transform.x.scale


def save_model(model: GPModel, path) -> Path:
    """Write ``model`` to ``path``, atomically (see the module docstring).

    Args:
        model: the :class:`flockgp.gp.model.GPModel`.
        path: the file to write (a run's ``model.pt``).

    Returns:
        ``path`` as a Path.

    Raises:
        ParameterError: a kernel the format cannot hold (:func:`kernel_spec`).
    """
    if not model.has_posterior:
        raise ParameterError("model", type(model).__name__, "holds no data to save")
    config = model.config()
    spec = kernel_spec(model.covar_module)
    fit = config["fit"]
    p = _reference_inputs(model)
    with torch.no_grad():
        mean, std = model.frozen.mean_std(p)
    payload = {
        "format": FORMAT,
        "kind": model.kind.value,
        "batch_shape": list(model.batch_shape),
        "kernel": spec,
        "inputs": model.inputs.value,
        "noise_std": model.noise_std,
        "jitter": model.jitter,
        "seed": model.seed,
        "inducing": config.get("inducing"),
        "fit": {
            "optimizer": fit.optimizer.value,
            "iters": fit.iters,
            "lr": fit.lr,
            "warm_iters": fit.warm_iters,
            "members": fit.members,
        },
        "state": {
            k: v.detach().cpu() if isinstance(v, Tensor) else v
            for k, v in model.state_dict().items()
        },
        "check": {
            "p": p.detach().cpu(),
            "mean": mean.detach().cpu(),
            "std": std.detach().cpu(),
        },
    }
    return atomic_write(path, lambda tmp: torch.save(payload, tmp))


def load_model(path, dtype: torch.dtype = torch.float64, device=None) -> GPModel:
    """The model saved at ``path`` (:func:`save_model`), checked against its saved predictions.

    Args:
        path: the file.
        dtype: the loaded model's dtype.
        device: its device; None: the CPU.

    Returns:
        The :class:`flockgp.gp.model.GPModel`, of the saved kind and state.

    Raises:
        ParameterError: ``path``, for a file that is missing, unreadable, not a saved model,
            or whose loaded model does not reproduce the saved predictions.
    """
    path = Path(path)
    if not path.is_file():
        raise ParameterError("path", str(path), "no such file")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unreadable file is bad input
        raise ParameterError("path", str(path), f"unreadable ({type(exc).__name__})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ParameterError("path", str(path), f"not a saved GP model ({FORMAT})")
    try:
        kind = ModelKind(data["kind"])
        kwargs = dict(
            batch_shape=tuple(data["batch_shape"]),
            inputs=Inputs(data["inputs"]),
            noise_std=float(data["noise_std"]),
            jitter=float(data["jitter"]),
            fit=_fit_options(data["fit"]),
            seed=int(data["seed"]),
        )
        if data.get("inducing") is not None:
            kwargs["inducing"] = int(data["inducing"])
        saved = data["state"]["transform.x.loc"].dtype  # the dtype it was learned in
        model = GPModel.kinds[kind](kernel_factory(data["kernel"]), **kwargs).to(saved)
        model.load_state_dict(data["state"])
        check = data["check"]
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise ParameterError("path", str(path), f"a corrupt saved model ({exc})") from None
    with torch.no_grad():
        mean, std = model.frozen.mean_std(check["p"].to(model.dtype))
        gap = float((mean - check["mean"]).abs().max()) / (1.0 + float(check["mean"].abs().max()))
        gap_std = float((std - check["std"]).abs().max()) / (1.0 + float(check["std"].max()))
        tol = 1e-9 if model.dtype == torch.float64 else 1e-4
        if not (gap <= tol and gap_std <= tol):
            raise ParameterError(
                "path",
                str(path),
                "the loaded model does not reproduce "
                f"its saved predictions (relative gap {max(gap, gap_std):.2e})",
            )
    return model.to(dtype=dtype, device=device or "cpu")


def _fit_options(saved: dict) -> FitOptions:
    """The saved model's fit options; iteration counts beyond :data:`flockgp.gp.fit.MAX_ITERS`
    (a file written before that bound) are read as the bound: a loaded model is a prior, which
    never fits, and a learner that fits takes its own options."""
    saved = dict(saved)
    for key in ("iters", "warm_iters"):
        if isinstance(saved.get(key), int) and saved[key] > MAX_ITERS:
            saved[key] = MAX_ITERS
    return FitOptions(**saved)
