"""The GPU check's measurements, one JSON line each: ``python -m bench.device_check [--device cuda] [--tiny]``.

``bench/device_check.sh`` runs it on a GPU machine (and, with ``SMS_DEVICE_CHECK_ON_CPU=1``, here on warp's CPU
device at tiny sizes: ``--tiny``, so that every step is known to run before a GPU hour is spent on it).  Figures:

* ``device_check_compile``: per scene, the env's construction and its first reset and step (warp compiles the
  scene's kernels on first use; the cache then serves later runs) against a second step;
* ``device_check_physics``: ``bench.warp``'s rows (world-steps/s and control steps/s of the physics and of the env
  step, a full and a one-world reset from a bank of starts, whether the step and the reset ran as graphs) for
  walk on ``myolegs`` at 1,024 and 4,096 worlds and on ``sms_human`` at 1,024;
* ``device_check_eyes``: both eyes of manip (``sms_human``) at N worlds: frames/s of the render (MuJoCo Warp's
  ray tracer), of the foveation and of the frozen CNN, each timed apart;
* ``device_check_training``: a walk training on ``myolegs`` with ``+experiment=many_worlds`` (``collector.max_seconds``)
  in a subprocess: its steady frames/s (construction excluded: between the first logged point with updates and
  the last) beside the physics-only control steps/s of the same worlds, and their ratio;
* every line has ``peak_gpu_mib`` (``torch.cuda.max_memory_allocated`` of the part; null on a CPU) and
  ``seconds`` (the part's wall time).  The last line, ``device_check_summary``, lists the parts that failed.

A part that fails prints its error as its line and the check goes on (exit code 1 at the end).
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

#: the sizes of a GPU run and of the tiny CPU run (``--tiny``)
SIZES = {
    False: {"myolegs_worlds": [1024, 4096], "sms_human_worlds": [1024], "eye_worlds": 256, "train_worlds": 4096,
            "train_seconds": 150, "steps": 20, "bank": 1024},
    True: {"myolegs_worlds": [2, 4], "sms_human_worlds": [1], "eye_worlds": 1, "train_worlds": 4,
           "train_seconds": 40, "steps": 2, "bank": 4},
}


def _peak_reset(device: str) -> None:
    import torch

    if device.startswith("cuda"):
        torch.cuda.reset_peak_memory_stats(device)


def _peak_mib(device: str) -> float | None:
    import torch

    return round(torch.cuda.max_memory_allocated(device) / 2**20, 1) if device.startswith("cuda") else None


def _sync(device: str) -> None:
    from bench.warp import device_sync

    sync = device_sync(device)
    if sync is not None:
        sync()


def compile_times(device: str, size: dict) -> list[dict]:
    import torch

    from sms.envs.warp import make_warp_env

    rows = []
    for task, body in (("walk", "myolegs"), ("walk", "sms_human"), ("manip", None)):
        t0 = time.perf_counter()
        env = make_warp_env(task, body=body, num_worlds=size["myolegs_worlds"][0], device=device)
        built = time.perf_counter()
        td = env.reset()
        td["action", "excitation"] = torch.zeros(env.num_worlds, env.n_units, device=env.device)
        env.step(td)
        _sync(device)
        first = time.perf_counter()
        env.step(td)
        _sync(device)
        second = time.perf_counter()
        rows.append({"figure": "device_check_compile", "task": task, "body": body or "default",
                     "worlds": env.num_worlds, "build_s": round(built - t0, 2),
                     "first_reset_and_step_s": round(first - built, 2), "second_step_ms": round(1e3 * (second - first), 2),
                     "capture": env.physics.capture_state})
        env.close()
    return rows


def physics(device: str, size: dict) -> list[dict]:
    from bench.warp import measure

    rows = measure("walk", size["myolegs_worlds"], size["steps"], device, size["bank"], body="myolegs")
    rows += measure("walk", size["sms_human_worlds"], size["steps"], device, size["bank"], body="sms_human")
    return [{"figure": "device_check_physics", **r} for r in rows]


def eyes(device: str, size: dict) -> list[dict]:
    import torch

    from bench.warp import _rate, device_sync
    from sms.envs.warp import make_warp_env
    from sms.modules.vision import FrozenEncoder

    n = size["eye_worlds"]
    env = make_warp_env("manip", num_worlds=n, device=device)
    env.reset()
    eyes_ = env.eyes
    sync = device_sync(device)

    render_rate = _rate(eyes_.trace, 3, sync)
    images = {name: eyes_.image(name) for name in eyes_.names}
    foveas = [(eyes_._fovea[name], img) for name, img in images.items() if eyes_._fovea[name] is not None]
    fovea_rate = _rate(lambda: [f(img) for f, img in foveas], 3, sync) if foveas else None
    encoder = FrozenEncoder("efficientnet_lite0").to(env.device)
    both = torch.cat(list(images.values()))  # (2N, H, W, 3) uint8: both eyes of every world in one forward
    with torch.no_grad():
        cnn_rate = _rate(lambda: encoder(both), 3, sync)
    env.close()
    eyes_n = len(images)
    return [{"figure": "device_check_eyes", "worlds": n, "eyes": eyes_n, "height": int(both.shape[1]),
             "width": int(both.shape[2]), "render_frames_per_s": render_rate * n,
             "foveation_frames_per_s": None if fovea_rate is None else fovea_rate * n,
             "cnn_frames_per_s": cnn_rate * n, "images_per_frame": eyes_n}]


def training(device: str, size: dict, physics_rows: list[dict]) -> list[dict]:
    from bench.threads import steady_fps

    n, seconds = size["train_worlds"], size["train_seconds"]
    run_dir = Path(tempfile.mkdtemp(prefix="sms-device-check-"))
    cmd = [sys.executable, "-m", "sms.train", "task=walk", "body=myolegs", "experiment=many_worlds", "stage=1",
           f"device={device}", f"env.num_worlds={n}", f"collector.frames_per_batch={n}", f"run_dir={run_dir}",
           f"collector.max_seconds={seconds}", "logger.progress_bar=false", f"logger.log_interval={n}",
           f"env.reset_bank={size['bank']}",
           "curriculum.stages.0.advance.frames=1000000000"]  # (the wall-clock budget ends it, not stage 1's frames)
    if n < 1024:  # the tiny run: the preset's buffer, batch and random frames shrunk to its few worlds
        cmd += ["replay_buffer.size=20000", "optim.batch_size=64", f"collector.init_random_frames={2 * n}",
                f"optim.utd_ratio={2 / n}", "checkpoint.interval=1000000", "model.actor.trunk_size=64",
                "model.critic.hidden_sizes=[64,64]"]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds + 240)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"sms.train exited {proc.returncode}: {proc.stderr.strip().splitlines()[-1:]}")
    history = json.loads((run_dir / "history.json").read_text())
    fps = steady_fps(history)
    phys = next((r["warp_physics_control_steps_per_s"] for r in physics_rows
                 if r.get("body") == "myolegs" and r.get("worlds") == n), None)
    return [{"figure": "device_check_training", "worlds": n, "wall_s": round(wall, 1),
             "frames": history[-1]["frames"] if history else 0, "steady_frames_per_s": fps,
             "physics_control_steps_per_s": phys,
             "training_over_physics": None if not (fps and phys) else fps / phys, "run_dir": str(run_dir)}]


def main(argv=None) -> int:
    from sms.registry import cli_error

    p = argparse.ArgumentParser(prog="python -m bench.device_check", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cuda", help="warp and torch device: cuda, cuda:N, or cpu (with --tiny)")
    p.add_argument("--tiny", action="store_true", help="tiny sizes (the CPU run of SMS_DEVICE_CHECK_ON_CPU=1)")
    p.add_argument("--only", default="compile,physics,eyes,training",
                   help="comma-separated parts, from: compile, physics, eyes, training")
    args = p.parse_args(argv)
    parts = [s for s in args.only.split(",") if s]
    bad = [s for s in parts if s not in ("compile", "physics", "eyes", "training")]
    if bad:
        cli_error(f"unknown part {bad[0]!r} for --only; valid choices: compile, physics, eyes, training")
    import sms  # noqa: F401  (first: it loads triton before EGL)
    import torch

    torch.set_num_threads(1)
    size = SIZES[args.tiny]
    failed, physics_rows = [], []
    for part in parts:
        _peak_reset(args.device)
        t0 = time.perf_counter()
        try:
            if part == "compile":
                rows = compile_times(args.device, size)
            elif part == "physics":
                rows = physics_rows = physics(args.device, size)
            elif part == "eyes":
                rows = eyes(args.device, size)
            else:
                rows = training(args.device, size, physics_rows)
        except Exception as exc:  # noqa: BLE001 - a failed part is reported and the check goes on
            failed.append(part)
            rows = [{"figure": f"device_check_{part}", "error": f"{type(exc).__name__}: {exc}",
                     "traceback": traceback.format_exc().splitlines()[-3:]}]
        for r in rows:
            r.update(device=args.device, peak_gpu_mib=_peak_mib(args.device),
                     seconds=round(time.perf_counter() - t0, 1))
            print(json.dumps(r, default=float), flush=True)
    print(json.dumps({"figure": "device_check_summary", "device": args.device, "tiny": args.tiny, "parts": parts,
                      "failed": failed}), flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
