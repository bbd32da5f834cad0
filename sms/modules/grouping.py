"""Grouping strategies: which muscle-tendon units share a group action.

Each strategy in :data:`GROUPINGS` is a callable::

    strategy(muscle_names: list[str], regions: list[str] | None, **params) -> Grouping

``Grouping.group_index[i]`` is the group of unit ``i`` (the ``g`` of the action
refinement).  Strategies:

* ``none``: every unit its own group (K = N: flat SAC).
* ``anatomical``: the split units of one anatomical muscle form a group (the
  deltoid heads ``DELT1..3``, the multifidus fascicles of one level, the heads of
  biceps femoris or of sternocleidomastoid ...), never mixing sides.  Rules
  cover myo-sim's MyoBack, MyoArm and MyoLegs names and the neck and eye
  muscles that ``sms.envs.body`` adds; other names are their own group.
  With ``k=<int>``, groups of one functional compartment and side (and
  region, if given) are merged (smallest neighbouring pair first) until K
  groups remain.
* ``file``: read from a YAML/JSON mapping unit name -> group name (``path=``).
* ``dynsyn``: dynamical similarity of the unit lengths under random joint kicks,
  clustered with k-medoids into ``k`` groups (DynSyn; see :mod:`sms.modules.dynsyn`).
* ``dynsyn+anatomy``: the same clustering inside blocks of one side and one body
  region (``regions``), K split over the blocks in proportion to their sizes.
* ``synergy``: PCA of the same length trajectories into ``k`` components, each
  unit in the group of its dominant component.
* ``random``: units shuffled into groups of the same K and sizes as another
  strategy (``like=``, ``like_params=``): the control of an ablation.

The dynamical strategies take a ``model`` (a ``mujoco.MjModel``, a dm_control
``Physics`` or a body name) and cache their result on disk
(:class:`sms.modules.dynsyn.GroupingCache`).

Sides follow myo-sim names: suffix ``_r`` / ``_l``.  MyoArm's right-arm names
carry no suffix; an unsuffixed name whose ``_l`` twin is present is taken as
the right side (and one whose ``_r`` twin is present as the left), so
``DELT1`` and ``DELT1_l`` are never grouped.  Names without side or twin are
midline/unsided and never grouped with sided units either.  A prefix up to the
last ``/`` (attached sub-models) is ignored when parsing names.

Size: the registry and every strategy but DynSyn (``dynsyn.py``) in one module, each a short
function of the same signature, beside the file loader and the checks every strategy shares.
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np
import torch

from sms.registry import Registry


@dataclass(frozen=True)
class Grouping:
    """Unit -> group assignment: ``group_index`` (LongTensor N), ``names`` (K group names)."""

    group_index: torch.Tensor
    names: list[str]
    unit_names: list[str]
    #: what a strategy reports beside the labels (dynamical ones: ``similarity``, ``cached``, ...)
    meta: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self):
        gi = self.group_index
        if gi.dtype != torch.long or gi.ndim != 1 or gi.numel() != len(self.unit_names):
            raise ValueError("group_index must be a LongTensor with one entry per unit")
        if gi.numel() and (int(gi.min()) < 0 or int(gi.max()) >= len(self.names)):
            raise ValueError("group_index out of range of the group names")
        if torch.unique(gi).numel() != len(self.names):
            raise ValueError("every group must hold at least one unit")

    @property
    def k(self) -> int:
        return len(self.names)

    @property
    def n(self) -> int:
        return len(self.unit_names)

    def members(self, group: int | str) -> list[str]:
        g = self.names.index(group) if isinstance(group, str) else group
        return [u for u, gi in zip(self.unit_names, self.group_index.tolist()) if gi == g]

    def to_mapping(self) -> dict[str, str]:
        """Unit name -> group name (the format :func:`load_grouping_file` reads)."""
        return {u: self.names[g] for u, g in zip(self.unit_names, self.group_index.tolist())}

    def save(self, path: str | Path) -> None:
        """Write the unit -> group mapping as YAML (``.yaml``/``.yml``) or JSON."""
        path = Path(path)
        mapping = self.to_mapping()
        if path.suffix in (".yaml", ".yml"):
            import yaml

            path.write_text(yaml.safe_dump(mapping, sort_keys=False))
        else:
            path.write_text(json.dumps(mapping, indent=1))

    @classmethod
    def from_labels(cls, unit_names: Sequence[str], labels: Sequence[str]) -> "Grouping":
        """Groups from one label per unit, numbered in order of first appearance."""
        order: dict[str, int] = {}
        index = [order.setdefault(lab, len(order)) for lab in labels]
        return cls(torch.tensor(index, dtype=torch.long), list(order), list(unit_names))


Strategy = Callable[..., Grouping]
GROUPINGS: Registry[Strategy] = Registry("grouping strategy")


def needs_model(strategy: str) -> bool:
    """Whether ``strategy`` simulates the body (takes a ``model``: the dynamical strategies)."""
    import inspect

    return "model" in inspect.signature(GROUPINGS.get(strategy)).parameters


def make_grouping(strategy: str, muscle_names: Sequence[str], regions: Sequence[str] | None = None,
                  model=None, **params) -> Grouping:
    """Run the registered ``strategy`` on the unit names.

    ``model`` (a ``mujoco.MjModel``, a dm_control ``Physics`` or a body name) is
    handed to the strategies that simulate the body and ignored by the others.
    """
    import inspect

    fn = GROUPINGS.get(strategy)
    signature = inspect.signature(fn).parameters.values()
    options = [p.name for p in signature if p.name not in ("muscle_names", "regions", "model")
               and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]
    takes_any = any(p.kind is p.VAR_KEYWORD for p in signature)
    unknown = [] if takes_any else sorted(set(params) - set(options))
    if unknown:  # (an option the strategy does not take would otherwise be a TypeError deep in a run)
        raise ValueError(f"unknown grouping.params key(s) {unknown} for grouping {strategy!r}; "
                         f"valid choices: {', '.join(options) or '(none)'}")
    if needs_model(strategy):
        params["model"] = model
    return fn(list(muscle_names), None if regions is None else list(regions), **params)


@GROUPINGS.register("none")
def no_grouping(muscle_names: list[str], regions: list[str] | None = None) -> Grouping:
    """Every unit its own group: K = N, identity index (flat SAC)."""
    return Grouping(torch.arange(len(muscle_names)), list(muscle_names), list(muscle_names))


# ---- anatomical ----------------------------------------------------------------------
# (pattern on the side-less name, anatomical muscle or None for "the unit's own name", compartment)
# Compartments are functional: groups of one compartment and side may be merged to reach a target K.
_RULES: list[tuple[str, str | None, str]] = [
    # trunk (MyoBack / lumbar spine)
    (r"Ps_.*|psoas", "psoas_major", "hip_flexor"),
    (r"iliacus", None, "hip_flexor"),
    (r"rect_abd", "rectus_abdominis", "abdominal"),
    (r"EO\d+", "external_oblique", "abdominal"),
    (r"IO\d+", "internal_oblique", "abdominal"),
    (r"IL_L\d+", "iliocostalis_lumborum_pars_lumborum", "erector_spinae"),
    (r"IL_R\d+", "iliocostalis_lumborum_pars_thoracis", "erector_spinae"),
    (r"LTpT_.*", "longissimus_thoracis_pars_thoracis", "erector_spinae"),
    (r"LTpL_.*", "longissimus_thoracis_pars_lumborum", "erector_spinae"),
    (r"QL_(?P<layer>post|mid|ant)_.*", "quadratus_lumborum_{layer}", "quadratus_lumborum"),
    (r"MF_m(?P<level>\d+).*", "multifidus_m{level}", "multifidus"),
    # shoulder and arm (MyoArm)
    (r"DELT\d", "deltoid", "shoulder"),
    (r"PECM\d", "pectoralis_major", "shoulder"),
    (r"LAT\d", "latissimus_dorsi", "shoulder"),
    (r"TMAJ|CORB", None, "shoulder"),
    (r"SUPSP|INFSP|SUBSC|TMIN", None, "rotator_cuff"),
    (r"TRI(long|lat|med)", "triceps_brachii", "elbow_extensor"),
    (r"ANC", None, "elbow_extensor"),
    (r"BIC(long|short)", "biceps_brachii", "elbow_flexor"),
    (r"BRA|BRD", None, "elbow_flexor"),
    (r"SUP|PT|PQ", None, "forearm_rotator"),
    (r"FCR|FCU|PL", None, "wrist_flexor"),
    (r"ECRL|ECRB|ECU", None, "wrist_extensor"),
    (r"FDS\d", "flexor_digitorum_superficialis", "finger_flexor"),
    (r"FDP\d", "flexor_digitorum_profundus", "finger_flexor"),
    (r"FPL", None, "finger_flexor"),
    (r"EDC\d", "extensor_digitorum", "finger_extensor"),
    (r"EDM|EIP|EPL|EPB|APL", None, "finger_extensor"),
    (r"OP|RI\d|LU_RB\d|UI_UB\d", None, "hand_intrinsic"),
    # neck and eyes (added by sms.envs.body for SMS-Human)
    (r"sternocleidomastoid|cleidomastoid", "sternocleidomastoid", "neck_flexor"),  # sternal, clavicular heads
    (r"scalenus_(anterior|medius|posterior)|longus_colli", None, "neck_flexor"),
    (r"splenius_capitis|semispinalis_capitis|upper_trapezius|levator_scapulae", None, "neck_extensor"),
    (r"eye_\w+_(rectus|oblique)", None, "extraocular"),
    # hip and leg (MyoLegs)
    (r"glmax\d", "gluteus_maximus", "gluteal"),
    (r"glmed\d", "gluteus_medius", "gluteal"),
    (r"glmin\d", "gluteus_minimus", "gluteal"),
    (r"piri|tfl", None, "gluteal"),
    (r"addmag(Dist|Isch|Mid|Prox)", "adductor_magnus", "thigh_medial"),
    (r"addbrev|addlong|grac", None, "thigh_medial"),
    (r"recfem|vasint|vaslat|vasmed|sart", None, "thigh_anterior"),
    (r"bf(lh|sh)", "biceps_femoris", "thigh_posterior"),
    (r"semimem|semiten", None, "thigh_posterior"),
    (r"gas(lat|med)", "gastrocnemius", "leg_posterior"),
    (r"soleus|tibpost|fdl|fhl", None, "leg_posterior"),
    (r"tibant|edl|ehl", None, "leg_anterior"),
    (r"per(brev|long)", None, "leg_lateral"),
]
_COMPILED = [(re.compile(p), m, c) for p, m, c in _RULES]
_SIDE = re.compile(r"(?P<base>.+)_(?P<side>[rl])$")
UNKNOWN_COMPARTMENT = "other"  # prefix of the compartment of muscles no rule knows


def parse_unit(name: str, present: set[str] = frozenset()) -> tuple[str, str, str]:
    """``(anatomical muscle, side, compartment)`` of a unit name.

    ``present`` holds the (prefix-less) names of all units, used to infer the
    side of unsuffixed names from their ``_l`` / ``_r`` twins.
    """
    short = name.rsplit("/", 1)[-1]
    m = _SIDE.fullmatch(short)
    if m:
        base, side = m["base"], m["side"]
    else:
        base = short
        side = "r" if f"{short}_l" in present else "l" if f"{short}_r" in present else ""
    for pattern, muscle, compartment in _COMPILED:
        hit = pattern.fullmatch(base)
        if hit:
            return (base if muscle is None else muscle.format(**hit.groupdict())), side, compartment
    return base, side, f"{UNKNOWN_COMPARTMENT}:{base}"  # unknown muscles are never merged


def _group_name(muscle: str, side: str) -> str:
    return f"{muscle}_{side}" if side else muscle


@GROUPINGS.register("anatomical")
def anatomical_grouping(muscle_names: list[str], regions: list[str] | None = None, k: int | None = None) -> Grouping:
    """Units of one anatomical muscle and side form a group; ``k`` merges within compartment and side.

    ``regions`` (one body-region label per unit, e.g. the walker's
    ``muscle_regions``), when given, refine the merging: groups merge only
    within one region *and* one functional compartment; muscles no rule knows
    merge within their region and side.
    Without regions, unknown muscles are never merged.
    """
    if regions is not None and len(regions) != len(muscle_names):
        raise ValueError(f"{len(regions)} regions for {len(muscle_names)} units")
    present = {n.rsplit("/", 1)[-1] for n in muscle_names}
    parsed = [parse_unit(n, present) for n in muscle_names]
    labels = [_group_name(m, s) for m, s, _ in parsed]
    grouping = Grouping.from_labels(muscle_names, labels)
    if k is None:
        return grouping
    compartments = [c for _, _, c in parsed]
    if regions is not None:
        compartments = [r if c.startswith(UNKNOWN_COMPARTMENT + ":") else f"{r}/{c}"
                        for r, c in zip(regions, compartments)]
    buckets = {}
    for i, g in enumerate(grouping.group_index.tolist()):
        # a group's bucket is that of its first unit; groups never straddle sides
        buckets.setdefault(g, (compartments[i], parsed[i][1]))
    return _merge_to_k(grouping, buckets, int(k))


def _merge_to_k(grouping: Grouping, buckets: Mapping[int, tuple[str, str]], k: int) -> Grouping:
    """Merge groups sharing a bucket until ``k`` remain.

    Each step merges, over all buckets, the pair of neighbouring groups (in unit
    order: myo-sim lists related units together, e.g. one finger's intrinsics)
    with the fewest units in total; ties go to the earliest units.
    """
    n_buckets = len(set(buckets.values()))
    if not n_buckets <= k <= grouping.k:
        raise ValueError(
            f"target k={k} is out of reach: between {n_buckets} (one group per compartment and side) "
            f"and {grouping.k} (anatomical groups)"
        )
    members: dict[int, list[int]] = {g: [] for g in range(grouping.k)}
    for i, g in enumerate(grouping.group_index.tolist()):
        members[g].append(i)
    names = {g: grouping.names[g] for g in members}
    by_bucket: dict[tuple[str, str], list[int]] = {}
    for g in range(grouping.k):  # group ids follow first-unit order
        by_bucket.setdefault(buckets[g], []).append(g)
    for _ in range(grouping.k - k):
        best = None
        for groups in by_bucket.values():
            for j in range(len(groups) - 1):
                a, b = groups[j], groups[j + 1]
                cost = (len(members[a]) + len(members[b]), members[a][0])
                if best is None or cost < best[0]:
                    best = (cost, groups, j)
        _, groups, j = best
        keep, drop = groups[j], groups.pop(j + 1)
        members[keep] = sorted(members[keep] + members.pop(drop))
        names[keep] = f"{names[keep]}+{names.pop(drop)}"
    labels = [""] * grouping.n
    for g, units in members.items():
        for i in units:
            labels[i] = names[g]
    return Grouping.from_labels(grouping.unit_names, labels)


# ---- from a file ---------------------------------------------------------------------
def load_grouping_file(path: str | Path, muscle_names: Sequence[str]) -> Grouping:
    """Read a YAML/JSON mapping ``unit name -> group name`` for exactly the units ``muscle_names``.

    Raises ``ValueError`` naming the units the file lists that the model lacks,
    and the model's units the file does not assign.
    """
    import yaml

    path = Path(path)
    data = path.read_bytes()
    try:
        text = data.decode("utf-8")
        mapping = yaml.safe_load(text) if path.suffix in (".yaml", ".yml") else json.loads(text)
    except (UnicodeDecodeError, yaml.YAMLError, json.JSONDecodeError, RecursionError) as exc:
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise ValueError(f"{path}: not a {'YAML' if path.suffix in ('.yaml', '.yml') else 'JSON'} file "
                         f"({first})") from None
    if not isinstance(mapping, dict) or not all(isinstance(v, str) for v in mapping.values()):
        raise ValueError(f"{path}: expected a mapping of unit name -> group name")
    mapping = {str(k): v for k, v in mapping.items()}
    names = list(muscle_names)
    unknown = [u for u in mapping if u not in set(names)]
    missing = [u for u in names if u not in mapping]
    problems = []
    if unknown:
        problems.append(f"unknown units (not in the model): {', '.join(unknown)}")
    if missing:
        problems.append(f"units without a group: {', '.join(missing)}")
    if problems:
        raise ValueError(f"{path}: " + "; ".join(problems))
    return Grouping.from_labels(names, [mapping[u] for u in names])


@GROUPINGS.register("file")
def file_grouping(muscle_names: list[str], regions: list[str] | None = None, path: str | None = None) -> Grouping:
    """The grouping stored in a YAML/JSON file (``path``), checked against the unit names."""
    if path is None:
        raise ValueError("the 'file' grouping needs path=<yaml or json file> (grouping.params.path=, or "
                         "grouping.file= in training)")
    return load_grouping_file(path, muscle_names)


# ---- dynamical strategies (DynSyn) ---------------------------------------------------
def _rollout_settings(frames, frame_skip, kick_every, kick, window):
    from sms.modules.dynsyn import RolloutSettings

    return RolloutSettings(int(frames), int(frame_skip), int(kick_every), float(kick), int(window))


def _check_k(k, n: int) -> int:
    if k is None or isinstance(k, bool) or int(k) != k or not 1 <= int(k) <= n:
        raise ValueError(f"k must be an integer between 1 and {n} (the number of units), got {k!r}")
    return int(k)


def _sides_and_regions(muscle_names: list[str], regions: list[str] | None, model) -> list[tuple[str, str]]:
    """One ``(region, side)`` block per unit; regions from the body when none are given."""
    if regions is None and isinstance(model, str):
        from sms.envs.body import load_body

        body = load_body(model)
        if body.muscle_names == list(muscle_names):
            regions = body.muscle_regions
    if regions is not None and len(regions) != len(muscle_names):
        raise ValueError(f"{len(regions)} regions for {len(muscle_names)} units")
    present = {n.rsplit("/", 1)[-1] for n in muscle_names}
    sides = [parse_unit(n, present)[1] for n in muscle_names]
    return [("" if regions is None else regions[i], sides[i]) for i in range(len(muscle_names))]


def _from_labels(muscle_names: list[str], labels: Sequence[int]) -> Grouping:
    """Groups from integer labels, each named after its first unit (``g<i>:<unit>``)."""
    first: dict[int, str] = {}
    for u, lab in zip(muscle_names, labels):
        first.setdefault(int(lab), u.rsplit("/", 1)[-1])
    names = {lab: f"g{i}:{u}" for i, (lab, u) in enumerate(first.items())}
    return Grouping.from_labels(muscle_names, [names[int(lab)] for lab in labels])


def dynamical_grouping(strategy: str, muscle_names: list[str], model, settings: dict, compute,
                       cache: bool = True, cache_dir: str | None = None) -> tuple[Grouping, dict]:
    """Load ``strategy``'s grouping from the cache or ``compute(model, units) -> (labels, similarity, info)``.

    Returns the grouping and the cache entry (``similarity``: the unit-by-unit
    similarity the labels came from, ``info``: what the computation reports).
    """
    from sms.modules import dynsyn

    if model is None:
        raise ValueError(f"the {strategy!r} grouping simulates the body: pass model= (an MjModel or a body name)")
    mj = dynsyn.resolve_model(model)
    units = dynsyn.unit_indices(mj, muscle_names)
    store = dynsyn.GroupingCache(cache_dir)
    key = store.key(mj, muscle_names, strategy, settings)
    entry = store.load(key) if cache else None
    hit = entry is not None and entry.get("unit_names") == list(muscle_names)
    if not hit:
        labels, similarity, info = compute(mj, units)
        entry = {"strategy": strategy, "settings": settings, "unit_names": list(muscle_names),
                 "labels": [int(v) for v in labels], "info": info, "key": key}
        if cache:
            store.store(key, entry, similarity)
        entry["similarity"] = similarity
    entry["cached"] = hit
    grouping = _from_labels(muscle_names, entry["labels"])
    grouping.meta.update(entry)
    return grouping, entry


def _dynsyn(strategy, muscle_names, model, blocks, k, seeds, rollout, cache, cache_dir):
    from sms.modules import dynsyn

    n = len(muscle_names)
    k = _check_k(k, n)
    if int(seeds) < 1:
        raise ValueError(f"seeds must be a positive integer, got {seeds!r}")
    if blocks is not None:
        dynsyn.split_k([list(blocks).count(b) for b in dict.fromkeys(blocks)], k)  # fail before rolling out
    settings = {"k": k, "seeds": int(seeds), **rollout.__dict__,
                "blocks": None if blocks is None else [list(b) for b in blocks]}

    def compute(mj, units):
        partitions, sims = [], []
        for seed in range(int(seeds)):
            sim = dynsyn.length_similarity(dynsyn.rollout_lengths(mj, units, rollout, seed), rollout.window)
            sims.append(sim)
            partitions.append(dynsyn.cluster(sim, k, seed, blocks))
        labels, count = dynsyn.most_frequent_partition(partitions)
        winner = next(i for i, p in enumerate(partitions) if np.array_equal(dynsyn.canonical(p), labels))
        return labels, sims[winner], {"agreement": count / int(seeds), "seed": winner}

    return dynamical_grouping(strategy, muscle_names, model, settings, compute, cache, cache_dir)


@GROUPINGS.register("dynsyn")
def dynsyn_grouping(muscle_names: list[str], regions: list[str] | None = None, model=None, k: int = 20,
                    seeds: int = 5, frames: int = 2000, frame_skip: int = 5, kick_every: int = 10,
                    kick: float = 2.0, window: int = 100, cache: bool = True,
                    cache_dir: str | None = None) -> Grouping:
    """DynSyn: k-medoids on the windowed length similarity, the most frequent partition over ``seeds``."""
    rollout = _rollout_settings(frames, frame_skip, kick_every, kick, window)
    return _dynsyn("dynsyn", muscle_names, model, None, k, seeds, rollout, cache, cache_dir)[0]


@GROUPINGS.register("dynsyn+anatomy")
def dynsyn_anatomy_grouping(muscle_names: list[str], regions: list[str] | None = None, model=None, k: int = 20,
                            seeds: int = 5, frames: int = 2000, frame_skip: int = 5, kick_every: int = 10,
                            kick: float = 2.0, window: int = 100, cache: bool = True,
                            cache_dir: str | None = None) -> Grouping:
    """DynSyn inside blocks of one body region and one side: no group mixes sides or regions.

    Regions are the walker's ``muscle_regions`` (``leg_r``, ``back``, ``neck`` ...;
    read from the body when ``model`` is a body name and none are given); sides
    follow the names (see :func:`parse_unit`).  K is split over the blocks in
    proportion to their sizes (at least one group per block).
    """
    rollout = _rollout_settings(frames, frame_skip, kick_every, kick, window)
    blocks = _sides_and_regions(muscle_names, regions, model)
    return _dynsyn("dynsyn+anatomy", muscle_names, model, blocks, k, seeds, rollout, cache, cache_dir)[0]


def varimax(loadings: np.ndarray, iters: int = 100, tol: float = 1e-8) -> np.ndarray:
    """Varimax rotation of ``(N, k)`` loadings (Kaiser 1958): each component loads on few units."""
    n, k = loadings.shape
    rot = np.eye(k)
    crit = 0.0
    for _ in range(iters):
        lam = loadings @ rot
        u, s, vt = np.linalg.svd(loadings.T @ (lam ** 3 - lam @ np.diag((lam ** 2).sum(0)) / n))
        rot = u @ vt
        if s.sum() < crit * (1 + tol):
            break
        crit = s.sum()
    return loadings @ rot


def synergy_labels(lengths: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """PCA of the min-max normalised lengths into ``k`` components: each unit in its dominant one.

    The ``k`` leading loadings (scaled by their singular values) are varimax-rotated
    so that each component loads on few units; a unit's dominant component has
    the largest absolute rotated loading.  A component no unit prefers gets the
    unit (with the units of the same loadings) that prefers it most among those
    of groups with other units, so exactly ``k`` groups come out.  Returns labels and the ``(N, k)`` |loadings|.
    """
    x = np.asarray(lengths, dtype=np.float64)
    span = x.max(0) - x.min(0)
    x = np.where(span > 0, (x - x.min(0)) / np.where(span > 0, span, 1.0), 0.0)
    x = x - x.mean(0)
    _, s, vt = np.linalg.svd(x, full_matrices=False)
    w = np.abs(varimax(vt[:k].T * s[:k]))  # (N, k)
    labels = w.argmax(1)
    unit = w / np.maximum(np.linalg.norm(w, axis=1, keepdims=True), 1e-12)
    for c in range(k):
        if (labels == c).any():
            continue
        # candidates move with their twins (units of the same loading direction), leaving no group empty
        twins = [np.flatnonzero((labels == labels[i]) & np.all(np.abs(unit - unit[i]) < 1e-9, axis=1))
                 for i in range(len(labels))]
        sizes = np.bincount(labels, minlength=k)
        movable = np.asarray([i for i in range(len(labels)) if sizes[labels[i]] > len(twins[i])])
        if movable.size == 0:
            raise ValueError(f"the lengths have fewer than k={k} distinct synergies; lower k")
        i = movable[np.argmax(w[movable, c] / np.maximum(w[movable, labels[movable]], 1e-12))]
        labels[twins[i]] = c
    return labels, w


@GROUPINGS.register("synergy")
def synergy_grouping(muscle_names: list[str], regions: list[str] | None = None, model=None, k: int = 20,
                     seed: int = 0, frames: int = 2000, frame_skip: int = 5, kick_every: int = 10,
                     kick: float = 2.0, window: int = 100, cache: bool = True,
                     cache_dir: str | None = None) -> Grouping:
    """Synergies as principal components of the unit lengths (same rollout as ``dynsyn``)."""
    from sms.modules import dynsyn

    k = _check_k(k, len(muscle_names))
    rollout = _rollout_settings(frames, frame_skip, kick_every, kick, window)
    settings = {"k": k, "seed": int(seed), **rollout.__dict__}

    def compute(mj, units):
        lengths = dynsyn.rollout_lengths(mj, units, rollout, int(seed))
        labels, _ = synergy_labels(lengths, k)
        return dynsyn.canonical(labels), dynsyn.length_similarity(lengths, rollout.window), {}

    return dynamical_grouping("synergy", muscle_names, model, settings, compute, cache, cache_dir)[0]


@GROUPINGS.register("random")
def random_grouping(muscle_names: list[str], regions: list[str] | None = None, model=None, like: str = "dynsyn",
                    like_params: Mapping | None = None, seed: int = 0) -> Grouping:
    """Units shuffled into groups with the K and the sizes of strategy ``like`` (its ``like_params``)."""
    if like == "random":
        raise ValueError("random grouping: like= must name another strategy, not 'random'")
    reference = make_grouping(like, muscle_names, regions, model=model, **dict(like_params or {}))
    sizes = torch.bincount(reference.group_index, minlength=reference.k).tolist()
    order = np.random.default_rng(int(seed)).permutation(len(muscle_names))
    labels = np.empty(len(muscle_names), dtype=np.int64)
    start = 0
    for g, size in enumerate(sizes):
        labels[order[start:start + size]] = g
        start += size
    names = {g: f"r{g}" for g in range(reference.k)}
    return Grouping.from_labels(muscle_names, [names[int(v)] for v in labels])
