"""Evaluate a policy: ``python -m sms.evaluate RUN_DIR|zoo=TASK/NAME [episodes=20] [stage=N] [out=DIR] [video=PATH|none]``.

The arguments are ``key=value`` in Hydra's override syntax, as for every entry point (:mod:`sms.cli`);
``python -m sms.evaluate --help`` lists the keys.  Policies:

* ``policy=trained`` (the default): the latest checkpoint of a run directory (``RUN_DIR`` or
  ``run_dir=DIR``), or a trained policy that ships with sms (``zoo=<task>/<name>``, :mod:`sms.zoo`), its
  deterministic policy (the mode of each head) for ``episodes`` episodes of its task at the given
  curriculum stage (default: the checkpoint's or the entry's);
* ``policy=reference`` with ``task=NAME``: a kinematic replay of the task's motion reference
  (:mod:`sms.evaluation.replay`), optionally built with ``task.options.NAME=VALUE`` (e.g. walk's
  ``cadence_scale``);
* ``policy=zero`` / ``policy=random`` with ``task=NAME``: the baselines a trained policy must beat, every
  unit's excitation 0 (the body at rest) or uniform in [0, 1] at every step, on the same env and with the
  same metrics as a trained policy (default ``out``: ``runs/<task>/<policy>``).

Either prints one JSON object (trained: success rate, mean return and episode length, the
mean of every reward term, and ``endings``, how many episodes ended each way: ``time_limit``, ``fault`` or a
failure of the task's, e.g. walk's ``fall``, ``tracking``, ``lag``; a task's own measures under ``task_metrics``) and writes into ``out``
(default: the run directory; reference: ``runs/<task>/reference``) ``metrics.json``, the task's
figures (trained: also ``episodes.png``, every reward term over the episodes and each episode's
return: :mod:`sms.evaluation.episodes`) and ``episode.mp4``, a video of the first episodes rendered
by the project (``video=PATH`` puts it elsewhere, as ``.mp4`` or ``.gif``; ``video=none`` renders
none).  ``threads=N``: torch threads of this process (default 1, as the trainer's ``threads``).
Every argument is checked before any work: a bad one is one line on stderr and exit code 2.
"""
from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from sms.evaluation import write_metrics
from sms.registry import cli_error


@torch.no_grad()
def evaluate(actor, env, episodes: int = 20, deterministic: bool = True, frames: list | None = None,
             render_episodes: int = 0, out_dir: Path | None = None, traces: list | None = None,
             evaluator=None) -> dict[str, Any]:
    """Run ``actor`` on ``env`` (a single :class:`~sms.envs.torchrl.ComposerEnv`) for ``episodes``.

    ``traces``, if given, receives one ``{"terms": {term: [value at each step]}, "return": float,
    "success": float}`` per episode.
    The task's evaluator (``evaluator``, default: the one its registry entry declares,
    :func:`sms.evaluation.evaluator_for` of ``env.task_name``; e.g. ``walk``: gait measures and
    figures) records every step and adds its metrics under ``task_metrics``.
    """
    from sms.curricula import episode_endings
    from sms.evaluation import evaluator_for

    mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    successes, returns, lengths = [], [], []
    endings: dict[str, int] = {}
    terms: dict[str, float] = {}
    hook = evaluator if evaluator is not None else evaluator_for(getattr(env, "task_name", None))
    records: list[list[dict[str, Any]]] = []
    with set_exploration_type(mode):
        for ep in range(episodes):
            td = env.reset()
            ret, n = 0.0, 0
            records.append([])
            trace: dict[str, list[float]] = {k: [] for k in env.task.reward_terms}
            while True:
                td = actor(td)
                td = env.step(td)
                nxt = td["next"]
                ret += float(nxt["reward"])
                n += 1
                if hook:
                    records[-1].append(hook.record(env.task, env.physics))
                for k in env.task.reward_terms:
                    value = float(nxt["reward_terms", k])
                    terms[k] = terms.get(k, 0.0) + value
                    trace[k].append(value)
                if frames is not None and ep < render_episodes:
                    frames.append(env.physics.render(height=240, width=320, camera_id=-1))
                if bool(nxt["done"]):
                    successes.append(float(nxt["info", "success"]))
                    task = getattr(env, "task", None)  # (how it ended, as the training's episode_end/* says)
                    (why,) = episode_endings(td, torch.zeros(1, dtype=torch.long), getattr(task, "kernel", None),
                                             getattr(task, "constraints", None))
                    endings[why] = endings.get(why, 0) + 1
                    break
                td = nxt
            returns.append(ret)
            lengths.append(n)
            if traces is not None:
                traces.append({"terms": trace, "return": ret, "success": successes[-1]})
    steps = max(1, sum(lengths))
    result = {
        "episodes": episodes,
        "success": sum(successes) / len(successes),
        "return": sum(returns) / len(returns),
        "length": sum(lengths) / len(lengths),
        "reward_terms": {k: v / steps for k, v in terms.items()},
        "endings": dict(sorted(endings.items())),
    }
    if hook:
        result["task_metrics"] = hook.metrics(env.task, records, out_dir)
    return result


