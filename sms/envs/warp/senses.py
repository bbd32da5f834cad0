"""The walker's senses on batched physics: index arrays into the warp data, composer's noise, delay and rate.

Each enabled sense of the template composer env's walker becomes a :class:`SenseReader`: the index
arrays that :func:`sms.envs.senses.indexing.element_index` computes for its observable (the same numbers
the composer backend reads through ``physics.data``), applied to ``(num_worlds, ...)`` torch views of the
warp data; the vestibular sense's world-frame parts (:class:`~sms.envs.walker.WorldFrameSensor`) are
computed from the reference frame's position and orientation as the walker computes them.

:class:`SensePipeline` gives the senses composer's observable semantics, per world, as tensor operations
(one buffer size, zero padding; what the walker configures from :class:`~sms.envs.senses.SenseOptions`):
a sense with ``update_interval`` u and ``delay`` d (control steps) is sensed at control steps 0 (the
reset), u, 2u, ..., with its Gaussian noise drawn when sensed; the observation at step k is the value
sensed at the latest such step j <= k - d, and zeros while k < d.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Mapping

import numpy as np
import torch

from sms.envs.senses import SENSES, SenseOptions

_DATA_PREFIX = {"site": "site_", "xbody": "", "body": "", "geom": "geom_", "camera": "cam_"}
_FRAME_FIELDS = {"site": ("xpos", "xmat"), "xbody": ("xpos", "xmat"), "body": ("xipos", "ximat"),
                 "geom": ("xpos", "xmat"), "camera": ("xpos", "xmat")}


def mat_to_quat(mat: torch.Tensor) -> torch.Tensor:
    """``mju_mat2Quat`` of row-major 3x3 matrices ``(..., 3, 3)``: unit quaternions ``(..., 4)`` (w, x, y, z),
    the branch of the largest component as MuJoCo picks it."""
    m = mat.reshape(*mat.shape[:-2], 9)
    m0, m1, m2, m3, m4, m5, m6, m7, m8 = m.unbind(-1)
    one = torch.ones_like(m0)

    def branch(big, a, b, c, order):
        q_big = 0.5 * torch.sqrt(torch.clamp(big, min=1e-30))
        others = [0.25 * x / q_big for x in (a, b, c)]
        parts = dict(zip(order, others))
        parts[[i for i in range(4) if i not in order][0]] = q_big
        return torch.stack([parts[i] for i in range(4)], dim=-1)

    q0 = branch(one + m0 + m4 + m8, m7 - m5, m2 - m6, m3 - m1, (1, 2, 3))
    q1 = branch(one + m0 - m4 - m8, m7 - m5, m1 + m3, m2 + m6, (0, 2, 3))
    q2 = branch(one - m0 + m4 - m8, m2 - m6, m1 + m3, m5 + m7, (0, 1, 3))
    q3 = branch(one - m0 - m4 + m8, m3 - m1, m2 + m6, m5 + m7, (0, 1, 2))
    c0 = (m0 + m4 + m8 > 0)[..., None]
    c1 = ((m0 > m4) & (m0 > m8))[..., None]
    c2 = (m4 > m8)[..., None]
    q = torch.where(c0, q0, torch.where(c1, q1, torch.where(c2, q2, q3)))
    return q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)


@dataclass
class _Part:
    """One contiguous piece of a sense: ``read(views) -> (num_worlds, size)``."""

    read: Callable[[Callable[[str], torch.Tensor]], torch.Tensor]


def _index_part(field: str, index: np.ndarray, device) -> _Part:
    idx = torch.as_tensor(np.array(index, dtype=np.int64), device=device)

    def read(view):
        a = view(field)
        return a[:, idx].reshape(a.shape[0], -1)

    return _Part(read)


def _world_frame_part(sensor, cphysics, device) -> _Part:
    """A :class:`~sms.envs.walker.WorldFrameSensor` (the world body seen from a walker frame), batched."""
    kind = sensor.type
    if sensor.ref is None:
        value = torch.as_tensor(np.asarray(sensor.read(cphysics), dtype=np.float32), device=device)
        return _Part(lambda view: value.expand(view("qpos").shape[0], -1))
    pos_field, mat_field = _FRAME_FIELDS[sensor.reftype]
    prefix = _DATA_PREFIX[sensor.reftype]
    i = int(cphysics.bind(sensor.ref).element_id)

    def read(view):
        pos = view(prefix + pos_field)[:, i].reshape(-1, 3)
        mat = view(prefix + mat_field)[:, i].reshape(-1, 3, 3)
        if kind == "framepos":
            return torch.einsum("nji,nj->ni", mat, -pos)  # mat^T (0 - pos)
        if kind == "framequat":
            return mat_to_quat(mat.transpose(-1, -2))
        axis = {"framexaxis": 0, "frameyaxis": 1, "framezaxis": 2}[kind]
        return mat[:, axis, :]  # row `axis` of mat: the world axis in the reference frame

    return _Part(read)


class SenseReader:
    """One sense of the walker read from batched views (see the module docstring)."""

    dtype = torch.float32

    def __init__(self, name: str, observable, cphysics, shape: tuple[int, ...], device):
        from sms.envs.senses.indexing import DataFeature, SensorReadings, element_index

        self.name = name
        self.shape = tuple(shape)
        if isinstance(observable, DataFeature):
            field, index = element_index(cphysics, observable.elements, observable.attribute)
            self._parts = [_index_part(field, index, device)]
        elif isinstance(observable, SensorReadings):
            self._parts = []
            for sensor in observable.sensors:
                if hasattr(sensor, "tag"):
                    self._parts.append(_index_part(*element_index(cphysics, [sensor], "sensordata"), device))
                else:
                    self._parts.append(_world_frame_part(sensor, cphysics, device))
        else:
            raise NotImplementedError(
                f"sense {name!r} ({type(observable).__name__}) is not available on env.backend=warp yet: "
                "turn it off (body.senses.<name>.enabled=false) or use env.backend=composer")

    def read(self, view) -> torch.Tensor:
        parts = [p.read(view) for p in self._parts]
        value = parts[0] if len(parts) == 1 else torch.cat(parts, dim=-1)
        return value.to(torch.float32).reshape(value.shape[0], *self.shape)


class SensePipeline:
    """Noise, delay and update interval of every sense, per world (see the module docstring)."""

    def __init__(self, readers: Mapping[str, SenseReader], options: Mapping[str, SenseOptions], num_worlds: int,
                 device, generator: torch.Generator):
        self.readers = dict(readers)
        self._gen = generator
        self._std, self._delay, self._interval = {}, {}, {}
        self._held: dict[str, torch.Tensor] = {}
        self._ring: dict[str, torch.Tensor] = {}
        for name, reader in self.readers.items():
            opt = SenseOptions.from_config(options.get(name))
            noisy = opt.noise_std > 0 and SENSES.get(name).noise is not None
            self._std[name] = float(opt.noise_std) if noisy else 0.0
            self._delay[name] = int(opt.delay)
            self._interval[name] = int(opt.update_interval)
            shape = (num_worlds, *reader.shape)
            self._held[name] = torch.zeros(shape, dtype=reader.dtype, device=device)
            if opt.delay > 0:
                self._ring[name] = torch.zeros((num_worlds, opt.delay + 1, *reader.shape), dtype=reader.dtype,
                                               device=device)

    def _sense(self, name: str, view) -> torch.Tensor:
        value = self.readers[name].read(view)
        std = self._std[name]
        if std > 0 and value.dtype == torch.uint8:  # images: sms.envs.senses.image_noise
            from sms.envs.warp.vision import image_noise

            return image_noise(value, std, self._gen)
        if std > 0:
            value = value + std * torch.randn(value.shape, generator=self._gen, device=value.device)
        return value

    def observe(self, view, steps: torch.Tensor, worlds: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """The senses after the control step that brought each world's step count to ``steps`` (0: a reset).

        ``worlds``: a boolean mask of the worlds this call is about (a partial reset); the others' buffers
        are left as they are and their rows of the result are meaningless (the caller keeps its own).
        """
        out = {}
        every = worlds if worlds is not None else torch.ones_like(steps, dtype=torch.bool)
        # (masks through torch.where, not boolean indexing: no host round trip on a GPU)
        for name in self.readers:
            u, d = self._interval[name], self._delay[name]
            update = every & (steps % u == 0) if u > 1 else every
            value = self._sense(name, view)
            held = self._held[name]
            shape = (-1, *([1] * (held.dim() - 1)))
            held.copy_(torch.where(update.reshape(shape), value.to(held.dtype), held))
            if d == 0:
                out[name] = held.clone()
                continue
            ring = self._ring[name]
            rows = torch.arange(ring.shape[0], device=ring.device)
            fresh = (every & (steps == 0)).reshape(-1, *([1] * (ring.dim() - 1)))
            ring.copy_(torch.where(fresh, torch.zeros_like(ring), ring))
            slot = (steps % (d + 1)).long()
            ring[rows, slot] = torch.where(every.reshape(shape), held, ring[rows, slot])
            past = ring[rows, ((steps - d) % (d + 1)).long()]
            out[name] = torch.where((steps >= d).reshape(shape), past, torch.zeros_like(past))
        return out
