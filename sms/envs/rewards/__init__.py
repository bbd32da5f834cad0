"""Pure reward terms: each task's reward, failure and success as functions of raw measurements.

A task measures, after every step, a few named *reward inputs* from the physics
(distances, errors, speeds: :meth:`RewardKernel.inputs` gives their sizes) that
do not depend on the curriculum stage.  A :class:`RewardKernel` turns them and
the stage's parameters (the task's ``constraints``: kernel widths, tolerances,
thresholds, the target cadence, ...) into the named reward terms, the failure
flag and the success value.  The same kernel runs

* in the composer task, on one world's numpy arrays (shape ``(size,)``), to
  give the step's reward, termination and success, and
* in :class:`sms.curricula.RewardRelabel`, on a sampled batch of the shared
  replay buffer (torch tensors of shape ``(batch, size)``), with the parameters
  of the *current* stage, so a transition recorded in stage 1 is rewarded and
  terminated in stage 3 exactly as stage 3's environment would reward and
  terminate the same post-step state.

Kernels are written once for both array kinds: :func:`namespace` picks ``numpy``
or ``torch`` from the inputs, and only functions both share are used
(``exp``, ``sum``/``mean`` with ``axis=-1``, ``clip``, ``where``, comparisons).
One module per task holds its kernel (``reach``, ``walk``, ``manip``, ``bike``).
"""
from __future__ import annotations

import functools
import operator
from typing import Any, Mapping

import numpy as np

Inputs = Mapping[str, Any]  # name -> array (..., size): numpy for one world, torch for a batch
Params = Mapping[str, float]


def namespace(x) -> Any:
    """``torch`` if ``x`` is a torch tensor, else ``numpy``."""
    if type(x).__module__.startswith("torch"):
        import torch

        return torch
    return np


def indicator(cond, like) -> Any:
    """1.0 where ``cond`` holds, else 0.0, in the float type of ``like``."""
    xp = namespace(like)
    if xp is np:
        return np.asarray(cond, dtype=np.float64)
    return cond.to(like.dtype)


class RewardKernel:
    """The reward terms, failure and success of one task as pure functions of its reward inputs.

    Subclasses set :attr:`terms` (term names, in order) and implement
    :meth:`inputs` (name -> size of each raw measurement), :meth:`reward_terms`,
    and, where the task has them, :meth:`failed` and :meth:`success`.  Every
    method takes ``x`` (name -> array with the measurement in the last axis) and
    ``p`` (the stage's constraints) and returns arrays of ``x``'s leading shape.
    A kernel may hold constants of the compiled task (a reference table, how many
    touch zones a hand has): it is built by the task after compiling.
    """

    terms: tuple[str, ...] = ()
    #: the weight of a term that no stage names (default 1.0): a term added later weighs 0 here, so the stages
    #: (and the zoo's policies) written before it keep their rewards
    default_weights: Mapping[str, float] = {}

    def inputs(self) -> dict[str, int]:
        raise NotImplementedError

    def reward_terms(self, x: Inputs, p: Params) -> dict[str, Any]:
        raise NotImplementedError

    def failed(self, x: Inputs, p: Params):
        """Whether the state ends the episode as a failure: any of :meth:`failure_reasons`."""
        return functools.reduce(operator.or_, self.failure_reasons(x, p).values())

    def failure_reasons(self, x: Inputs, p: Params) -> dict[str, Any]:
        """The failure conditions by name (why an episode ended: a fall, tracking lost), each a boolean array
        of ``x``'s leading shape; :meth:`failed` is their union.  Default: one condition that never holds."""
        v = next(iter(x.values()))
        return {"failure": v[..., 0] != v[..., 0]}  # all False, of the leading shape (NaN-free inputs)

    def success(self, x: Inputs, p: Params):
        v = next(iter(x.values()))
        return v[..., 0] * 0.0

    def reward(self, x: Inputs, p: Params, weights: Mapping[str, float]):
        """``sum_n weights[n] * term_n``."""
        terms = self.reward_terms(x, p)
        return sum(float(weights[n]) * terms[n] for n in self.terms)


def effort(activation) -> Any:
    """Mean squared muscle activation (the ``effort`` term is minus this)."""
    return float(np.mean(np.square(activation))) if len(activation) else 0.0
