"""Foveation: a Gaussian blur whose strength grows with the distance from the image centre.

The paper pre-processes each eye's 224x224 image "by a distance-dependent
Gaussian filter to simulate foveal visual sensing with peripheral blurring"
(SMS-Human, Vision-guided object manipulation; Fig. 1a,b).  Here the blur
width ``sigma`` (pixels) is zero inside the fovea and grows with the visual
eccentricity ``e`` (degrees from the line of sight, computed from the camera's
field of view) up to ``max_sigma`` at the image corners::

    sigma(e) = max_sigma * clip((e - fovea_radius) / (e_corner - fovea_radius), 0, 1) ** exponent

Fast form: a stack of ``levels`` images blurred with evenly spaced sigmas
``0, max_sigma/(levels-1), ..., max_sigma`` (each level blurs the previous one
by the missing sigma, ``sqrt(s_k^2 - s_{k-1}^2)``, with OpenCV's separable
``GaussianBlur``), blended per pixel by a precomputed eccentricity mask: the
two levels whose sigmas bracket ``sigma(e)`` are mixed linearly.

    fov = Foveation(FoveationConfig(max_sigma=6.0), height=224, width=224, fovy=80.0)
    blurred = fov(image)          # uint8 (..., H, W, 3) -> uint8, same shape
    fov.sigma_map                 # (H, W) target sigma of every pixel
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from sms.registry import UnknownOptionError

__all__ = ["Foveation", "FoveationConfig"]


@dataclass(frozen=True)
class FoveationConfig:
    """Parameters of the eccentricity-dependent blur (YAML: ``body.senses.vision_left.foveation``).

    ``fovea_radius``: eccentricity (deg) inside which the image stays sharp; the
    human fovea spans about 5 deg of visual angle (radius ~2.5 deg), the
    parafovea reaches ~5 deg radius (Wandell 1995, Foundations of Vision, ch. 3).
    ``max_sigma``: blur std (pixels) at the image corners.  ``levels``: blurred
    copies blended (>= 2; more levels = closer to a per-pixel blur, slower).
    ``exponent``: shape of the growth (1 = linear in eccentricity, as acuity
    falls roughly linearly with eccentricity).
    """

    fovea_radius: float = 5.0  # deg of eccentricity kept sharp
    max_sigma: float = 6.0  # Gaussian std in pixels at the image corners
    levels: int = 5  # blur levels of the stack (>= 2)
    exponent: float = 1.0  # sigma grows as ((e - fovea) / (e_corner - fovea)) ** exponent

    def __post_init__(self):
        if not self.fovea_radius >= 0:
            raise ValueError(f"foveation fovea_radius must be >= 0 deg, got {self.fovea_radius}")
        if not self.max_sigma >= 0:
            raise ValueError(f"foveation max_sigma must be >= 0 pixels, got {self.max_sigma}")
        if int(self.levels) != self.levels or self.levels < 2:
            raise ValueError(f"foveation levels is a whole number >= 2, got {self.levels}")
        if not self.exponent > 0:
            raise ValueError(f"foveation exponent must be > 0, got {self.exponent}")

    @classmethod
    def from_config(cls, config: "FoveationConfig | Mapping[str, Any] | None") -> "FoveationConfig":
        """Parameters from a mapping (a Hydra node); unknown keys are an error naming the valid ones."""
        if config is None:
            return cls()
        if isinstance(config, cls):
            return config
        if not isinstance(config, Mapping):
            raise UnknownOptionError(
                f"foveation options must be a mapping, true or false, got {config!r}; valid keys: "
                + ", ".join(f.name for f in dataclasses.fields(cls))
            )
        fields = [f.name for f in dataclasses.fields(cls)]
        unknown = set(config) - set(fields)
        if unknown:
            raise UnknownOptionError(f"unknown foveation option(s) {sorted(unknown)}; valid choices: {', '.join(fields)}")
        return cls(**dict(config))


def eccentricity_map(height: int, width: int, fovy: float) -> np.ndarray:
    """Visual eccentricity (deg) of every pixel centre of a pinhole camera with vertical field of view ``fovy``."""
    if not 0 < fovy < 180:
        raise ValueError(f"fovy must lie in (0, 180) degrees, got {fovy}")
    focal = 0.5 * height / math.tan(math.radians(fovy) / 2)  # pixels
    y = np.arange(height, dtype=np.float64) + 0.5 - height / 2
    x = np.arange(width, dtype=np.float64) + 0.5 - width / 2
    radius = np.hypot(y[:, None], x[None, :])
    return np.degrees(np.arctan(radius / focal))


class Foveation:
    """The blur of one eye's images: precomputes the level sigmas and per-pixel blend weights."""

    def __init__(self, config: FoveationConfig | Mapping[str, Any] | None = None, *, height: int = 224,
                 width: int = 224, fovy: float = 80.0):
        self.config = FoveationConfig.from_config(config)
        self.height, self.width = int(height), int(width)
        cfg = self.config
        ecc = eccentricity_map(self.height, self.width, fovy)
        corner = float(ecc.max())
        span = max(corner - cfg.fovea_radius, 1e-9)
        ramp = np.clip((ecc - cfg.fovea_radius) / span, 0.0, 1.0) ** cfg.exponent
        self.sigma_map = (cfg.max_sigma * ramp).astype(np.float32)  # (H, W) target sigma per pixel
        self.sigmas = np.linspace(0.0, cfg.max_sigma, int(cfg.levels))  # sigma of each level
        # Incremental blur between consecutive levels: Gaussians compose by adding variances.
        self._steps = [math.sqrt(max(b * b - a * a, 0.0)) for a, b in zip(self.sigmas, self.sigmas[1:])]
        # Blend weights: pixel with sigma s between levels k and k+1 mixes them linearly.
        if cfg.max_sigma > 0:
            pos = self.sigma_map / cfg.max_sigma * (cfg.levels - 1)  # fractional level index
        else:
            pos = np.zeros_like(self.sigma_map)
        lower = np.minimum(np.floor(pos).astype(np.int64), cfg.levels - 2)
        frac = (pos - lower).astype(np.float32)
        weights = np.zeros((int(cfg.levels), self.height, self.width), dtype=np.float32)
        rows, cols = np.indices(pos.shape)
        weights[lower, rows, cols] = 1.0 - frac
        weights[lower + 1, rows, cols] += frac
        # Only the levels that some pixel uses are computed (a large fovea may leave the top ones unused).
        used = np.flatnonzero(weights.reshape(cfg.levels, -1).max(axis=1) > 0)
        self._top = int(used.max()) if used.size else 0
        self._weights = weights[: self._top + 1, :, :, None]  # (levels, H, W, 1) broadcast over channels

    @property
    def levels(self) -> int:
        return int(self.config.levels)

    @property
    def level_steps(self) -> list[float]:
        """The Gaussian sigma (pixels) that blurs each used level into the next (``len = used levels - 1``)."""
        return list(self._steps[: self._top])

    @property
    def blend_weights(self) -> np.ndarray:
        """``(used levels, H, W)``: each level's per-pixel weight in the blend (they sum to 1 per pixel)."""
        return self._weights[..., 0].copy()

    def pyramid(self, image: np.ndarray) -> list[np.ndarray]:
        """The blur stack of one (H, W, C) image: level 0 is the image itself (float32)."""
        import cv2

        levels = [np.asarray(image, dtype=np.float32)]
        for step in self._steps[: self._top]:
            levels.append(cv2.GaussianBlur(levels[-1], (0, 0), sigmaX=step, sigmaY=step,
                                           borderType=cv2.BORDER_REFLECT_101))
        return levels

    def __call__(self, image: np.ndarray) -> np.ndarray:
        """Foveate ``image`` (uint8 or float, shape (..., H, W, C)); returns the same dtype and shape."""
        image = np.asarray(image)
        if image.shape[-3:-1] != (self.height, self.width):
            raise ValueError(f"foveation was set up for {self.height}x{self.width} images, got shape {image.shape}")
        if image.ndim > 3:
            flat = image.reshape(-1, *image.shape[-3:])
            return np.stack([self(im) for im in flat]).reshape(image.shape)
        if self._top == 0:
            return image.copy()
        levels = self.pyramid(image)
        out = levels[0] * self._weights[0]
        for level, weight in zip(levels[1:], self._weights[1:]):
            out += level * weight
        if image.dtype == np.uint8:
            return np.clip(np.rint(out), 0, 255).astype(np.uint8)
        return out.astype(image.dtype, copy=False)

    def __repr__(self) -> str:
        c = self.config
        return (f"Foveation({self.height}x{self.width}, fovea {c.fovea_radius} deg, max sigma {c.max_sigma} px, "
                f"{c.levels} levels)")


