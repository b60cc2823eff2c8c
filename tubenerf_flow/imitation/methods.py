"""The imitation methods of the paper's comparison (Sec. VI-A, "Method and baselines") and the
environments they are scored in. Cheap to import: stage modules use these names in their Params.

    bc            K expert demonstrations per round, BC on everything collected so far
    dagger        β = 1 in round 1 (the expert's demonstration), β = 0 after: the student flies,
                  the expert labels what it visits, aggregate and retrain
    dr-*          the same, under an external constant force from W_T during collection (DR)
    tn{50,100}-*  one demonstration (or DAgger rollout) per round plus tube-guided augmentation
                  of it with N_samples = 50 or 100 per step; the previous policy is updated with the
                  new data only. Any ``tn<N>-bc`` / ``tn<N>-dagger`` names the same method at another
                  N_samples (``tn10-bc`` is a cheap one): the name always says what is rendered.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

METHODS = ("bc", "dagger", "dr-bc", "dr-dagger", "tn50-bc", "tn100-bc", "tn50-dagger", "tn100-dagger")
"""Every imitation method of the paper's Table (analysis at convergence)."""

MethodName = str
"""A Params field type: one of :data:`METHODS`, or ``tn<N>-bc`` / ``tn<N>-dagger`` (check it with
:func:`parse_method`)."""

_TN = re.compile(r"tn([1-9][0-9]{0,3})-(bc|dagger)")

ENVS = ("noise", "noise+wind")
"""Target environments: sensing noise, and sensing noise plus a constant force from W_T."""

WIND_WEIGHT_FRAC = (0.10, 0.19)
"""W_T: the wind force's magnitude as fractions of the weight (paper: 10–19 %)."""


class ImitationError(ValueError):
    """A method name, a collection setting or a data set does not fit; the message names the fix."""


def check_envs(envs, owner: str, allow_empty: bool = False) -> None:
    """Raise ``ValueError`` naming ``owner`` unless ``envs`` is a subset of :data:`ENVS` (non-empty
    unless ``allow_empty``)."""
    bad = [e for e in envs if e not in ENVS]
    if bad or not (envs or allow_empty):
        raise ValueError(f"{owner} must be a {'' if allow_empty else 'non-empty '}subset of {ENVS}, got {list(envs)}")


@dataclass(frozen=True)
class Method:
    """One imitation method: who flies during collection, what robustifies it, how data accumulate."""

    name: str
    """The method's name: one of :data:`METHODS`, or ``tn<N>-bc`` / ``tn<N>-dagger``."""
    imitation: Literal["bc", "dagger"]
    """``bc``: the expert flies every new demonstration; ``dagger``: the student flies (β = 0)."""
    robustification: Literal["none", "dr", "tn"]
    """``dr``: wind from W_T during collection; ``tn``: Tube-NeRF augmentation of collected data."""
    n_samples: int = 0
    """N_samples per step the name promises (``tn<N>``); 0 for the methods without augmentation."""

    @property
    def student_flies(self) -> bool:
        """True for DAgger rounds after the first (β = 0)."""
        return self.imitation == "dagger"

    @property
    def wind(self) -> bool:
        """True when collection flies under a constant force drawn from W_T (domain randomization)."""
        return self.robustification == "dr"

    @property
    def augments(self) -> bool:
        """True when collected rollouts are augmented inside the tube (Tube-NeRF)."""
        return self.robustification == "tn"

    @property
    def aggregates(self) -> bool:
        """True when each round trains on all data so far (BC, DAgger, DR); Tube-NeRF updates the
        previous policy with the newly collected, augmented data only (paper, footnote of Sec. VI-A)."""
        return self.robustification != "tn"

    @property
    def demos_per_round(self) -> int:
        """K, the new demonstrations per round after the first (paper Sec. VI-A): 1 for Tube-NeRF,
        10 otherwise. The train stage's ``demos_per_round = 0`` means this."""
        return 1 if self.augments else 10


def parse_method(name: str) -> Method:
    """The :class:`Method` named ``name`` (``"dr-dagger"``, ``"tn50-bc"``, ``"tn10-bc"``, ...)."""
    if m := _TN.fullmatch(str(name)):
        return Method(name, m.group(2), "tn", int(m.group(1)))  # type: ignore[arg-type]
    if name not in METHODS:
        raise ImitationError(f"unknown method {name!r}; use one of {', '.join(METHODS)}, or tn<N>-bc / "
                             "tn<N>-dagger for Tube-NeRF at N_samples = N (1 <= N <= 9999)")
    prefix, _, imitation = name.rpartition("-")
    return Method(name, imitation, "dr" if prefix == "dr" else "none")  # type: ignore[arg-type]