def chosen_checkpoint(run_dir: Path, name: str) -> Path:
    """Checkpoint ``name`` (``ckpt-<frames>``, or a path) of ``run_dir``, verified; one line and exit 2 (naming
    the run's checkpoints) when it is not one of them or does not verify."""
    from sms.training.checkpoint import checkpoint_dirs, validate_checkpoint

    have = checkpoint_dirs(run_dir)
    path = Path(name)
    chosen = next((c for c in have if c.name == path.name and (len(path.parts) == 1 or c.resolve() == path.resolve())),
                  None)
    if chosen is None:
        cli_error(f"checkpoint={name} is not a checkpoint of {run_dir}; valid choices: "
                  f"{', '.join(c.name for c in have) or 'none (the run has no checkpoint)'}")
    reason = validate_checkpoint(chosen)
    if reason is not None:
        cli_error(f"checkpoint {chosen} is unusable: {reason}")
    return chosen


def load_trained(run_dir: Path, stage: int | None = None, checkpoint: Path | None = None):
    """(trainer config, agent, env) from a run directory's resolved config and its latest checkpoint (or
    ``checkpoint``, one of its checkpoint directories: :func:`chosen_checkpoint`)."""
    from omegaconf import OmegaConf

    from sms.config import to_typed
    from sms.training import latest_checkpoint
    from sms.training.checkpoint import read_state

    cfg_path = run_dir / "config.yaml"
    if not cfg_path.is_file():
        cli_error(f"{run_dir} is not a run directory (no config.yaml)")
    cfg = to_typed(OmegaConf.load(cfg_path))
    ck = checkpoint if checkpoint is not None else latest_checkpoint(run_dir)
    if ck is None:
        cli_error(f"no usable checkpoint in {run_dir}/checkpoints (none, or all partial/corrupted)")
    try:
        state = read_state(ck)
    except ValueError as e:
        cli_error(str(e))
    return build_policy(cfg, state["loss"], stage or state["stage"], state["stage_frames"], f"checkpoint {ck}")


def load_entry(name: str, stage: int | None = None):
    """(trainer config, agent, env) of zoo entry ``name`` (``<task>/<name>``): its config, its weights (their
    sha256 checked), at ``stage`` (default: the stage it was trained on)."""
    from sms import zoo

    try:
        entry = zoo.resolve(name)
        weights, m = entry.weights(), entry.manifest
        cfg = entry.typed_config()
    except ValueError as e:
        cli_error(str(e))
    return build_policy(cfg, weights["loss"], stage or m["stage"], m["stage_frames"], f"zoo entry {entry.name}")


def build_policy(cfg, loss_state: dict, number: int, stage_frames: int, source: str):
    """(config, agent, env): the env of stage ``number`` of ``cfg``'s curriculum (seed ``cfg.seed + 10000``) and
    the agent of ``cfg`` with ``loss_state`` loaded, its refinement amplitude at ``stage_frames`` of the stage."""
    from sms.curricula import Curriculum
    from sms.training import make_agent, make_environment, make_grouping, make_visual_encoder

    curriculum = Curriculum.from_dict(dict(task=cfg.curriculum.task, stages=cfg.curriculum.stages))
    try:
        st = curriculum.stage(number)
    except ValueError as e:
        cli_error(str(e))
    # the env the policy was trained on: eye images become the frozen CNN's features
    env = make_environment(cfg, st, cfg.seed + 10_000, make_visual_encoder(cfg))
    walker = env.task.walker
    grouping = make_grouping(cfg, list(walker.muscle_names), list(walker.muscle_regions))
    agent = make_agent(cfg, env, grouping)
    try:
        agent.loss.load_state_dict(loss_state)
    except RuntimeError as e:
        cli_error(f"{source} does not fit the model of its config ({str(e).strip().splitlines()[0]})")
    agent.set_refinement_amplitude(st.refinement(stage_frames))
    return cfg, agent, env


