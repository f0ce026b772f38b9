"""A batch of independent GPs of one kind, as one gpytorch module: :class:`GPModel`, the base of
the three kinds

- :class:`flockgp.gp.exact.Exact`: the exact GP of eq. (9), fitted by the exact marginal
  likelihood;
- :class:`flockgp.gp.sparse.SGPR` and :class:`flockgp.gp.sparse.SVGP`: inducing-point GPs,
  fitted by Titsias' collapsed bound and by the ELBO.

One GP per (agent, batch member, output): the batch shape is (n, B, d), the loop's agent-major
layout (:mod:`flockgp.layout`). A model owns

- its data: the training set of its posterior (raw inputs and targets, and the valid slots of
  ragged data sets), as buffers;
- its hyperparameters: the gpytorch kernel (``covar_module``) and likelihood, as submodules,
  and the input and outcome normalization (``transform``, :mod:`flockgp.gp.transforms`);
- its objective (each kind's :meth:`GPModel.objective`), and the fit that maximizes it;
- one posterior: the factors of :func:`flockgp.gp.linalg.latent_variance` and the mean's
  weights, as buffers. :meth:`GPModel.posterior` evaluates it through the gpytorch kernel
  (differentiable in the inputs: the slow path, used by :mod:`flockgp.bound`), and
  :attr:`GPModel.frozen` is the same posterior frozen for the control loop (the hot path,
  :mod:`flockgp.gp.posterior`).

``state_dict`` holds all four, so that :meth:`GPModel.load_state_dict` restores a learned model
exactly (the data width and the inducing count are part of the state), and ``.to`` moves it.

Fits and posteriors of many agents run in chunks of agents (:meth:`GPModel.chunks`) whose
matrices take at most :data:`FIT_CHUNK_BYTES`: every GP is fitted as if alone
(:class:`flockgp.gp.fit.FitOptions`), so chunks give the result of one joint fit, and a fit's
autograd graph does not grow with the number of agents.
"""

from __future__ import annotations

import math
import time
import warnings
from enum import Enum
from typing import ClassVar

import gpytorch
import torch
from linear_operator import to_dense
from linear_operator.operators import DiagLinearOperator
from linear_operator.utils.errors import NanError, NotPSDError
from torch import Tensor

from flockgp.errors import NumericalError, ParameterError, check_choice, check_positive
from flockgp.gp.features import Inputs, gp_inputs, input_dim
from flockgp.gp.fit import FitOptions, import_optimizers, minimize, positive_flags
from flockgp.gp.kernel_eval import freeze
from flockgp.gp.kernels import make_kernel, rbf
from flockgp.gp.linalg import latent_variance, masked_gram, robust_cholesky
from flockgp.gp.posterior import FrozenPosterior, pad_points
from flockgp.gp.transforms import DataTransform

__all__ = ["FIT_CHUNK_BYTES", "GPModel", "ModelKind", "make_model"]

#: the most bytes of matrices that one chunk of a fit holds (:meth:`GPModel.fit_bytes`): it
#: trades memory for speed, bounding a fit's peak memory whatever the number of agents while
#: keeping chunks of many GPs, large enough for the batched kernels to run efficiently
FIT_CHUNK_BYTES = 256 * 2**20
#: the most bytes of one of the fit's matrices (:meth:`GPModel._matrix_entries` per GP) that
#: one evaluation of an L-BFGS round holds on the CPU: the GPs of a round are evaluated in
#: groups whose matrices stay in the caches (:meth:`GPModel.eval_group`)
EVAL_GROUP_BYTES = 2**20


class ModelKind(str, Enum):
    """The GP kinds."""

    exact = "exact"
    sgpr = "sgpr"
    svgp = "svgp"


def _batched(t: Tensor | None, lead: tuple[int, int]) -> bool:
    """Whether a state tensor carries the (n, B) batch in front (and so is sliced by agents
    and members); constraint bounds and flags do not."""
    return isinstance(t, Tensor) and t.dim() >= 2 and tuple(t.shape[:2]) == lead


class _KernelAndLikelihood(torch.nn.Module):
    """A model's kernel and likelihood as one module whose forward is ``fn``: what
    :meth:`GPModel.on_subset` swaps the parameters of (not a submodule of the model)."""

    def __init__(self, covar_module, likelihood, fn):
        super().__init__()
        self.covar_module, self.likelihood, self.fn = covar_module, likelihood, fn

    def forward(self, *args):
        return self.fn(self.covar_module, self.likelihood, *args)


