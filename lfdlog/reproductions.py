"""The reproductions an evaluation scored, recomputed from the fit it names.

``PolicyEvaluated`` stores only a digest of the reproduced trajectories (G, T, D); the
viewer and the rosbag2 export recompute them from the fit event (``ModelFitted`` or a
ProMP's ``PrimitiveFitted``) with the header's reproduction settings (``reproduce``) and check that they are the ones scored
(``reproductions_agree``).
"""

from __future__ import annotations

import numpy as np

from learner.assessment import reproduce_grid
from learner.settings import LearnerSettings
from learner.task import TaskSpec

from .codec import trajectories_digest
from .errors import CorruptEventError
from .events import ModelFitted, PolicyEvaluated, PrimitiveFitted
from .mapping import policy
from .tolerance import Tolerance


def reproduce(task: TaskSpec, learner: LearnerSettings, model: ModelFitted | PrimitiveFitted) -> np.ndarray:
    """The mean reproduction (G, T, D) from every grid situation of ``task`` (m), on the
    task's time base, as the session computed it under ``learner``'s settings;
    ``CorruptEventError`` for a stored fit that is no model, or not one of this task (its
    dimensions or frames are not the task's: a forged file)."""
    fitted = policy(model)
    try:
        return reproduce_grid(fitted, task, learner)
    except ValueError as exc:
        raise CorruptEventError(f"the fit at seq {model.seq} does not fit the session's task: {exc}") from None


def reproductions_agree(task: TaskSpec, mean: np.ndarray, event: PolicyEvaluated, tol: Tolerance = Tolerance()) -> bool:
    """Whether recomputed reproductions (G, T, D) are those ``event`` scored. Their
    digest matches only under bit-identical arithmetic (the same CPU and BLAS kernel);
    elsewhere they must decide the same (``lfdlog.audit``): each distance from the end
    point to the goal within the audit's tolerance, the same counts outside the workspace."""
    if trajectories_digest(mean) == event.trajectories_sha256:
        return True
    _, goals = task.situations()
    if mean.shape[0] != len(event.d_goal) or mean.shape[0] != goals.shape[0]:
        return False
    d_goal = np.linalg.norm(mean[:, -1, :] - goals, axis=1)
    outside = np.sum(~task.workspace.contains(mean), axis=1)
    return (all(abs(a - b) <= tol.bound(a, b) for a, b in zip(d_goal.tolist(), event.d_goal))
            and outside.tolist() == list(event.n_outside))