#: the video formats ``write_video`` writes (MP4 through OpenCV, GIF through imageio)
VIDEO_SUFFIXES = (".mp4", ".gif")
SYNOPSIS = """RUN_DIR | run_dir=DIR | zoo=TASK/NAME  [episodes=20] [stage=N] [out=DIR] [video=PATH|none]
                              [threads=1] [deterministic=true|false] [checkpoint=ckpt-N]
       python -m sms.evaluate task=NAME policy=reference|zero|random [body=NAME] [episodes=20] [stage=N] [out=DIR]
                              [video=PATH|none] [threads=1] [task.options.NAME=VALUE ...]"""


def _keys():
    from sms import cli

    return (
        cli.common("run_dir", help="a training run directory: its latest checkpoint is evaluated (policy=trained, "
                   "the default); a bare path is run_dir="),
        cli.Key("zoo", cli.REQUIRED, "a trained policy that ships with sms (python -m sms.zoo list), e.g. walk/stand"),
        cli.Key("policy", "trained", "trained (a run's checkpoint or a zoo entry), reference (a kinematic replay of "
                "the task's motion reference), or the baselines zero (every excitation 0) and random (uniform in "
                "[0, 1])", str, _policy_check),
        cli.common("task", help="the task (policy=reference/zero/random: the one to run; with a run: must be its task)"),
        cli.common("body", help="the body (policy=reference: default the task's; with a run: must be its body); "
                   "a registry name or an XML path"),
        cli.Key("episodes", 20, "number of episodes", int, cli.positive),
        cli.common("stage", help="curriculum stage of the evaluated env (default: the checkpoint's or the entry's; "
                   "reference: the first stage in which the clip plays at real time; zero, random: 1)"),
        cli.common("out", help="where metrics.json, the figures and the video go (default: the run directory; zoo: "
                   "runs/<task>/zoo-<name>; reference and baselines: runs/<task>/<policy>)"),
        cli.Key("video", cli.REQUIRED, "the video of the first episodes: a path ending in .mp4 or .gif (default "
                "OUT/episode.mp4), or none"),
        cli.common("threads"),
        cli.Key("deterministic", True, "true: the mode of the trained policy; false: actions sampled from it "
                "(seeded: the same episodes each time)", bool),
        cli.Key("checkpoint", cli.REQUIRED, "which checkpoint of run_dir (ckpt-<frames>, as in RUN_DIR/checkpoints; "
                "default: the latest usable)"),
        cli.Key("task.options", {}, "a task option of the replayed task (policy=reference only), e.g. "
                "task.options.cadence_scale=1.2", None, prefix=True),
    )


def _policy_check(name: str, value: str) -> str | None:
    valid = ("trained", "reference", *BASELINES)
    return None if value in valid else f"unknown policy {value!r}; valid choices: {', '.join(valid)}"


#: the baseline policies of ``policy=``: each unit's excitation from the batch shape and unit count
BASELINES = {
    "zero": lambda shape, n: torch.zeros(*shape, n),
    "random": lambda shape, n: torch.rand(*shape, n),
}


@dataclasses.dataclass
class Request:
    """What the command line asks for, every value checked (:func:`parse`)."""

    policy: str  # trained or reference
    task: str | None
    body: str | None  # None: the task's default body (reference) / the run's (trained)
    run_dir: Path | None
    episodes: int
    stage: int | None
    out: Path
    video: Path | None  # None: no video
    threads: int
    options: dict[str, str]
    zoo: str | None = None  # a zoo entry (<task>/<name>) instead of run_dir
    deterministic: bool = True  # the policy's mode (else sampled actions)
    checkpoint: Path | None = None  # a checkpoint of run_dir, verified (None: the latest usable)


