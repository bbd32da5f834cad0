"""Gait metrics and Fig. 4-style figures of walking episodes (the ``walk`` task's evaluation).

``walk_metrics(task, episodes, out_dir)`` takes the per-step records of
:func:`sms.evaluation.walk.record` for each episode and returns

* ``speed_m_s``, ``cycle_s`` (right heel strike to right heel strike, from the
  heel contact forces), ``heel_strikes`` (count);
* ``joint_rmse_deg``: RMSE against the reference of the eight joint angles
  (pelvis tilt and list, hip flexion, knee, ankle, lumbar flexion, shoulder, elbow);
* ``schwartz2008``: pelvis/hip/knee/ankle cycle against the normative bands of
  the speed class the episodes walk at (``schwartz2008_class``: the class, the
  dimensionless speed v / sqrt(g L) of the mean speed and the leg length L, from
  the reference's hip, knee and ankle keypoints: :func:`gait.leg_length`);
* ``emg``: for eight leg muscles, the fraction of activation inside the
  normative on-windows, that fraction above chance (``above_chance``: 0 for
  activation spread evenly over the cycle, 1 all inside), the windows' share
  of the cycle (``coverage``) and the onset/offset errors (% of the cycle);

each as mean and SD over episodes; ``reference``: the reference's own speed and
cycle (after ``cadence_scale``, and the clip's before it), beside the paper's
(``paper``: 1.22 m/s, 1.04 s).

Cycles run from right heel strike to right heel strike.  An episode with fewer
than two right heel strikes (too short, or a policy that shuffles or falls) is
averaged over the reference's phase instead, shifted so that phase 0 is the
reference's own right heel strike (:func:`reference_heel_strike_phase`): its
profiles start at a heel strike like the others, so it is kept rather than left
out; ``phase_fallback_episodes`` counts them.  With ``out_dir`` it also writes the
figures ``walk_joint_angles.png`` (against the reference over three cycles),
``walk_emg.png`` (activation against the EMG windows), ``walk_heatmaps.png``
(all joints and all muscles over the cycle) and ``walk_spine_deep.png``
(spine micro-motion and two deep muscles).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from sms.evaluation import gait


def _stack(ep: list[dict[str, Any]], key: str) -> np.ndarray:
    return np.stack([np.asarray(r[key], dtype=float) for r in ep])


def _cycles(task, ep) -> tuple[np.ndarray, np.ndarray]:
    """Right heel strikes (s from the episode start) and the phase-based fallback."""
    dt = task.control_timestep
    force = _stack(ep, "heel_force")[:, 0]
    strikes = gait.heel_strikes(force, dt) if np.max(force) > 1.0 else np.zeros(0)
    if len(strikes) < 2:  # no contact forces (a kinematic replay): the heel's height instead
        heel = _stack(ep, "heel_height")[:, 0]
        if np.isfinite(heel).all():
            return gait.heel_strikes_kinematic(heel, dt), "heel_height"
    return strikes, "touch"


#: the paper's walking subject (SMS-Human, Fig. 4a)
PAPER = {"speed_m_s": 1.22, "cycle_s": 1.04}


def reference_heel_strike_phase(reference, keypoint: str = "heel_r") -> float:
    """Phase in [0, 1) of the reference's right heel strike (from its heel keypoint's height); 0 without one."""
    if keypoint not in reference.keypoint_names:
        return 0.0
    k = reference.keypoint_names.index(keypoint)
    dt = reference.dt
    times = np.arange(int(round(2 * reference.duration / dt)) + 1) * dt  # two cycles: a strike at phase ~0 is seen
    heel = np.array([reference.frame(t).keypoints[k, 2] for t in times])
    strikes = gait.heel_strikes_kinematic(heel, dt)
    return float(reference.phase(float(strikes[0]))) if len(strikes) else 0.0


def reference_leg_length(reference, side: str = "r") -> float:
    """Leg length (m) of the body the reference is retargeted to (:func:`gait.leg_length`); NaN without keypoints."""
    names = [f"{j}_{side}" for j in ("hip", "knee", "ankle")]
    if not all(n in reference.keypoint_names for n in names):
        return float("nan")
    return gait.leg_length(*(reference.keypoints[:, reference.keypoint_names.index(n)] for n in names))


def _cycle_profiles(signal: np.ndarray, dt: float, strikes: np.ndarray, phase: np.ndarray, points: int = 101,
                    strike_phase: float = 0.0):
    """(points, ...) mean over cycles: by heel strikes when there are two, else binned by reference phase
    measured from the reference's right heel strike (``strike_phase``)."""
    cyc = gait.cycle_normalise(signal, dt, strikes, points)
    if len(cyc):
        return cyc.mean(axis=0)
    phase = np.mod(np.asarray(phase, dtype=float) - strike_phase, 1.0)
    bins = np.clip((phase * (points - 1)).round().astype(int), 0, points - 1)
    out = np.full((points,) + signal.shape[1:], np.nan)
    for b in range(points):
        m = bins == b
        if m.any():
            out[b] = signal[m].mean(axis=0)
    idx = np.arange(points)
    flat = out.reshape(points, -1)
    for k in range(flat.shape[1]):
        ok = np.isfinite(flat[:, k])
        if ok.any():
            flat[:, k] = np.interp(idx, idx[ok], flat[ok, k], period=points)
    return flat.reshape(out.shape)


