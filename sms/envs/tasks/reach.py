"""reach: the right arm reaches random targets with the index fingertip (the fast task).

The body is myo-sim's right arm (``myoarm_r``, 63 muscle-tendon units, fixed
base).  Every episode starts from the arm's passive rest pose: the pose it
settles into with zero excitation under gravity (found once, after compiling,
by simulating ``settle_time`` seconds from the reference pose), so that staying
still needs no effort.  A target is put at a random point within
``target_radius`` of where the fingertip rests (stage 1: near the start pose;
later stages: farther) and the policy has ``time_limit`` seconds to bring the
fingertip there.
Reward terms: ``distance`` (minus the fingertip-target distance in metres),
``effort`` (minus the mean squared muscle activation) and ``bonus`` (1 while the
fingertip is within ``tolerance``).  Success: within ``tolerance`` at the end.

Senses: joint position and velocity and the four muscle senses.  reach is not a task of
the paper: its arm has no eyes, no vestibular organ (its base is fixed) and no touch
sensors, and joint acceleration is left out to keep it the fast benchmark that the
reach-learning measurements (``bench.reach_learning``) were made with; the paper's
tasks (walk, manip, bike) have the paper's full proprioception, ``joint_acc`` included.
"""
from __future__ import annotations

import numpy as np
from dm_control.composer.observation import observable

from sms.envs.rewards.reach import ReachKernel
from sms.envs.tasks.base import SMSTask, kernel_terms

DEFAULT_TIME_LIMIT = 1.0  # s; 50 control steps of 20 ms


class Reach(SMSTask):
    reward_terms = kernel_terms(ReachKernel.terms)  # pure functions of reward_inputs: sms/envs/rewards/reach.py

    def __init__(self, walker, arena, fingertip_site: str = "IFtip_r", **kwargs):
        tip = walker.mjcf_model.find("site", fingertip_site)
        if tip is None:
            raise ValueError(f"body has no site {fingertip_site!r} for the fingertip; pass fingertip_site=")
        self._tip = tip
        self.kernel = ReachKernel()
        self._target = arena.mjcf_model.worldbody.add(
            "site", name="target", type="sphere", size=[0.015], rgba=[0.9, 0.2, 0.2, 0.6], group=0
        )
        super().__init__(walker, arena, **kwargs)
        self._start_tip = np.zeros(3)
        self._target_pos = np.zeros(3)
        walker.observables.enable_senses(("joint_pos", "joint_vel", "muscle_length", "muscle_velocity",
                                           "muscle_force", "muscle_activation"))
        self._task_observables = {
            "target": observable.Generic(lambda physics: self._target_pos - physics.bind(self._tip).xpos),
        }
        for obs in self._task_observables.values():
            obs.enabled = True

    def default_constraints(self):
        return {
            "target_radius": 0.10,  # m: targets are drawn within this ball around the start fingertip
            "target_min": 0.0,  # m: and at least this far from it
            "tolerance": 0.03,  # m: success radius
            "qpos_noise": 0.0,  # rad: uniform noise on the initial joint angles
            "settle_time": 2.0,  # s: passive simulation that finds the rest pose
        }

    @property
    def task_observables(self):
        return self._task_observables

    @property
    def fingertip(self):
        """The fingertip site (mjcf element)."""
        return self._tip

    @property
    def target_position(self) -> np.ndarray:
        """This episode's target (world frame, m)."""
        return self._target_pos.copy()

    def after_compile(self, physics, random_state):
        # The passive rest pose: settle from the reference pose with zero excitation.
        with physics.reset_context():
            self._walker.reinitialize_pose(physics)
        self.settle(physics, self.constraints["settle_time"])
        self._rest_qpos = physics.data.qpos.copy()
        self._start_tip = physics.bind(self._tip).xpos.copy()

    def initialize_episode(self, physics, random_state):
        super().initialize_episode(physics, random_state)
        qpos = self._rest_qpos.copy()
        noise = self.constraints["qpos_noise"]
        if noise > 0:
            qpos += random_state.uniform(-noise, noise, size=qpos.shape)
        physics.data.qpos[:] = qpos
        physics.data.qvel[:] = 0.0
        physics.data.act[:] = 0.0
        r_max, r_min = self.constraints["target_radius"], self.constraints["target_min"]
        direction = random_state.normal(size=3)
        direction /= np.linalg.norm(direction) + 1e-12
        radius = (r_min**3 + random_state.uniform() * (r_max**3 - r_min**3)) ** (1.0 / 3.0)  # uniform in the shell
        self._target_pos = self._start_tip + radius * direction
        physics.bind(self._target).pos = self._target_pos

    def distance(self, physics) -> float:
        return float(np.linalg.norm(self._target_pos - physics.bind(self._tip).xpos))

    def reward_inputs(self, physics) -> dict:
        act = physics.bind(self._walker.actuators).act
        return {"distance": self.distance(physics), "effort": float(np.mean(np.square(act)))}


def build(body: str, senses=None, fingertip_site: str = "IFtip_r", **options):
    from sms.envs.arenas import FloorArena
    from sms.envs.walker import MuscleWalker

    walker = MuscleWalker(body=body, senses=senses)
    arena = FloorArena()
    arena.attach_walker(walker)
    return Reach(walker, arena, fingertip_site=fingertip_site, **options), DEFAULT_TIME_LIMIT


from sms.envs.tasks import TaskEntry  # noqa: E402  (the registry discovers ``TASK``)

TASK = TaskEntry(build, default_body="myoarm_r", description=__doc__.splitlines()[0], evaluator="sms.evaluation.reach")
