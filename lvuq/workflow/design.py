"""The samples of a study: how many per role, and their input values.

The sweep layer draws the unit-cube points of each role
(:func:`lvuq.sweep.samples.unit_points`, nested, deterministic); here they are
counted from the design (:func:`lvuq.uq.pce.collocation_count` through
:meth:`lvuq.workflow.study.DesignSpec.n_collocation`) and mapped to input
values by the inverse CDFs of the inputs (:func:`lvuq.uq.distributions.to_inputs`);
collocation points with ``[design] spread`` > 1 are first widened
(:func:`lvuq.uq.distributions.widen`).
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

from lvuq.sweep.samples import ROLES, DesignRows, unit_points
from lvuq.uq.distributions import to_inputs, widen

__all__ = ["StudyDesign", "design_rows", "role_counts", "role_points"]


def role_counts(study) -> dict[str, int]:
    """Number of samples of each role that the study's design asks for."""
    return {"collocation": study.n_collocation, "validation": study.design.validation,
            "qmc": study.design.qmc}


def role_points(study, role: str, start: int, stop: int) -> np.ndarray:
    """Input values of samples ``start..stop-1`` of one role, shape (n, d)."""
    des = study.design
    u = unit_points(des.rule, len(study.inputs), ROLES.index(role), start, stop, des.seed, des.scramble)
    if role == "collocation":  # validation and QMC samples estimate errors and statistics: never widened
        u = widen(u, study.inputs, des.spread)
    return to_inputs(u, study.inputs)


def design_rows(study, have: Mapping[str, int] | None = None,
                counts: Mapping[str, int] | None = None) -> DesignRows:
    """The samples to append to a design that already has ``have[role]`` samples of each role.

    Roles are appended in the order collocation, validation, qmc; with
    ``have=None`` this is the whole design of a new study. ``counts`` (role ->
    wanted) defaults to :func:`role_counts`.
    """
    have = dict(have or {})
    counts = dict(counts or role_counts(study))
    xs, roles, idx = [], [], []
    for code, role in enumerate(ROLES):
        start, want = int(have.get(role, 0)), int(counts.get(role, 0))
        if want > start:
            xs.append(role_points(study, role, start, want))
            roles.append(np.full(want - start, code, dtype=np.int8))
            idx.append(np.arange(start, want, dtype=np.int64))
    d = len(study.inputs)
    if not xs:
        return DesignRows(np.empty((0, d)), np.empty(0, np.int8), np.empty(0, np.int64))
    return DesignRows(np.concatenate(xs), np.concatenate(roles), np.concatenate(idx))


class StudyDesign:
    """The design a store prepares (:func:`lvuq.sweep.prepare.prepare_study`): counts and rows.

    ``counts`` may be given explicitly (an adaptive design grows the
    collocation count batch by batch); by default the study's design decides.
    """

    def __init__(self, study, counts: Mapping[str, int] | None = None):
        self.study = study
        self.counts = dict(counts or role_counts(study))

    def rows(self, have: Mapping[str, int] | None) -> DesignRows:
        """Rows to append to a design that has ``have`` samples per role (all rows for None)."""
        if have is None:
            return design_rows(self.study, None, self.counts)
        return design_rows(self.study, have, self.counts)