def episode_speed(task, ep: list[dict[str, Any]]) -> float:
    """The episode's walking speed (m/s; over whole cycles when it has two right heel strikes)."""
    return gait.walking_speed(_stack(ep, "pelvis"), task.control_timestep, _cycles(task, ep)[0])


def episode_metrics(task, ep: list[dict[str, Any]], speed_class: str = "free",
                    strike_phase: float | None = None) -> dict[str, Any]:
    """One episode's measures; its cycle against the Schwartz 2008 bands of ``speed_class``."""
    from sms.envs.tasks.walk import EVAL_ANGLES

    dt = task.control_timestep
    if strike_phase is None:
        strike_phase = reference_heel_strike_phase(gait_reference(task))
    strikes, source = _cycles(task, ep)
    pelvis = _stack(ep, "pelvis")
    angles, ref = _stack(ep, "angles"), _stack(ep, "ref_angles")
    phase = np.array([r["phase"] for r in ep])
    out: dict[str, Any] = {
        "speed_m_s": gait.walking_speed(pelvis, dt, strikes),
        "cycle_s": float(np.mean(gait.gait_cycles(strikes))) if len(strikes) >= 2 else float("nan"),
        "heel_strikes": int(len(strikes)),
        "heel_strikes_from_touch": float(source == "touch"),
        "phase_fallback": float(len(strikes) < 2),
        "keypoint_error_m": float(np.mean([r["keypoint_error"] for r in ep])),
        "duration_s": len(ep) * dt,
    }
    out["joint_rmse_deg"] = {name: gait.rmse_deg(angles[:, i], ref[:, i]) for i, name in enumerate(EVAL_ANGLES)
                             if np.isfinite(angles[:, i]).all()}
    prof = np.degrees(_cycle_profiles(angles, dt, strikes, phase, strike_phase=strike_phase))
    names = list(EVAL_ANGLES)
    out["schwartz2008"] = {a: gait.band_score(prof[:, names.index(a)], a, speed_class)
                           for a in gait.normative()["schwartz2008"][speed_class] if a in names}
    muscles = task.walker.muscle_names
    act = _stack(ep, "activation")
    act_prof = _cycle_profiles(act, dt, strikes, phase, strike_phase=strike_phase)
    emg = {}
    for label, spec in gait.normative()["emg_windows"].items():
        cols = [muscles.index(f"{m}_r") for m in spec["model_muscles"] if f"{m}_r" in muscles]
        if not cols:
            continue
        emg[label] = gait.emg_window_score(act_prof[:, cols].mean(axis=1), spec["windows"])
    out["emg"] = emg
    return out


