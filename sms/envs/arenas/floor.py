"""A flat floor for the walker: a checkered plane, a skybox and a light; no obstacles."""
from __future__ import annotations

from dm_control import composer


class FloorArena(composer.Arena):
    """A flat floor.

    composer's base arena turns on an elliptic friction cone, noslip iterations
    and a mass/inertia floor for every body; the bodies here were tuned with
    MuJoCo's defaults, so this arena restores them and the body's physics is the
    same in the arena as on its own (the task chooses the timesteps).
    """

    def _build(
        self,
        name: str = "floor",
        size: tuple[float, float] = (10.0, 10.0),
        friction: tuple[float, float, float] = (1.0, 0.1, 0.1),  # myo-sim's scene floor
    ):
        super()._build(name=name)
        root = self._mjcf_root
        root.option.cone = None
        root.option.noslip_iterations = None
        root.option.noslip_tolerance = None
        root.compiler.boundmass = None
        root.compiler.boundinertia = None
        root.visual.headlight.set_attributes(ambient=[0.4, 0.4, 0.4], diffuse=[0.6, 0.6, 0.6], specular=[0, 0, 0])
        root.visual.map.znear = 0.005  # the eyes look at things a few centimetres away
        root.visual.quality.shadowsize = 0  # no shadow map: renders stay fast on CPUs
        texture = root.asset.add(
            "texture", name="grid", type="2d", builtin="checker", width=256, height=256,
            rgb1=[0.25, 0.3, 0.35], rgb2=[0.15, 0.2, 0.25], mark="edge", markrgb=[0.6, 0.6, 0.6],
        )
        material = root.asset.add("material", name="grid", texture=texture, texrepeat=[1, 1], texuniform=True)
        root.asset.add("texture", name="sky", type="skybox", builtin="gradient",
                       rgb1=[0.55, 0.7, 0.85], rgb2=[0.1, 0.1, 0.15], width=256, height=256)
        self._ground_geom = root.worldbody.add(
            "geom", name="ground", type="plane", size=[size[0], size[1], 0.25], material=material,
            friction=list(friction),
        )
        root.worldbody.add("light", name="sun", directional=True, castshadow=False,
                           pos=[0, 0, 4], dir=[0, 0, -1], diffuse=[0.7, 0.7, 0.7], specular=[0.1, 0.1, 0.1])
        self._size = size

    @property
    def ground_geoms(self):
        return (self._ground_geom,)

    @property
    def size(self) -> tuple[float, float]:
        return self._size

    def attach_walker(self, walker):
        """Attach ``walker``: with a free joint when its body floats, rigidly at the origin otherwise."""
        if walker.is_free:
            return self.add_free_entity(walker)
        return self.attach(walker)