class GPModel(gpytorch.models.GP):
    """A batch (n, B, d) of independent GPs of one kind (see the module docstring).

    Args:
        kernel: a kernel factory ``kernel(batch_shape=..., ard_num_dims=...)``
            (:mod:`flockgp.gp.kernels`).
        batch_shape: (n, B, d): agents, batch members and outputs (the space dimension).
        inputs: which part of the state (q_i, v_i) the GPs see (:mod:`flockgp.gp.features`).
        noise_std: the measurement noise std, in force units: the likelihood's starting point.
        jitter: the first relative jitter tried when a Cholesky fails.
        fit: the hyperparameter fits (:class:`flockgp.gp.fit.FitOptions`).
        seed: of the fits' random number generator.

    A model starts as float32 on the CPU, as every torch module: ``.to(dtype, device)``.

    Raises:
        ParameterError: naming the argument at fault: a batch shape that is not (n, B, d),
            unknown inputs, a noise std or jitter that is not positive (or a jitter >= 1e-2, a
            noise std whose square overflows),
            or ``fit.members`` for a kind other than the exact GP.
    """

    kind: ClassVar[ModelKind]
    #: the kinds by name, filled as their modules define them (:mod:`flockgp.gp` imports both)
    kinds: ClassVar[dict[ModelKind, type[GPModel]]] = {}
    #: the matrices that a fit holds at its peak, in (m, m) (exact) or (M, m + M) (sparse)
    #: matrices per GP: the kernel evaluations and the objective's intermediates that
    #: autograd keeps, and the backward pass's own, with a margin
    fit_matrices: ClassVar[int] = 12

    @property
    def refit_growth(self) -> float:
        """The data growth that refits where the schedule names none: 2, the data's doublings.

        The learner reads it where :class:`flockgp.gp.learner.Schedule` has no refit_growth.
        """
        return 2.0

    train_x: Tensor
    train_y: Tensor
    train_mask: Tensor | None
    post_weights: Tensor
    post_factor: Tensor
    post_root: Tensor | None

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if "kind" in cls.__dict__:
            GPModel.kinds[cls.kind] = cls

    def __init__(
        self,
        kernel=rbf,
        *,
        batch_shape,
        inputs: Inputs = Inputs.velocity,
        noise_std: float = 1.0,
        jitter: float = 1e-8,
        fit: FitOptions | None = None,
        seed: int = 0,
    ):
        super().__init__()
        self.batch_shape = torch.Size(batch_shape)
        if len(self.batch_shape) != 3:
            raise ParameterError("batch_shape", tuple(batch_shape), "must be (n, B, d)")
        n, B, d = self.batch_shape
        self.inputs = check_choice("inputs", inputs, Inputs)
        self.input_dim = input_dim(self.inputs, d)
        self.noise_std = check_positive("noise_std", noise_std)
        if not math.isfinite(self.noise_std * self.noise_std):  # s^2, on every kernel matrix
            raise ParameterError("noise_std", noise_std, "its square overflows a float")
        if not check_positive("jitter", jitter) < 1e-2:
            raise ParameterError("jitter", jitter, "must be below the largest jitter 1e-2")
        self.jitter = float(jitter)
        self.fit_options = fit if fit is not None else FitOptions()
        members = self.fit_options.members
        if members is not None and self.kind is not ModelKind.exact:
            raise ParameterError("fit.members", members, "applies to the exact GP only")
        #: K where members 0..K-1 are fitted and shared (:class:`FitOptions`), else None
        self.fit_members = members if members is not None and members < B else None
        self.seed = int(seed)
        self._config = dict(
            kernel=kernel,
            inputs=self.inputs,
            noise_std=self.noise_std,
            jitter=self.jitter,
            fit=self.fit_options,
            seed=self.seed,
        )
        self.mean_module = gpytorch.means.ZeroMean(batch_shape=self.batch_shape)
        self.covar_module = make_kernel(kernel, self.batch_shape, self.input_dim)
        self.likelihood = gpytorch.likelihoods.GaussianLikelihood(batch_shape=self.batch_shape)
        self.transform = DataTransform((n, B), self.input_dim, d)
        p = self.input_dim
        self.register_buffer("train_x", torch.zeros(n, B, 0, p))
        self.register_buffer("train_y", torch.zeros(n, B, 0, d))
        self.register_buffer("train_mask", None)
        self.register_buffer("post_weights", torch.zeros(n, B, d, 0))
        self.register_buffer("post_factor", torch.zeros(n, B, d, 0, 0))
        self.register_buffer("post_root", None)
        #: wall time and data width of each hyperparameter fit
        self.fit_times: list[float] = []
        self.fit_at: list[int] = []
        self._frozen_capacity = 0
        self._derived()

    def get_extra_state(self) -> dict:
        """The fit record, part of the state (torch's ``get_extra_state`` hook).

        A loaded model continues where the saved one stopped (its next switch is not a first
        fit).

        Returns:
            dict: {"fit_times": [s], "fit_at": [data widths]}.
        """
        return {"fit_times": list(self.fit_times), "fit_at": list(self.fit_at)}

    def set_extra_state(self, state: dict) -> None:
        """Restore the fit record (torch's ``set_extra_state`` hook).

        Args:
            state: what :meth:`get_extra_state` returned.
        """
        self.fit_times = [float(t) for t in state["fit_times"]]
        self.fit_at = [int(m) for m in state["fit_at"]]

    def _derived(self) -> None:
        """Forget what is derived from the state (rebuilt on first use)."""
        self._frozen: FrozenPosterior | None = None
        self._train: tuple[Tensor, Tensor, Tensor | None] | None = None
        self._loo: Tensor | None = None
        self._last = None  # the exact GP's last factor, for block updates

    def _apply(self, fn, recurse=True):  # .to(), .double(), .cuda(): the derived state goes
        out = super()._apply(fn, recurse)
        self._derived()
        return out

    # ----------------------------------------------------------- shape and state
    @property
    def dtype(self) -> torch.dtype:
        """The model's floating dtype (its buffers' and parameters')."""
        return self.transform.x.loc.dtype

    @property
    def device(self) -> torch.device:
        """The model's device."""
        return self.transform.x.loc.device

    @property
    def m(self) -> int:
        """The width of the training data (slots per GP; the exact GP's matrices are m x m)."""
        return self.train_x.shape[-2]

    @property
    def count(self) -> Tensor:
        """The valid training points of each GP, (n, B, d) (long)."""
        if self.train_mask is None:
            return torch.full(self.batch_shape, self.m, dtype=torch.long, device=self.device)
        return self.train_mask.sum(-1).unsqueeze(-1).expand(self.batch_shape).clone()

    @property
    def noise(self) -> Tensor:
        """The noise variance s^2 of each GP, in normalized units, (n, B, d) (detached)."""
        return self.likelihood.noise.detach().squeeze(-1)

    def training_data(self) -> tuple[Tensor, Tensor, Tensor | None]:
        """The normalized training data of the posterior, cached until the data change.

        Returns:
            tuple: (tx, ty, w), inputs (n, B, d, m, p), targets (n, B, d, m) and the mask
            (n, B, d, m) as 0/1 or None
            (:meth:`flockgp.gp.transforms.DataTransform.normalize_data`).
        """
        if self._train is None:
            with torch.inference_mode(False):
                self._train = self.transform.normalize_data(
                    self.train_x, self.train_y, self.train_mask
                )
        return self._train

    def features(self, x: Tensor) -> Tensor:
        """The GP inputs of a state (:func:`flockgp.gp.features.gp_inputs`).

        Args:
            x: agent-major state (n, B, 2, d).

        Returns:
            The raw GP inputs (n, B, p), a view of x where it can be.
        """
        return gp_inputs(x, self.inputs)

    def config(self) -> dict:
        """The constructor's arguments other than the batch shape.

        Returns:
            dict: a new one; a model of the same kind and settings is
            ``type(self)(batch_shape=..., **model.config())``.
        """
        return dict(self._config)

    #: the buffers that may be None (no mask, no posterior root): a state without them
    #: loads as None
    optional_buffers: ClassVar[tuple[str, ...]] = ("train_mask", "post_root")
    #: the state whose shape depends on the data width (and the inducing count): its entries'
    #: shapes in terms of the batch (n, B, d), the inputs p and a free width ``*``; every other
    #: entry keeps this model's shape, so that a state of another batch or input width is
    #: refused by the load's size check
    width_state: ClassVar[dict[str, tuple[str, ...]]] = {
        "train_x": ("n", "B", "*", "p"),
        "train_y": ("n", "B", "*", "d"),
        "train_mask": ("n", "B", "*"),
        "post_weights": ("n", "B", "d", "*"),
        "post_factor": ("n", "B", "d", "*", "*"),
        "post_root": ("n", "B", "d", "*", "*"),
    }

    def resize_to(self, state: dict[str, Tensor]) -> None:
        """Shape the width-dependent buffers and parameters like ``state``'s, before a load.

        The entries of :attr:`width_state` take ``state``'s shapes, in this model's dtype and
        device; the optional buffers that ``state`` lacks become None.

        Args:
            state: a state dict of a model of this kind.

        Raises:
            ParameterError: ``state``, for a width-dependent entry of another batch or input
                width.
        """
        n, B, d = self.batch_shape
        sizes = {"n": n, "B": B, "d": d, "p": self.input_dim}
        for name in self.optional_buffers:
            if name not in state:
                self._buffers[name] = None
        for name, spec in self.width_state.items():
            value = state.get(name)
            if not isinstance(value, Tensor):
                continue
            want = [sizes.get(s) for s in spec]
            if value.dim() != len(spec) or any(
                w is not None and w != got for w, got in zip(want, value.shape, strict=True)
            ):
                shape = "(" + ", ".join(str(sizes.get(s, "m")) for s in spec) + ")"
                raise ParameterError(
                    "state", name, f"has shape {tuple(value.shape)}, this model's is {shape}"
                )
            path, _, attr = name.rpartition(".")
            owner = self.get_submodule(path) if path else self
            dtype = self.dtype if value.is_floating_point() else value.dtype
            empty = torch.empty_like(value, dtype=dtype, device=self.device)  # its layout too
            if attr in owner._parameters:
                if owner._parameters[attr] is None or owner._parameters[attr].shape != value.shape:
                    owner._parameters[attr] = torch.nn.Parameter(empty)
            else:
                old = owner._buffers.get(attr)
                if old is None or old.shape != value.shape or old.dtype != dtype:
                    owner._buffers[attr] = empty

    def load_state_dict(self, state_dict, strict: bool = True, assign: bool = False):
        """Load a state (of any data width), then forget what derives from it.

        Args:
            state_dict: a state dict of a model of this kind (:meth:`resize_to`).
            strict: as torch's: refuse missing and unexpected keys.
            assign: as torch's: assign the state's tensors instead of copying them.

        Returns:
            torch's ``(missing_keys, unexpected_keys)``.
        """
        self.resize_to(state_dict)
        out = super().load_state_dict(state_dict, strict=strict, assign=assign)
        self._derived()
        return out

    def select(self, agents=slice(None), members=slice(None)) -> GPModel:
        """A model of the same kind for some agents' and members' GPs only.

        Args:
            agents: a slice or an index tensor of the n agents.
            members: a slice or an index tensor of the B batch members.

        Returns:
            A copy of their state, their posterior included, of this model's dtype and device
            (the model itself where the selection is every GP).
        """
        lead = tuple(self.batch_shape[:2])
        if all(
            isinstance(s, slice) and s.indices(size) == (0, size, 1)
            for s, size in zip((agents, members), lead, strict=True)
        ):
            return self
        # outer indexing: v[(agents, members)] would pair two index tensors elementwise
        state = {
            k: v[agents][:, members] if _batched(v, lead) else v
            for k, v in self.state_dict().items()
        }
        shape = (*state["train_x"].shape[:2], self.batch_shape[2])
        sub = type(self)(batch_shape=shape, **self._config).to(self.dtype)
        sub.to(self.device).load_state_dict(state)
        return sub

    # ----------------------------------------------------------- the gpytorch model
    def forward(self, x: Tensor) -> gpytorch.distributions.MultivariateNormal:
        """The prior of the GPs at normalized inputs: the gpytorch model's ``forward``.

        Zero mean, the paper's choice on normalized targets (Section 3).

        Args:
            x: normalized inputs (n, B, d, S, p).

        Returns:
            A batch (n, B, d) of MultivariateNormal over the S points.
        """
        return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))

    def kernel_matrix(self, a: Tensor, b: Tensor, diag: bool = False) -> Tensor:
        """k(a, b) of the fitted kernel, dense, differentiable in a where a requires grad.

        Through the kernel's ``forward``: gpytorch's ``__call__`` would add its lazy-tensor
        bookkeeping to every call.

        Args:
            a: normalized points (n, B, d, S, p).
            b: normalized points (n, B, d, M, p) (ignored with ``diag``).
            diag: only k(a, a)'s diagonal.

        Returns:
            (n, B, d, S, M), or (n, B, d, S) with ``diag``; detached unless a requires grad.
        """
        idx = self.covar_module.active_dims
        if idx is not None:
            a, b = a[..., idx], b[..., idx]
        with torch.set_grad_enabled(a.requires_grad):
            out = to_dense(self.covar_module.forward(a, b, diag=diag))
        return out if a.requires_grad else out.detach()

    # ----------------------------------------------------------- what each kind provides
    def set_data(self, tx: Tensor, ty: Tensor) -> None:
        """Prepare the kind for new normalized training data (inducing points, q(u)).

        Args:
            tx: normalized inputs (n, B, d, m, p).
            ty: normalized targets (n, B, d, m).
        """

    def switch_data(self, tx: Tensor, ty: Tensor) -> None:
        """Prepare the kind for new data at a switch without a refit (the base: :meth:`set_data`).

        Args:
            tx: normalized inputs (n, B, d, m, p).
            ty: normalized targets (n, B, d, m).
        """
        self.set_data(tx, ty)

    def objective(
        self, tx: Tensor, ty: Tensor, index: Tensor | None = None
    ) -> Tensor:  # pragma: no cover - interface
        """The negative objective of each GP, per valid data point.

        Args:
            tx: normalized inputs (n, B, d, m, p).
            ty: normalized targets (n, B, d, m).
            index: the GPs to evaluate (where :meth:`takes_index`), their (agent, member,
                output) indices, each (k,), as :meth:`take` takes them; None: all.

        Returns:
            (n, B, d), differentiable in :meth:`trainable`; (k,) for an ``index``.
        """
        raise NotImplementedError

    def takes_index(self, m: int) -> bool:
        """Whether :meth:`objective` evaluates a subset of the GPs (``index``).

        L-BFGS then evaluates the GPs still searching alone. The base: never.

        Args:
            m: the data width.

        Returns:
            Whether it does at width ``m``.
        """
        return False

    def take(self, t: Tensor | None, where: tuple[Tensor, ...]) -> Tensor | None:
        """The rows ``where`` of a tensor of the batch (n, B, d), or broadcast to it.

        Args:
            t: (n, B, d, ...) or broadcastable to it; None passes through.
            where: the GPs' (agent, member, output) indices, each (k,)
                (``torch.unravel_index`` of flat indices).

        Returns:
            (k, ...), differentiable in ``t``.
        """
        if t is None:
            return None
        return t.expand(*self.batch_shape, *t.shape[3:])[where]

    def on_subset(self, where: tuple[Tensor, ...], fn, *args) -> Tensor:
        """``fn(covar_module, likelihood, *args)`` for the GPs ``where`` alone.

        The kernel's and the likelihood's parameters are those of the GPs ``where`` for the
        call (:func:`torch.func.functional_call`): the objective of a subset of the GPs,
        differentiable in the full parameters.

        Args:
            where: the GPs' indices, as :meth:`take` takes them.
            fn: the objective, of the kernel, the likelihood and ``args`` (the GPs' data,
                already taken).
            args: its further arguments.

        Returns:
            What ``fn`` returns, (k,).
        """
        both = _KernelAndLikelihood(self.covar_module, self.likelihood, fn)
        params = {name: self.take(p, where) for name, p in both.named_parameters()}
        # a kernel's __call__ checks its inputs against its batch shape: (k,) for the call
        kernels = [k for k in self.covar_module.modules() if isinstance(k, gpytorch.kernels.Kernel)]
        own = [k._batch_shape for k in kernels]  # each kernel's own (a sum's: of its parts)
        try:
            for k in kernels:
                k.batch_shape = torch.Size(where[0].shape)
            return torch.func.functional_call(both, params, args)
        finally:
            for k, shape in zip(kernels, own, strict=True):
                k.batch_shape = shape

    def trainable(self) -> list[torch.nn.Parameter]:
        """The parameters a fit moves.

        Returns:
            The likelihood's and the kernel's parameters, each with the batch (n, B, d) in
            front.
        """
        return [*self.likelihood.parameters(), *self.covar_module.parameters()]

    def point_mask(self) -> Tensor | None:
        """The valid points of Z (:meth:`points`) as 0/1, for ragged data.

        Returns:
            Tensor: (n, B, d, M) of 0/1, the training data's mask here, the valid inducing points of
            the sparse kinds; None where every point is valid.
        """
        return self.training_data()[2]

    def points(self) -> Tensor:
        """The points Z of the posterior: the training inputs (here) or the inducing points.

        Returns:
            Z (n, B, d, M, p), normalized.
        """
        return self.training_data()[0]

    def _build_posterior(self, tx: Tensor, ty: Tensor) -> None:  # pragma: no cover
        """Set the posterior buffers for the normalized training data."""
        raise NotImplementedError

    @property
    def diag_jitter(self) -> float:
        """Added to k(x*, x*) in the posterior variance (SVGP's inducing jitter)."""
        return 0.0

    def inducing(self) -> Tensor | None:
        """The inducing points of the sparse kinds.

        Returns:
            (n, B, d, M, p), normalized; None for the exact GP.
        """
        return None

    def eval_group(self, m: int) -> int | None:
        """The most GPs of one evaluation of an L-BFGS round at m points.

        The GPs still running are evaluated in groups of this many
        (:func:`flockgp.gp.lbfgs.batched_lbfgs`). On the CPU, as many as
        :data:`EVAL_GROUP_BYTES` of one of the fit's matrices allow, at least one, so that a
        group's matrices stay in the caches. On a GPU, None: one evaluation a round, the
        batch the device wants.

        Args:
            m: the data width.

        Returns:
            The group size, or None.
        """
        if self.device.type != "cpu":
            return None
        size = torch.finfo(self.dtype).bits // 8
        return max(1, EVAL_GROUP_BYTES // max(1, size * self._matrix_entries(m)))

    def _matrix_entries(self, m: int) -> int:
        """Entries of one of the fit's matrices per GP: m x m (exact GP)."""
        return m * m

    # ----------------------------------------------------------- the switch
    def condition(self, X: Tensor, Y: Tensor, refit: bool = True, mask: Tensor | None = None):
        """Switch to a new training set (raw units): refit where asked, rebuild the posterior.

        Args:
            X: raw GP inputs (n, B, m, p); copied.
            Y: raw targets (n, B, m, d); copied.
            refit: refit the normalization and the hyperparameters, warm-started (always at
                the first fit); else recompute the posterior only, at the last
                hyperparameters (:meth:`switch_data`).
            mask: (n, B, m), the valid slots of ragged data sets
                (:class:`flockgp.gp.data.Variance`); every kind then equals itself on the
                valid points alone, normalization included. None: every slot valid.

        Runs outside inference mode (the loop runs inside it), so that the fit has autograd
        and the posterior is made of normal tensors. Fewer than 2 points leave the prior
        (with a RuntimeWarning).

        Raises:
            NumericalError: a hyperparameter fit that fails (a linear-algebra error, or
                non-finite hyperparameters), or a Cholesky that fails even with the largest
                jitter (:class:`flockgp.gp.linalg.GPCholeskyError`).
        """
        with torch.inference_mode(False):
            X, Y = X.to(self.dtype, copy=True), Y.to(self.dtype, copy=True)
            if mask is not None:
                mask = None if bool(mask.all()) else mask.clone()
            m = X.shape[-2]
            if m < 2:  # the prior: no data, the identity normalization
                warnings.warn(f"GP with {m} data point(s): using the prior", RuntimeWarning, 3)
                self._set_train(X[..., :0, :], Y[..., :0, :], None, normalize=False)
                self.transform.reset_()
                self._train = None
                return
            first = not self.fit_times
            refit = refit or first
            tx, ty = self._set_train(X, Y, mask, normalize=refit)
            if first:
                rel = (self.noise_std / self.transform.y.scale).square().clamp(1e-3, 0.5)
                self.likelihood.noise = rel.unsqueeze(-1)
            if refit:
                self.set_data(tx, ty)
            else:
                self.switch_data(tx, ty)
            if refit and self.fit_members:
                self._fit_shared(X, Y, mask)
            elif refit:
                opts = self.fit_options
                self._fit(tx, ty, opts.iters if first else opts.warm_iters)
            with torch.no_grad():
                self._build_posterior(tx, ty)
            self._frozen = self._loo = None

    def set_train_data(
        self, X: Tensor, Y: Tensor, mask: Tensor | None = None, normalize: bool = True
    ) -> None:
        """Condition on a training set with the current hyperparameters, fitting nothing else.

        As gpytorch's ``ExactGP.set_train_data``: only the normalization is refitted (with
        ``normalize``).

        Args:
            X: raw GP inputs (n, B, m, p); copied.
            Y: raw targets (n, B, m, d); copied.
            mask: the valid slots (n, B, m), as in :meth:`condition`; None: all.
            normalize: refit the normalization to the data first.
        """
        with torch.inference_mode(False):
            if mask is not None:
                mask = None if bool(mask.all()) else mask.clone()
            X, Y = X.to(self.dtype, copy=True), Y.to(self.dtype, copy=True)
            tx, ty = self._set_train(X, Y, mask, normalize)
            with torch.no_grad():
                self.set_data(tx, ty)
                self._build_posterior(tx, ty)
            self._frozen = self._loo = None

    def _set_train(self, X: Tensor, Y: Tensor, mask: Tensor | None, normalize: bool):
        """Store the raw training set (the normalization refitted first with ``normalize``);
        returns the normalized (tx, ty). The last posterior is freed first, so that the old
        and the new factors are never held at once."""
        if normalize:
            self.transform.fit_(X, Y, mask)
        self._clear_posterior()
        self.train_x, self.train_y, self.train_mask = X, Y, mask
        self._train = None
        tx, ty, _ = self.training_data()
        return tx, ty

    def _clear_posterior(self) -> None:
        n, B, d = self.batch_shape
        z = dict(dtype=self.dtype, device=self.device)
        self.post_weights = torch.zeros(n, B, d, 0, **z)
        self.post_factor = torch.zeros(n, B, d, 0, 0, **z)
        self.post_root = None
        self._frozen = None

    @property
    def has_posterior(self) -> bool:
        """Whether the model is conditioned on data (else it is the prior)."""
        return self.post_weights.shape[-1] > 0

    # ----------------------------------------------------------- fits
    def _fit_shared(self, X: Tensor, Y: Tensor, mask: Tensor | None = None) -> None:
        """Fit members 0..K-1 (a model of batch (n, K, d) on their data, with its own warm
        starts); member b takes the kernel and noise hyperparameters of member b mod K, in its
        own normalized units."""
        k = self.fit_members
        sub = self.select(members=slice(0, k))  # warm-started from members 0..K-1
        sub.condition(X[:, :k], Y[:, :k], refit=True, mask=None if mask is None else mask[:, :k])
        which = torch.arange(self.batch_shape[1], device=self.device) % k
        with torch.no_grad():
            for mine, theirs in (
                (self.covar_module, sub.covar_module),
                (self.likelihood, sub.likelihood),
            ):
                for a, b in zip(mine.parameters(), theirs.parameters(), strict=True):
                    a.copy_(b[:, which])
        self.fit_times.append(sub.fit_times[-1])
        self.fit_at.append(X.shape[-2])

    def _fit(self, tx: Tensor, ty: Tensor, iters: int) -> None:
        """Fit the hyperparameters, chunk by chunk of agents (:meth:`chunks`), each chunk
        warm-started from this model's parameters and written back into them."""
        m = tx.shape[-2]
        chunks = self.chunks(m)
        seed = self.seed + len(self.fit_times)
        import_optimizers(self.fit_options)  # a one-time import, not the fit's time
        start = time.perf_counter()
        try:
            for sl in chunks:
                if len(chunks) == 1:
                    self._fit_here(tx, ty, iters, seed)
                    continue
                sub = self.select(agents=sl)
                sub._fit_here(tx[sl], ty[sl], iters, seed)
                self._take(sub, sl)
        except (torch.linalg.LinAlgError, NotPSDError, NanError) as exc:
            raise NumericalError(f"GP hyperparameter fit failed at m = {m}: {exc}") from exc
        if not all(bool(torch.isfinite(p).all()) for p in self.trainable()):
            raise NumericalError(f"GP hyperparameter fit failed at m = {m}: non-finite values")
        self.fit_times.append(time.perf_counter() - start)
        self.fit_at.append(m)

    def _fit_here(self, tx: Tensor, ty: Tensor, iters: int, seed: int) -> None:
        """Fit this model's GPs, all at once."""
        self.train()
        devices = [self.device] if self.device.type == "cuda" else []
        params = self.trainable()
        shape = tuple(self.batch_shape)
        batched = all(tuple(p.shape[: len(shape)]) == shape for p in params)
        try:
            with torch.random.fork_rng(devices=devices), torch.enable_grad():
                torch.manual_seed(seed)
                subsets = batched and self.takes_index(ty.shape[-1])
                if batched:  # one objective per GP (L-BFGS runs per GP)

                    def objective(index=None):
                        if index is None:
                            return self.objective(tx, ty)
                        return self.objective(tx, ty, torch.unravel_index(index, shape))

                else:  # pragma: no cover - a kernel with parameters shared over the batch
                    objective, shape = (lambda: self.objective(tx, ty).sum()), ()
                positive = positive_flags((self.likelihood, self.covar_module), params)
                group = self.eval_group(ty.shape[-1])
                minimize(
                    params, objective, self.fit_options, iters, shape, subsets, positive, group
                )
        finally:
            self.eval()

    @torch.no_grad()
    def _take(self, sub: GPModel, agents: slice) -> None:
        """Write the parameters of the chunk model ``sub`` back into ``agents``."""
        other = dict(sub.named_parameters())
        for name, p in self.named_parameters():
            p[agents].copy_(other[name])

    def fit_bytes(self, m: int) -> int:
        """The bytes that fitting one agent's B x d GPs to m points holds at most (estimated).

        Args:
            m: the data width.

        Returns:
            The estimate, from :attr:`fit_matrices` matrices per GP.
        """
        size = torch.finfo(self.dtype).bits // 8
        per_gp = self.fit_matrices * self._matrix_entries(m) + 4 * m * (self.input_dim + 1)
        return size * per_gp * math.prod(self.batch_shape[1:])

    def chunks(self, m: int) -> list[slice]:
        """The agent ranges of the chunks in which m points are fitted.

        Args:
            m: the data width.

        Returns:
            Slices of the n agents, in order, each as many agents as :data:`FIT_CHUNK_BYTES`
            allow (:meth:`fit_bytes`), at least one.
        """
        n = self.batch_shape[0]
        per = max(1, min(n, FIT_CHUNK_BYTES // max(1, self.fit_bytes(m))))
        return [slice(i, min(i + per, n)) for i in range(0, n, per)]

    def _by_chunks(self, tx: Tensor, ty: Tensor, fn) -> tuple[Tensor, ...]:
        """The tensors ``fn(model, tx, ty)`` (each with the agents leading) of this model, or
        of each of its chunk models where the data take several chunks, written into tensors
        for all agents as they come (no second copy)."""
        chunks = self.chunks(tx.shape[-2])
        if len(chunks) == 1:
            return tuple(fn(self, tx, ty))
        out: list[Tensor] = []
        for sl in chunks:
            parts = fn(self.select(agents=sl), tx[sl], ty[sl])
            if not out:
                out = [p.new_empty((self.batch_shape[0], *p.shape[1:])) for p in parts]
            for whole, part in zip(out, parts, strict=True):
                whole[sl] = part
            del parts
        return tuple(out)

    # ----------------------------------------------------------- the posterior
    @property
    def frozen(self) -> FrozenPosterior:
        """The posterior frozen for the control loop; the prior before data.

        Detached tensors, the normalization folded in
        (:class:`flockgp.gp.posterior.FrozenPosterior`), rebuilt after each switch.
        """
        if self._frozen is None:
            cap = self.frozen_capacity
            with torch.inference_mode(False), torch.no_grad():
                if not self.has_posterior:
                    self._frozen = FrozenPosterior.prior(
                        self.covar_module, self.transform.x, self.batch_shape, self.input_dim, cap
                    )
                else:
                    z, w, factor, root, mask = pad_points(
                        self.points().detach(),
                        self.post_weights,
                        self.post_factor,
                        self.post_root,
                        self.point_mask(),
                        cap,
                    )
                    self._frozen = FrozenPosterior(
                        freeze(self.covar_module, self.transform.x, z),
                        w,
                        self.transform.y,
                        factor,
                        root,
                        self.diag_jitter,
                        mask,
                    )
        return self._frozen

    @property
    def frozen_capacity(self) -> int:
        """The width to which :attr:`frozen` pads its points; 0: none.

        Set to :meth:`point_capacity` it gives the posterior fixed shapes over a run (the
        compiled loop, :mod:`flockgp.fused`); its values are the same either way
        (:func:`flockgp.gp.posterior.pad_points`).
        """
        return self._frozen_capacity

    @frozen_capacity.setter
    def frozen_capacity(self, capacity: int) -> None:
        capacity = int(capacity)
        if capacity != self.frozen_capacity:
            self._frozen_capacity, self._frozen = capacity, None

    def point_capacity(self, budget: int) -> int:
        """The most points Z that the posterior holds with at most ``budget`` samples per GP.

        Args:
            budget: the data sets' capacity.

        Returns:
            ``budget`` here (the training inputs); the sparse kinds hold min(M, budget).
        """
        return int(budget)

    def latent(self, xn: Tensor) -> tuple[Tensor, Tensor]:
        """The posterior mean and variance of the latent function, in normalized units.

        Args:
            xn: normalized inputs (n, B, S, p); the result is differentiable in them.

        Returns:
            tuple: (mean, var), each (n, B, d, S).
        """
        d = self.batch_shape[-1]
        a = xn.unsqueeze(-3).expand(*xn.shape[:-2], d, *xn.shape[-2:])
        if not self.has_posterior:
            kss = self.kernel_matrix(a, a, diag=True)
            return torch.zeros_like(kss), kss.clamp_min(0.0)
        k = self.kernel_matrix(a, self.points().detach()).mT  # (n, B, d, M, S)
        mask = self.point_mask()
        if mask is not None:
            k = k * mask.unsqueeze(-1)
        mean = (self.post_weights.unsqueeze(-1) * k).sum(-2)
        kss = self.kernel_matrix(a, a, diag=True)
        var = latent_variance(kss, k, self.post_factor, self.post_root, self.diag_jitter)
        return mean, var

    def posterior(self, p: Tensor) -> gpytorch.distributions.MultivariateNormal:
        """The posterior of the latent force at raw GP inputs, in force units (the slow path).

        Differentiable in p; the loop evaluates :attr:`frozen` instead.

        Args:
            p: raw GP inputs (n, B, S, p).

        Returns:
            A batch (n, B, d) of MultivariateNormal over the S points with diagonal
            covariance (``.mean``, ``.variance``, ``.stddev`` of shape (n, B, d, S)).
        """
        mean, var = self.transform.outputs(*self.latent(self.transform.x(p)))
        return gpytorch.distributions.MultivariateNormal(mean, DiagLinearOperator(var))

    def data_factor(self) -> Tensor:
        """chol(K + s^2 I) of the training data: the exact GP's posterior factor.

        Computed here for the sparse kinds; masked slots are the identity's
        (:func:`flockgp.gp.linalg.masked_gram`).

        Returns:
            (n, B, d, m, m), lower triangular.
        """
        tx, _, w = self.training_data()
        noise = self.likelihood.noise.detach()  # (n, B, d, 1)
        with torch.no_grad():
            a = to_dense(self.covar_module(tx, tx))
        a = a + noise.unsqueeze(-1) * torch.eye(a.shape[-1], dtype=a.dtype, device=a.device)
        return robust_cholesky(masked_gram(a, w), jitter=self.jitter, mask=w)

    # ----------------------------------------------------------- leave-one-out
    def loo_variance(self) -> Tensor:
        """Leave-one-out posterior variance of the latent force at each stored point.

        1 / [(K + s^2 I)^-1]_jj - s^2 (Rasmussen and Williams, eq. (5.12)): the variance of
        the prediction at x_j from the other points, with the current hyperparameters (for
        the sparse kinds too: an exact-GP criterion on their kernel and noise). Computed once
        per switch: which point the others predict best is the one that the ``variance``
        data policy (:class:`flockgp.gp.data.Variance`) replaces when a data set is full.

        Returns:
            (n, B, m) for the data of the last switch, in target units squared, max over the
            d outputs; +inf at masked slots.
        """
        if self._loo is None:
            with torch.inference_mode(False), torch.no_grad():
                self._loo = self._loo_from_factor(self.data_factor())
        return self._loo

    def _loo_from_factor(self, chol: Tensor) -> Tensor:
        noise = self.likelihood.noise.detach()
        inv_diag = torch.cholesky_inverse(chol).diagonal(dim1=-2, dim2=-1)
        latent = (1.0 / inv_diag - noise) * self.transform.y.scale.square().unsqueeze(-1)
        w = self.training_data()[2]
        if w is not None:
            latent = latent.masked_fill(w == 0, torch.inf)
        return latent.amax(-2)

    # ----------------------------------------------------------- reporting
    def hyperparameters(self) -> dict[str, Tensor]:
        """The fitted hyperparameters, detached.

        Returns:
            ``noise`` in target units squared (n, B, d); ``outputscale`` likewise (a scaled
            kernel); ``lengthscale`` in input units (n, B, d, p) (a kernel with one, on every
            input); every kernel parameter in normalized units as ``kernel.<name>``; and the
            sparse kinds' ``inducing_points`` (normalized inputs, (n, B, d, M, p)).
        """
        ys2 = self.transform.y.scale.square()
        out = {"noise": self.likelihood.noise.detach().squeeze(-1) * ys2}
        k = self.covar_module
        if isinstance(k, gpytorch.kernels.ScaleKernel):
            out["outputscale"] = k.outputscale.detach() * ys2
            k = k.base_kernel
        if getattr(k, "has_lengthscale", False) and k.active_dims is None:
            ls = k.lengthscale.detach().squeeze(-2)
            out["lengthscale"] = ls * self.transform.x.scale.unsqueeze(-2)
        for name, param, constraint in self.covar_module.named_parameters_and_constraints():
            value = constraint.transform(param) if constraint is not None else param
            out["kernel." + name.replace("raw_", "")] = value.detach()
        z = self.inducing()
        if z is not None:
            out["inducing_points"] = z.detach()
        return out


def make_model(kind, kernel=rbf, **kwargs) -> GPModel:
    """The GP model of ``kind``.

    Args:
        kind: "exact", "sgpr" or "svgp" (:class:`ModelKind`).
        kernel: a kernel factory (:mod:`flockgp.gp.kernels`).
        **kwargs: the constructor's other arguments (``batch_shape`` among them).

    Returns:
        The :class:`GPModel` of that kind.

    Raises:
        ParameterError: ``model``, for an unknown kind (and the constructor's).
    """
    return GPModel.kinds[check_choice("model", kind, ModelKind)](kernel, **kwargs)