def _summary(values: list[Any]) -> Any:
    first = values[0]
    if isinstance(first, dict):
        return {k: _summary([v[k] for v in values if k in v]) for k in first}
    return gait.mean_sd([float(v) for v in values])


def gait_reference(task):
    """The walking cycle the episodes are measured against: the task's reference, or the clip of a gait
    initiation (its frames are the stance walking into the clip, its phases the clip's)."""
    ref = task.reference
    return task.clip if ref.provenance.get("kind") == "gait initiation" else ref


def reference_summary(task) -> dict[str, Any]:
    """The reference's own speed and cycle as the task plays it, and the clip's before ``cadence_scale``;
    a still reference (the quiet stance of ``stand``) has speed 0 and no cycle (NaN), and says so in ``kind``;
    a gait initiation reports its clip's, and how long it takes to walk into it (``initiation_s``)."""
    ref = gait_reference(task)
    summary = reference_summary_of(ref)
    if ref is not task.reference:
        summary.update(kind="gait initiation", initiation_s=float(task.reference.provenance["seconds"]))
    return summary


def reference_summary_of(ref) -> dict[str, Any]:
    """:func:`reference_summary` of a reference ``ref``."""
    scale = float(ref.provenance.get("time_scale", 1.0))
    leg = reference_leg_length(ref)
    if ref.provenance.get("kind") == "quiet stance":
        nan = float("nan")
        return {"kind": "quiet stance", "speed_m_s": 0.0, "cycle_s": nan, "cadence_scale": scale,
                "clip_speed_m_s": 0.0, "clip_cycle_s": nan, "dimensionless_speed": 0.0,
                "right_heel_strike_phase": nan}
    return {"kind": "clip", "speed_m_s": ref.mean_speed, "cycle_s": ref.duration, "cadence_scale": scale,
            "clip_speed_m_s": ref.mean_speed / scale, "clip_cycle_s": ref.duration * scale,
            "dimensionless_speed": gait.dimensionless_speed(ref.mean_speed, leg) if np.isfinite(leg) else float("nan"),
            "right_heel_strike_phase": reference_heel_strike_phase(ref)}


def walk_metrics(task, episodes: list[list[dict[str, Any]]], out_dir: str | Path | None = None) -> dict[str, Any]:
    episodes = [ep for ep in episodes if len(ep) > 1]
    if not episodes:
        return {"episodes": 0}
    leg = reference_leg_length(gait_reference(task))
    speed = float(np.nanmean([episode_speed(task, ep) for ep in episodes]))
    if np.isfinite(leg):
        cls = {"class": gait.speed_class(speed, leg), "speed_m_s": speed, "leg_length_m": leg,
               "dimensionless_speed": gait.dimensionless_speed(speed, leg)}
    else:  # a reference without hip, knee and ankle keypoints: no leg length, the free-speed bands
        cls = {"class": "free", "speed_m_s": speed, "leg_length_m": leg, "dimensionless_speed": float("nan")}
    strike_phase = reference_heel_strike_phase(gait_reference(task))
    per = [episode_metrics(task, ep, cls["class"], strike_phase) for ep in episodes]
    result = {"episodes": len(per), "reference": reference_summary(task), "paper": dict(PAPER),
              "schwartz2008_class": cls, "phase_fallback_episodes": int(sum(p["phase_fallback"] for p in per)),
              **_summary(per)}
    if out_dir is not None:
        result["figures"] = write_figures(task, episodes, Path(out_dir))
    return result


# ------------------------------------------------------------------ figures
def _save(fig, path: Path) -> str:
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp, dpi=90)
    os.replace(tmp, path)
    return str(path)


