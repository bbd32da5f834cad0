"""``python -m sms.grouping [body=<name>] [grouping=<strategy>] [grouping.params.<option>=<value> ...] [out=<dir>]``

Computes one grouping (cached on disk like in training), prints a summary (group
sizes, which muscles are together) and writes into ``out`` (default
``runs/groupings/<body>_<strategy>``):

* ``grouping.yaml``: unit name -> group name, to hand-edit and load back with
  ``grouping=file path=<file>`` (or ``grouping.file=<file>`` in training);
* ``body.png``: the body at rest, front and side, tendons coloured by group
  (MuJoCo offscreen, ``MUJOCO_GL=egl``);
* ``similarity.png``: the units' length similarity (DynSyn's, see
  :mod:`sms.modules.dynsyn`) ordered by group, the groups outlined.  Strategies
  that do not simulate the body get the similarity of one default rollout.

``grouping.params.<option>`` is any option of the strategy's YAML (``sms/conf/grouping/<strategy>.yaml``), spelled
as in training, e.g. ``python -m sms.grouping body=sms_human grouping=dynsyn grouping.params.k=40``.
"""
from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from sms.conf import options as _conf_options
from sms.registry import cli_error


def strategy_defaults(strategy: str) -> dict[str, Any]:
    """The ``params`` of ``conf/grouping/<strategy>.yaml``."""
    from importlib.resources import files

    import yaml

    return dict(yaml.safe_load((files("sms.conf") / "grouping" / f"{strategy}.yaml").read_text())["params"] or {})


def _keys():
    from sms import cli

    return (cli.common("body", "sms_human"), cli.common("grouping"),
            cli.common("grouping.params", help="an option of the strategy's YAML (sms/conf/grouping/<strategy>.yaml), "
                       "e.g. grouping.params.k=40"),
            cli.common("out", help="where grouping.yaml, summary.txt, body.png and similarity.png go (default: "
                       "runs/groupings/<body>_<strategy>)"))


def parse_args(argv: Sequence[str]) -> tuple[str, str, dict[str, Any], Path]:
    """``(body, strategy, params, out)`` from ``key=value`` arguments (:mod:`sms.cli`); bad input exits 2 with one
    line."""
    from sms import cli
    from sms.envs.body import body_names

    args = cli.parse("sms.grouping", argv, _keys(), doc=__doc__ + f"\nstrategies: {', '.join(_conf_options('grouping'))}"
                     f"; bodies: {', '.join(body_names())}",
                     synopsis="[body=<name>] [grouping=<strategy>] [grouping.params.<option>=<value> ...] [out=<dir>]")
    body, strategy = args["body"], args["grouping"]
    out = Path(args.get("out") or f"runs/groupings/{Path(body).stem}_{strategy}")
    params = strategy_defaults(strategy)
    for key, value in args["grouping.params"].items():
        if key not in params:
            valid = ", ".join(sorted(params)) or "none (this strategy has no options)"
            cli_error(f"unknown option {key!r} of the {strategy} grouping; valid choices: {valid}")
        params[key] = value
    return body, strategy, params, out


# ---------------------------------------------------------------- figures
def group_colours(k: int) -> np.ndarray:
    """``(k, 4)`` RGBA: distinct hues, alternating lightness so neighbouring groups differ."""
    import matplotlib

    hues = np.linspace(0, 1, k, endpoint=False)
    rgb = matplotlib.colors.hsv_to_rgb(np.stack([hues, np.full(k, 0.85), np.where(np.arange(k) % 2, 0.7, 1.0)], 1))
    return np.concatenate([rgb, np.ones((k, 1))], 1)


def render_groups(model, units: np.ndarray, group_index: np.ndarray, path: Path, size=(400, 500)) -> Path:
    """The body at rest, front and side views, each unit's tendon coloured by its group."""
    import imageio
    import mujoco

    colours = group_colours(int(group_index.max()) + 1)
    for unit, g in zip(units, group_index):
        if model.actuator_trntype[unit] == mujoco.mjtTrn.mjTRN_TENDON:
            model.tendon_rgba[model.actuator_trnid[unit, 0]] = colours[g]
    model.tendon_width[:] *= 2.0
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    pts = data.xpos[1:]
    lo, hi = pts.min(0), pts.max(0)
    width, height = size
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
    model.vis.global_.offheight = max(model.vis.global_.offheight, height)
    renderer = mujoco.Renderer(model, height, width)
    cam = mujoco.MjvCamera()
    cam.lookat[:] = (lo + hi) / 2
    cam.distance = 1.3 * float(np.max(hi - lo)) / (2 * np.tan(np.deg2rad(model.vis.global_.fovy) / 2)) + 0.3
    cam.elevation = -10
    views = []
    for azimuth in (90.0, 180.0):  # myo-sim bodies face +x: front, then the right side
        cam.azimuth = azimuth
        renderer.update_scene(data, cam)
        views.append(renderer.render().copy())
    renderer.close()
    imageio.imwrite(path, np.concatenate(views, 1))
    return path