def video_path(value: str | None, out: Path) -> Path | None:
    """The ``video=`` argument: None for ``none``, ``out/episode.mp4`` when not given, else the path
    (one line and exit 2 unless it ends in one of :data:`VIDEO_SUFFIXES`)."""
    if value is None:
        return out / "episode.mp4"
    if value.strip().lower() == "none":
        return None
    path = Path(value)
    if path.suffix.lower() not in VIDEO_SUFFIXES or not path.stem:
        cli_error(f"video must be a path ending in {' or '.join(VIDEO_SUFFIXES)}, or none; got {value!r}")
    return path


def _run_task(run_dir: Path, config: str = "config.yaml") -> tuple[str, str, list]:
    """(task name, body name, curriculum stages) of a run directory's (or zoo entry's) ``config.yaml``; one line
    and exit 2 if unreadable."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    cfg_path = run_dir / config
    if not cfg_path.is_file():
        cli_error(f"{run_dir} is not a run directory (no config.yaml)")
    try:
        cfg = OmegaConf.load(cfg_path)
        return (str(cfg.task.name), str(cfg.body.name),
                list(OmegaConf.to_container(cfg.curriculum.stages, resolve=True)))
    except (OmegaConfBaseException, ValueError, AttributeError, TypeError) as e:
        cli_error(f"{cfg_path} is not a training config ({' '.join(str(e).split())[:200]})")


def parse(argv: list[str]) -> Request:
    """Check every argument before any work (one line on stderr and exit 2 for the first bad one)."""
    from sms.curricula import Curriculum, load_curriculum

    from sms import cli

    args = cli.parse("sms.evaluate", argv, _keys(), synopsis=SYNOPSIS, doc=__doc__, positional="run_dir")
    policy, episodes, threads = args["policy"], args["episodes"], args["threads"]
    stage = args.get("stage")
    options = args.pop("task.options")
    task, body = args.get("task"), args.get("body")
    if policy != "trained":
        what = "a task with a motion reference, e.g. walk" if policy == "reference" else "the task to run it on"
        if task is None:
            cli_error(f"policy={policy} needs task=<name> ({what})")
        for key in ("run_dir", "zoo"):
            if key in args:
                cli_error(f"policy={policy} evaluates no trained policy: {key} names a trained one (drop one of them)")
        if options and policy != "reference":
            cli_error(f"task.options.* apply to policy=reference only, not policy={policy}")
        curriculum = load_curriculum(task)
        run_dir, zoo_name, out = None, None, Path(args.get("out") or Path("runs") / task / policy)
    else:
        if options:
            cli_error("task.options.* apply to policy=reference only (a trained run keeps its own task options)")
        if "run_dir" in args and "zoo" in args:
            cli_error("give run_dir or zoo, not both")
        if "run_dir" not in args and "zoo" not in args:
            cli_error("run_dir=<path> or zoo=<task>/<name> is required (or +task=<name> policy=reference)")
        if "zoo" in args:
            from sms import zoo

            try:
                entry = zoo.resolve(args["zoo"])
            except ValueError as e:
                cli_error(str(e))
            run_dir, zoo_name = None, entry.name
            trained_task, trained_body, stages = _run_task(entry.path, config=zoo.CONFIG)
        else:
            run_dir, zoo_name = Path(args["run_dir"]), None
            trained_task, trained_body, stages = _run_task(run_dir)
        where = run_dir if run_dir is not None else f"zoo entry {zoo_name}"
        if task is not None and task != trained_task:
            cli_error(f"task={task} but {where} was trained on {trained_task!r} (drop task=, or give its run)")
        if body is not None and body != trained_body:
            cli_error(f"body={body} but {where} was trained on {trained_body!r} (drop body=, or give its run)")
        task = trained_task
        try:
            curriculum = Curriculum.from_dict(dict(task=task, stages=stages))
        except ValueError as e:
            cli_error(f"{where}: config.yaml: {e}")
        default_out = run_dir if run_dir is not None else Path("runs") / task / f"zoo-{zoo_name.split('/', 1)[1]}"
        out = Path(args.get("out") or default_out)
    if stage is not None:
        try:
            curriculum.stage(stage)
        except ValueError as e:
            cli_error(str(e))
    if out.exists() and not out.is_dir():
        cli_error(f"out={out} is not a directory")
    if not args["deterministic"] and policy != "trained":
        cli_error(f"deterministic=false applies to a trained policy only, not policy={policy}")
    checkpoint = None
    if "checkpoint" in args:
        if run_dir is None:
            cli_error("checkpoint= names a checkpoint of run_dir (a zoo entry or a baseline has none)")
        checkpoint = chosen_checkpoint(run_dir, args["checkpoint"])  # (checked now: one line naming the run's)
    return Request(policy, task, body, run_dir, episodes, stage, out, video_path(args.get("video"), out), threads, options,
                   zoo=zoo_name if policy == "trained" else None, deterministic=args["deterministic"],
                   checkpoint=checkpoint)


def _report(actor, env, req: Request, title: str, render_episodes: int) -> dict[str, Any]:
    """``evaluate`` ``actor`` on ``env`` for ``req``: the result with ``episodes.png`` and the video in
    ``req.out``; closes ``env``."""
    req.out.mkdir(parents=True, exist_ok=True)
    frames: list | None = None if req.video is None else []
    traces: list = []
    result = evaluate(actor, env, episodes=req.episodes, frames=frames, render_episodes=render_episodes,
                      out_dir=req.out, traces=traces, deterministic=req.deterministic)
    from sms.evaluation.episodes import episodes_figure

    result["figure"] = episodes_figure(traces, env.task.control_timestep, req.out / "episodes.png", title=title)
    if frames:
        from sms.evaluation.video import write_video

        result["video"] = str(write_video(req.video, frames, fps=int(round(1 / env.task.control_timestep))))
    env.close()
    return result


def run_trained(req: Request) -> dict[str, Any]:
    """Evaluate the latest checkpoint of ``req.run_dir``; write ``metrics.json``, ``episodes.png`` and the
    video into ``req.out``."""
    from sms.evaluation import evaluator_for

    if req.zoo is not None:
        _, agent, env = load_entry(req.zoo, req.stage)
        title = f"zoo {req.zoo}"
    else:
        from sms.training import latest_checkpoint

        chosen = req.checkpoint or latest_checkpoint(req.run_dir)
        _, agent, env = load_trained(req.run_dir, req.stage, chosen)
        title = req.run_dir.name + (f" {chosen.name}" if req.checkpoint else "")
    has_report = evaluator_for(getattr(env, "task_name", None)) is not None  # a task report: one video episode
    torch.manual_seed(10_000)  # (deterministic=false samples the same actions every time)
    mode = "deterministic" if req.deterministic else "stochastic"
    result = _report(agent.actor, env, req, f"{title}: {req.episodes} {mode} episodes",
                     render_episodes=1 if has_report else 3)
    result = {"deterministic": req.deterministic, **result}
    return {"zoo": req.zoo, **result} if req.zoo is not None else {"checkpoint": chosen.name, **result}


def run_baseline(req: Request) -> dict[str, Any]:
    """``policy=zero`` or ``random`` on the task's env at ``req.stage`` (default 1): the metrics, figures and
    video of :func:`run_trained` for a policy that ignores what it senses."""
    from sms.envs.torchrl import ACTION_KEY, make_env

    env = make_env(req.task, stage=req.stage or 1, body=req.body, seed=10_000)
    draw = BASELINES[req.policy]

    def actor(td):
        return td.set(ACTION_KEY, draw(td.batch_size, env.n_units))

    result = _report(actor, env, req, f"{req.task}: {req.episodes} episodes, excitation {req.policy}",
                     render_episodes=1)
    return {"policy": req.policy, **result}


def main(argv: list[str] | None = None) -> None:
    req = parse(list(sys.argv[1:] if argv is None else argv))
    torch.set_num_threads(req.threads)  # (one: the policy is small, and more threads spin against other load)
    if req.policy in BASELINES:
        torch.manual_seed(10_000)  # (policy=random draws the same excitations every time)
        write_metrics(run_baseline(req), req.out)
        return
    if req.policy == "reference":
        from sms.evaluation.replay import main_reference

        main_reference(req.task, episodes=req.episodes, stage=req.stage, out=req.out, video=req.video,
                       options=req.options, body=req.body)
        return
    write_metrics(run_trained(req), req.out)


if __name__ == "__main__":
    main()