def write_figures(task, episodes, out_dir: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sms.envs.tasks.walk import DEEP_MUSCLES, EVAL_ANGLES, SPINE_JOINTS

    out_dir.mkdir(parents=True, exist_ok=True)
    ep = max(episodes, key=len)
    dt = task.control_timestep
    t = np.arange(len(ep)) * dt
    strikes, _ = _cycles(task, ep)
    angles, ref = np.degrees(_stack(ep, "angles")), np.degrees(_stack(ep, "ref_angles"))
    phase = np.array([r["phase"] for r in ep])
    cycle = gait_reference(task)
    strike_phase = reference_heel_strike_phase(cycle)
    files = []
    # b: eight joint angles against the reference (up to three cycles)
    t_end = strikes[0] + 3 * cycle.duration if len(strikes) else 3 * cycle.duration
    show = t <= t_end
    fig, axes = plt.subplots(2, 4, figsize=(13, 5), sharex=True)
    for ax, (i, name) in zip(axes.ravel(), enumerate(EVAL_ANGLES)):
        ax.plot(t[show], angles[show, i], color="tab:blue", label="SMS-Human")
        ax.plot(t[show], ref[show, i], color="grey", ls="--", label="reference")
        for s in strikes:
            if s <= t_end:
                ax.axvline(s, color="k", ls=":", lw=0.8)
        ax.set_title(name.replace("_", " "))
        ax.set_ylabel("deg")
    axes[1, 0].set_xlabel("time (s)")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    files.append(_save(fig, out_dir / "walk_joint_angles.png"))
    plt.close(fig)
    # c: activation against the EMG windows
    muscles = task.walker.muscle_names
    act = _stack(ep, "activation")
    prof = _cycle_profiles(act, dt, strikes, phase, strike_phase=strike_phase)
    pct = np.linspace(0, 100, prof.shape[0])
    fig, axes = plt.subplots(2, 4, figsize=(13, 5), sharex=True)
    for ax, (label, spec) in zip(axes.ravel(), gait.normative()["emg_windows"].items()):
        cols = [muscles.index(f"{m}_r") for m in spec["model_muscles"] if f"{m}_r" in muscles]
        if cols:
            ax.plot(pct, prof[:, cols].mean(axis=1), color="tab:red")
        for a, b in spec["windows"]:
            ax.axvspan(a, b, color="grey", alpha=0.3)
        ax.set_title(label.replace("_", " "))
    for ax in axes[1]:
        ax.set_xlabel("% gait cycle")
    fig.tight_layout()
    files.append(_save(fig, out_dir / "walk_emg.png"))
    plt.close(fig)
    # d: heat maps of all joints and all muscles over the cycle
    qpos = _stack(ep, "qpos")
    qprof = _cycle_profiles(qpos, dt, strikes, phase, strike_phase=strike_phase)
    fig, axes = plt.subplots(2, 1, figsize=(10, 8))
    im = axes[0].imshow(qprof.T, aspect="auto", cmap="coolwarm", extent=[0, 100, qprof.shape[1], 0])
    axes[0].set(title="joint angles (rad)", ylabel="joint")
    fig.colorbar(im, ax=axes[0])
    im = axes[1].imshow(prof.T, aspect="auto", cmap="magma", extent=[0, 100, prof.shape[1], 0], vmin=0)
    axes[1].set(title="muscle activation", ylabel="muscle", xlabel="% gait cycle")
    fig.colorbar(im, ax=axes[1])
    fig.tight_layout()
    files.append(_save(fig, out_dir / "walk_heatmaps.png"))
    plt.close(fig)
    # e: spine micro-motion and deep muscles
    joints = [j.name for j in task.walker.joints]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.2))
    for name in SPINE_JOINTS:
        if name in joints:
            axes[0].plot(pct, qprof[:, joints.index(name)], label=name)
    axes[0].set(title="spine joints (rad)", xlabel="% gait cycle")
    for name in DEEP_MUSCLES:
        if name in muscles:
            axes[1].plot(pct, prof[:, muscles.index(name)], label=name)
    axes[1].set(title="deep muscles (activation)", xlabel="% gait cycle")
    for ax in axes:
        if ax.lines:
            ax.legend(fontsize=7)
    fig.tight_layout()
    files.append(_save(fig, out_dir / "walk_spine_deep.png"))
    plt.close(fig)
    return files