def plot_similarity(similarity: np.ndarray, grouping, path: Path, title: str) -> Path:
    """The similarity matrix with units ordered by group and each group outlined."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    gi = grouping.group_index.numpy()
    order = np.argsort(gi, kind="stable")
    sim = similarity[np.ix_(order, order)]
    fig, ax = plt.subplots(figsize=(7, 6))
    im = ax.imshow(sim, cmap="viridis", vmin=max(0.0, float(sim.min())), vmax=1.0, interpolation="nearest")
    start = 0
    for size in np.bincount(gi[order]):
        ax.add_patch(matplotlib.patches.Rectangle((start - 0.5, start - 0.5), size, size, fill=False,
                                                  ec="white", lw=0.8))
        start += size
    if len(order) <= 80:
        names = [grouping.unit_names[i] for i in order]
        ax.set_xticks(range(len(order)), names, rotation=90, fontsize=5)
        ax.set_yticks(range(len(order)), names, fontsize=5)
    ax.set(title=title, xlabel="unit (ordered by group)", ylabel="unit (ordered by group)")
    fig.colorbar(im, ax=ax, label="mean windowed cosine similarity of unit lengths")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def summary(grouping, width: int = 100) -> str:
    """Group sizes and members, one group a line (wrapped)."""
    import textwrap

    sizes = np.bincount(grouping.group_index.numpy())
    lines = [f"{grouping.n} units in {grouping.k} groups; sizes: min {sizes.min()}, median {int(np.median(sizes))}, "
             f"max {sizes.max()}; singletons: {int((sizes == 1).sum())}"]
    for g in range(grouping.k):
        members = " ".join(grouping.members(g))
        lines.append(textwrap.fill(members, width, initial_indent=f"{grouping.names[g]} ({sizes[g]}): ",
                                   subsequent_indent="    "))
    return "\n".join(lines)


# ------------------------------------------------------------------- main
def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    os.environ.setdefault("MUJOCO_GL", "egl")
    body, strategy, params, out = parse_args(list(sys.argv[1:] if argv is None else argv))
    from sms.envs.body import load_body
    from sms.modules import dynsyn
    from sms.modules.grouping import make_grouping

    b = load_body(body)
    names, regions = b.muscle_names, b.muscle_regions
    model = dynsyn.compile_body(body)
    rollouts0 = dynsyn.ROLLOUTS
    try:
        grouping = make_grouping(strategy, names, regions, model=model, **params)
    except ValueError as exc:
        cli_error(f"{strategy} grouping of {body}: {exc}")
    similarity = grouping.meta.get("similarity")
    if similarity is None:
        settings = dynsyn.RolloutSettings()
        units = dynsyn.unit_indices(model, names)
        similarity = dynsyn.length_similarity(dynsyn.rollout_lengths(model, units, settings, 0), settings.window)
    text = summary(grouping)
    # write everything next to the output, then move it in place: no half-written output
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    grouping.save(tmp / "grouping.yaml")
    (tmp / "summary.txt").write_text(text + "\n")
    render_groups(model, dynsyn.unit_indices(model, names), grouping.group_index.numpy(), tmp / "body.png")
    plot_similarity(np.asarray(similarity), grouping, tmp / "similarity.png",
                    f"{body}: {strategy} grouping, K={grouping.k}")
    if out.exists():
        shutil.rmtree(out)
    os.replace(tmp, out)
    cached = "cached" if grouping.meta.get("cached") else f"{dynsyn.ROLLOUTS - rollouts0} rollouts"
    print(f"{body}: {strategy} grouping ({cached}); written to {out}/ (grouping.yaml, body.png, similarity.png)")
    print(text)
    return {"grouping": grouping, "out": out}


if __name__ == "__main__":
    main()
