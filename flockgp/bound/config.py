"""Settings of the guarantee of Theorem 1 (the ``bound`` config group, conf/bound/default.yaml).

:class:`BoundConfig` is what :func:`flockgp.bound.report` takes: which rules give beta of
Lemma 1, the probability epsilon, the RKHS-norm bound, the noise bound R, the compact set Omega
and the numerics of gamma (candidate set) and of max over Omega (multi-start ascent).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

from flockgp.errors import ParameterError, check_choice, check_count, check_positive, check_seed
from flockgp.gp.fit import MAX_ITERS

__all__ = ["MAX_POINTS", "BetaRule", "BoundConfig", "Hull"]

#: the most candidate, start or random points of the guarantee: each holds a row of every
#: GP's kernel evaluations, so that far more take the machine's memory (a larger value is
#: refused, not run)
MAX_POINTS = 100_000


class BetaRule(str, Enum):
    """The rule that turns gamma (or the data's log-determinant) into beta (:mod:`.beta`)."""

    srinivas = "srinivas"  # the paper's Lemma 1, eq. (11): 300 gamma ln^3
    chowdhury = "chowdhury"  # Chowdhury and Gopalan (2017), Theorem 2
    fiedler = "fiedler"  # Fiedler, Scherer and Trimpe (AAAI 2021), Theorem 1 (a posteriori)


class Hull(str, Enum):
    """Which records span the default Omega: from the last data switch on, or the whole run.

    ``late``: the time span of the ultimate bound, t >= T of Assumption 2; ``all``: every
    record.
    """

    late = "late"
    all = "all"


@dataclass
class BoundConfig:
    """How to compute the guarantee of Theorem 1 after a learning run.

    Attributes:
        beta: the rules of beta to evaluate (:class:`BetaRule`), each at most once and giving
            its own b.
        epsilon: the probability of Lemma 1 and Theorem 1, in (0, 1); every one of the d n GPs
            of a flock fails with (1 - epsilon)/(d n) (the union bound,
            :func:`flockgp.bound.beta.per_gp_delta`).
        rkhs_norm: a bound B on the RKHS norm of every rho_j (of the normalized target in the
            fitted kernel's RKHS; the same number in raw units, see :mod:`.beta`), or None:
            estimated from the fitted GP (a heuristic, :func:`flockgp.bound.beta.rkhs_estimate`).
        rkhs_scale: the safety factor on that estimate.
        noise_bound: R, the sub-Gaussian constant of the measurement noise in target units, or
            None: the learner's ``noise_std`` (Gaussian noise of std s is s-sub-Gaussian).
        omega: the box Omega of every agent's GP input, [[lo_1..lo_p], [hi_1..hi_p]] in input
            units, or None: the hull of each agent's recorded GP inputs (see ``hull``), each
            side padded by ``pad`` times its width.
        hull: the records that span the default Omega (:class:`Hull`).
        pad: the padding fraction of the default Omega (>= 0).
        candidates: points drawn uniformly from Omega (seeded) for gamma's greedy algorithm and
            for the starts of the ascent.
        starts: starts of the gradient ascent of Delta_bar over Omega, per agent.
        ascent_steps: Adam steps of each start.
        lr: Adam's step, in units of the box's width.
        certify_rtol: the relative gap at which the branch and bound that certifies max over
            Omega of Delta_bar stops (:func:`flockgp.bound.certify.certify_delta_bar`).
        random_points: points of Omega where the coverage of Lemma 1 is checked off the
            trajectory (only where the force is a function of the GP input alone).
        seed: of the candidate set and the random points.
        max_gps: the most GPs (n B d) the guarantee is computed for: its cost grows with the
            GPs (docs/guarantee.md), so a larger run skips it, says so in metrics.json
            and needs ``bound.max_gps`` raised to get it.

    Raises:
        ParameterError: naming the field at fault (an unknown rule, epsilon outside (0, 1),
            a bound that is not positive, a pad < 0, a count that is not a positive integer,
            a seed that is not an integer, or an omega that is not [[lo...], [hi...]] with
            finite lo < hi).
    """

    beta: list[str] = field(default_factory=lambda: [r.value for r in BetaRule])
    epsilon: float = 0.95
    rkhs_norm: float | None = None
    rkhs_scale: float = 2.0
    noise_bound: float | None = None
    omega: list | None = None
    hull: Hull = Hull.late
    pad: float = 0.1
    candidates: int = 512
    starts: int = 8
    ascent_steps: int = 100
    lr: float = 0.02
    certify_rtol: float = 1e-3
    random_points: int = 256
    seed: int = 0
    max_gps: int = 768

    def __post_init__(self):
        if isinstance(self.beta, str):
            self.beta = [self.beta]
        if not self.beta:
            raise ParameterError("beta", self.beta, "needs at least one rule")
        self.beta = [check_choice("beta", r, BetaRule).value for r in self.beta]
        twice = sorted({r for r in self.beta if self.beta.count(r) > 1})
        if twice:  # one b per rule, named by it: a second would overwrite the first
            raise ParameterError("beta", self.beta, f"lists {twice[0]!r} twice")
        eps = check_positive("epsilon", self.epsilon)
        if not eps < 1.0:
            raise ParameterError("epsilon", self.epsilon, "must lie in (0, 1)")
        if self.rkhs_norm is not None:
            self.rkhs_norm = check_positive("rkhs_norm", self.rkhs_norm)
        self.rkhs_scale = check_positive("rkhs_scale", self.rkhs_scale)
        if self.noise_bound is not None:
            self.noise_bound = check_positive("noise_bound", self.noise_bound)
        self.hull = check_choice("hull", self.hull, Hull)
        if isinstance(self.pad, bool) or not (
            isinstance(self.pad, int | float) and 0 <= self.pad < math.inf
        ):
            raise ParameterError("pad", self.pad, "must be a finite number >= 0")
        self.max_gps = check_count("max_gps", self.max_gps)
        self.candidates = check_count("candidates", self.candidates, most=MAX_POINTS)
        self.starts = check_count("starts", self.starts, most=MAX_POINTS)
        self.ascent_steps = check_count("ascent_steps", self.ascent_steps, most=MAX_ITERS)
        self.lr = check_positive("lr", self.lr)
        self.certify_rtol = check_positive("certify_rtol", self.certify_rtol)
        self.random_points = check_count("random_points", self.random_points, most=MAX_POINTS)
        self.seed = check_seed("seed", self.seed)
        if self.omega is not None:
            self.omega = _box(self.omega)

    @property
    def rules(self) -> list[BetaRule]:
        """The rules of ``beta`` as :class:`BetaRule` members, in order."""
        return [BetaRule(r) for r in self.beta]

    def check_input_dim(self, p: int) -> BoundConfig:
        """Refuse an ``omega`` whose columns are not the p GP inputs (call it before a run).

        Args:
            p: the number of GP input columns (:func:`flockgp.gp.features.input_dim`).

        Returns:
            self.

        Raises:
            ParameterError: ``omega``, for a box of another width than p.
        """
        if self.omega is not None and len(self.omega[0]) != p:
            raise ParameterError("omega", self.omega, f"needs {p} columns, the GP inputs")
        return self


def _box(omega) -> list[list[float]]:
    """[[lo...], [hi...]] as floats, lo < hi and finite, else ParameterError naming omega."""
    why = "must be [[lo_1, ..., lo_p], [hi_1, ..., hi_p]]"
    try:
        lo, hi = ([float(x) for x in row] for row in omega)
    except (TypeError, ValueError):
        raise ParameterError("omega", omega, why) from None
    finite = all(math.isfinite(x) for x in (*lo, *hi))
    ok = len(lo) == len(hi) > 0 and finite and all(a < b for a, b in zip(lo, hi, strict=True))
    if not ok:
        raise ParameterError("omega", omega, "needs finite lo < hi in every column")
    return [lo, hi]