# --------------------------------------------------------------------------- eye camera observable


def _eye_scene_option():
    import mujoco
    from dm_control.mujoco import wrapper

    option = wrapper.MjvOption()
    option.flags[mujoco.mjtVisFlag.mjVIS_TENDON] = False  # the muscles are not seen from the eyes
    return option


#: rendering features the eyes do without: they cost time and the CNN does not need them
EYE_RENDER_FLAGS = {"shadow": False, "reflection": False, "skybox": False}


def _camera_observable_base():
    from dm_control.composer.observation import observable

    return observable.MJCFCamera


class FoveatedCamera(_camera_observable_base()):
    """A composer camera observable that renders cheaply and foveates what it sees.

    Shadows, reflections, the skybox and tendon drawing are off for this camera;
    offscreen multisampling is off for the whole model (``visual.quality.offsamples = 0``
    on the entity's MJCF, which PyMJCF merges into the arena's model).  One
    ``Camera`` (and its ``MjvScene``) is kept per physics instead of one per frame.
    ``foveation``: ``None`` (default :class:`FoveationConfig`), ``False`` (raw image)
    or a config.  The blur is applied to the rendered image before the
    observable's corruptor (noise), i.e. noise is added on the retina.
    """

    def __init__(self, camera, mjcf_root=None, *, height: int = 224, width: int = 224,
                 foveation: "FoveationConfig | Mapping[str, Any] | bool | None" = None, **kwargs):
        kwargs.setdefault("scene_option", _eye_scene_option())
        kwargs.setdefault("render_flag_overrides", dict(EYE_RENDER_FLAGS))
        super().__init__(camera, height=height, width=width, **kwargs)
        if mjcf_root is not None:
            mjcf_root.visual.quality.offsamples = 0
        self._fovy = float(camera.fovy) if camera.fovy is not None else 45.0  # MuJoCo's default fovy
        self.foveation = foveation

    @property
    def camera(self):
        """The camera (mjcf element) this eye renders."""
        return self._mjcf_element

    @property
    def foveation(self) -> Foveation | None:
        return self._foveation

    @foveation.setter
    def foveation(self, value) -> None:
        if value is False:
            self._foveation = None
        elif isinstance(value, Foveation):
            self._foveation = value
        else:
            self._foveation = Foveation(None if value is True else value, height=self.height, width=self.width,
                                        fovy=self._fovy)

    def _renderer(self, physics):
        """A persistent ``Camera`` for ``physics``: ``physics.render`` builds a new one (and a new
        ``MjvScene``) per call, which for the full body costs ~3x the rendering itself."""
        from dm_control.mujoco.engine import Camera

        # Kept on the physics itself (composer hands observables a weak proxy of it): the camera lives
        # and dies with the physics it renders, and a recompiled physics gets new cameras.
        cameras = getattr(physics, "_sms_eye_cameras", None)
        if cameras is None:
            cameras = {}
            physics._sms_eye_cameras = cameras
        key = (self._mjcf_element.full_identifier, self.height, self.width)
        if key not in cameras:
            cameras[key] = Camera(physics, height=self.height, width=self.width, camera_id=key[0])
        return cameras[key]

    def _callable(self, physics):
        if self._depth or self._segmentation:
            render = super()._callable(physics)
        else:
            camera = self._renderer(physics)
            options, flags = self._scene_option, self._render_flag_overrides

            def render():
                # a copy: the camera's pixel buffer is overwritten by its next render
                return np.ascontiguousarray(camera.render(scene_option=options, render_flag_overrides=flags))
        foveation = self._foveation
        if foveation is None:
            return render
        return lambda: foveation(render())
