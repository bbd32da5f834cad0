"""The eyes on batched physics: MuJoCo Warp's ray-traced renderer, foveation as a torch operation.

:class:`BatchedEyes` renders the walker's eye cameras (``vision_left`` / ``vision_right``, whichever the
task enables) of every world with mujoco_warp's renderer (``create_render_context``, then per frame
``refit_bvh``, ``render``, ``get_rgb``), at the composer eye's resolution and the camera's own field of
view, without shadows or skybox as the composer eyes render, and foveates the images on the same
device with :class:`TorchFoveation`, the blur stack and blend of
:class:`~sms.envs.senses.foveation.Foveation` as batched convolutions.  Images are ``uint8``
``(num_worlds, H, W, 3)``, the composer backend's observation.

The renderer is a ray tracer, not MuJoCo's OpenGL: geometry and camera agree, lighting and shading
differ (measured on manip's first frame: structural similarity 0.84, mean absolute difference 27 of
255 against the composer eye; ``tests/test_warp.py``).  It renders every world and eye at each call
(mujoco_warp issue #1373): one render a control step serves both eyes.
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

#: renderer options of the eyes (see the module docstring): closest to the composer eyes' OpenGL image
RENDER_OPTIONS = dict(use_shadows=False, render_skybox=False, use_ambient_lighting=False, render_depth=False,
                      render_rgb=True)


def _gaussian_kernel(sigma: float) -> np.ndarray:
    """OpenCV's ``getGaussianKernel`` for float images: ``ksize = round(8 sigma + 1) | 1``, normalised."""
    size = int(round(sigma * 4 * 2 + 1)) | 1
    x = np.arange(size) - (size - 1) / 2
    k = np.exp(-(x * x) / (2 * sigma * sigma))
    return k / k.sum()


class TorchFoveation:
    """:class:`~sms.envs.senses.foveation.Foveation` of ``(N, H, W, 3)`` uint8 images as torch operations:
    each level blurs the previous by its step (separable Gaussians, OpenCV's kernel, reflect-101 borders),
    the levels are blended by the same per-pixel weights, rounded and clipped to uint8."""

    def __init__(self, foveation, device):
        self.kernels = [torch.as_tensor(_gaussian_kernel(s), dtype=torch.float32, device=device)
                        for s in foveation.level_steps]
        self.weights = torch.as_tensor(foveation.blend_weights, dtype=torch.float32, device=device)

    def _blur(self, x: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        """``x``: ``(B, C, H, W)``; the separable blur by kernel ``k``."""
        r = (k.numel() - 1) // 2
        c = x.shape[1]
        kx = k.view(1, 1, 1, -1).expand(c, 1, 1, -1)
        ky = k.view(1, 1, -1, 1).expand(c, 1, -1, 1)
        x = F.conv2d(F.pad(x, (r, r, 0, 0), mode="reflect"), kx, groups=c)
        return F.conv2d(F.pad(x, (0, 0, r, r), mode="reflect"), ky, groups=c)

    def __call__(self, images: torch.Tensor) -> torch.Tensor:
        if not self.kernels:
            return images.clone()
        level = images.permute(0, 3, 1, 2).to(torch.float32)
        out = level * self.weights[0]
        for k, w in zip(self.kernels, self.weights[1:]):
            level = self._blur(level, k)
            out = out + level * w
        return torch.clamp(torch.round(out), 0, 255).to(torch.uint8).permute(0, 2, 3, 1).contiguous()


class BatchedEyes:
    """The enabled eye cameras of every world (see the module docstring).

    ``cameras``: sense name -> the composer eye observable (a :class:`~sms.envs.senses.foveation.FoveatedCamera`:
    its camera element, resolution and foveation).  :meth:`image` renders once per :meth:`invalidate`.
    """

    #: worlds converted to uint8 and foveated at a time: the float temporaries of both (a float32 copy of the
    #: images and the blur levels, ~10 floats a pixel) stay those of this many worlds (at 4,096 worlds and
    #: 224x224 the whole batch at once would hold 10-15 GB of them); per image, so the result does not depend on it
    chunk_worlds = 256

    def __init__(self, physics, cphysics, cameras: dict, device):
        wp, mjw = physics._wp, physics._mjw
        self._wp, self._mjw, self.physics = wp, mjw, physics
        self.names = list(cameras)
        ids = [int(cphysics.bind(obs.camera).element_id) for obs in cameras.values()]
        sizes = {(int(obs.height), int(obs.width)) for obs in cameras.values()}
        if len(sizes) != 1:
            raise ValueError(f"the eyes of env.backend=warp render at one resolution, got {sorted(sizes)}")
        self.height, self.width = sizes.pop()
        n = physics.num_worlds
        with physics._scope():
            self.context = mjw.create_render_context(physics.mjmodel, nworld=n, cam_res=(self.width, self.height),
                                                     cam_active=ids, **RENDER_OPTIONS)
            self._rgb = [wp.zeros((n, self.height, self.width), dtype=wp.vec3) for _ in ids]
        self._fovea = {name: (TorchFoveation(obs.foveation, device) if obs.foveation is not None else None)
                       for name, obs in cameras.items()}
        self._images: dict[str, torch.Tensor] | None = None

    def invalidate(self) -> None:
        """The physics moved: the next :meth:`image` renders again."""
        self._images = None

    def trace(self) -> None:
        """Ray-trace every world's eyes into the renderer's float buffers (no conversion, no foveation)."""
        mjw, p = self._mjw, self.physics
        with p._scope():
            mjw.refit_bvh(p.model, p.data, self.context)
            mjw.render(p.model, p.data, self.context)
            for i, out in enumerate(self._rgb):
                mjw.get_rgb(self.context, i, out)

    def _render(self) -> dict[str, torch.Tensor]:
        p = self.physics
        self.trace()
        images = {}
        step = max(1, int(self.chunk_worlds))
        for name, out in zip(self.names, self._rgb):
            rgb = self._wp.to_torch(out)  # (N, H, W, 3) in [0, 1], the renderer's float buffer
            fovea = self._fovea[name]
            img = torch.empty(rgb.shape, dtype=torch.uint8, device=rgb.device)
            with p._scope():  # (on a GPU: after the render on the physics' stream)
                for i in range(0, rgb.shape[0], step):
                    part = torch.clamp(torch.round(rgb[i:i + step] * 255.0), 0, 255).to(torch.uint8)
                    img[i:i + step] = fovea(part) if fovea is not None else part
            images[name] = img
        return images

    def image(self, name: str) -> torch.Tensor:
        if self._images is None:
            self._images = self._render()
        return self._images[name]


class EyeReader:
    """A :class:`~sms.envs.warp.senses.SenseReader`-like reader of one eye's images."""

    dtype = torch.uint8

    def __init__(self, name: str, eyes: BatchedEyes):
        self.name, self.eyes = name, eyes
        self.shape = (eyes.height, eyes.width, 3)

    def read(self, view) -> torch.Tensor:
        return self.eyes.image(self.name)


def image_noise(value: torch.Tensor, std: float, generator: torch.Generator) -> torch.Tensor:
    """:func:`sms.envs.senses.image_noise` on a batch: Gaussian noise on the intensities, rounded, clipped."""
    noisy = value.to(torch.float32) + std * torch.randn(value.shape, generator=generator, device=value.device)
    return torch.clamp(torch.round(noisy), 0, 255).to(torch.uint8)
