"""Checkpoints: written atomically with a manifest, validated, the newest usable one found; the RNG
state they carry, the seed of a collection segment, and the replay buffer's contents.

A checkpoint ``<run_dir>/checkpoints/ckpt-<frames>/`` (:func:`write_checkpoint`) holds

* ``state.pt``: the trainer's state (networks, optimisers, counters, RNG states; see
  :meth:`sms.training.Trainer.save_checkpoint`);
* ``buffer/``: the replay buffer's filled rows (``rows/``, a memmap tensordict; not the empty
  capacity), its length (``meta.json``) and its writer's state (``writer/``, TorchRL's own
  ``Writer.dumps``: the cursor and the write count), :func:`save_buffer`;
* ``manifest.json``: size and sha256 of every other file, written last; then the directory is
  renamed into place, so a checkpoint without a verifying manifest is partial or corrupted
  (:func:`validate_checkpoint`) and :func:`latest_checkpoint` skips it.

Why not ``ReplayBuffer.dumps``: TorchRL 0.14's storage checkpointer writes the whole capacity of a
``LazyMemmapStorage`` (``replay_buffer.size`` rows, 1M by default, however few are filled: 393 MB
for 1000 transitions of 2 x 256 floats in a 200k buffer), every ``checkpoint.interval`` frames and
hashed by the manifest; and its ``loads`` cannot take fewer rows than the capacity.  So the rows are
written here and only the writer's state goes through TorchRL's ``dumps``/``loads``.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import pickle
import random
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sms import compat

log = logging.getLogger("sms.train")

MANIFEST = "manifest.json"


def rng_state() -> dict[str, Any]:
    """The global RNG states (torch, numpy, python; CUDA's when it is in use), for :func:`set_rng_state`.

    Only tensors, numbers and strings: numpy's state is stored as its parts (the key array as a tensor), so
    that a checkpoint loads with ``torch.load(weights_only=True)`` (no numpy object is unpickled)."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    state = {"torch": torch.get_rng_state(),
             "numpy": {"kind": str(kind), "keys": torch.from_numpy(np.asarray(keys, dtype=np.int64)),
                       "pos": int(pos), "has_gauss": int(has_gauss), "cached_gaussian": float(cached)},
             "python": random.getstate()}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state((n["kind"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"],
                         n["cached_gaussian"]))
    random.setstate(tuple(tuple(x) if isinstance(x, list) else x for x in state["python"]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def segment_seed(seed: int, stage: int, frames: int) -> int:
    """Seed of the env of the collection segment that starts at ``frames`` of ``stage``."""
    return int(np.random.SeedSequence([int(seed), int(stage), int(frames)]).generate_state(1)[0] % (2**31 - 1))


def save_buffer(buffer, path: Path) -> None:
    """Write the filled rows of ``buffer`` (memmap; not the empty capacity), its length and its writer's state."""
    n = len(buffer)
    buffer.storage.get(slice(0, n)).memmap(path / "rows", copy_existing=True)
    buffer.writer.dumps(path / "writer")
    (path / "meta.json").write_text(json.dumps({"len": n}))


def missing_reward_inputs(path: Path, kernel) -> list[str]:
    """The reward inputs of ``kernel`` that the rows saved at ``path`` (:func:`save_buffer`) lack: a buffer
    written by an sms whose task measured fewer (walk before ``keypoint_frame``) cannot be relabelled."""
    if kernel is None or not (path / "rows").is_dir():
        return []
    # (from the files, as load_buffer's size check reads them: load_memmap would zero-fill a short file)
    inputs = path / "rows" / "next" / "reward_inputs"
    return [k for k in kernel.inputs() if not (inputs / f"{k}.memmap").is_file()]


def load_buffer(buffer, path: Path) -> None:
    """Refill ``buffer`` from :func:`save_buffer`'s output: the rows in place, the writer's state restored."""
    from tensordict import TensorDict

    meta = json.loads((path / "meta.json").read_text())
    # (load_memmap silently zero-fills a short file: compare every file with its tensor's size first)
    sizes = {f.resolve(): f.stat().st_size for f in (path / "rows").rglob("*.memmap")}
    rows = TensorDict.load_memmap(path / "rows")
    for key, t in rows.items(True, True):
        name = getattr(t, "filename", None)
        if name is not None and sizes.get(Path(name).resolve()) != t.numel() * t.element_size():
            raise RuntimeError(f"{path}: {name} holds {sizes.get(Path(name).resolve())} bytes, its tensor "
                               f"{key} needs {t.numel() * t.element_size()}")
    buffer.empty()
    buffer.extend(rows)
    if (path / "writer").is_dir():
        buffer.writer.loads(path / "writer")
    else:  # a checkpoint written before the writer's own dumps were used: the cursor in meta.json
        compat.set_writer_cursor(buffer, meta["cursor"])
    if len(buffer) != meta["len"]:
        raise RuntimeError(f"{path}: restored {len(buffer)} transitions, expected {meta['len']}")


def write_checkpoint(run_dir: Path, frames: int, state: dict[str, Any], buffer=None, keep: int = 2) -> Path:
    """Write ``checkpoints/ckpt-<frames>`` of ``run_dir`` atomically and return it: ``state.pt``, ``buffer/``
    (:func:`save_buffer`; only with a ``buffer``), the manifest last, then a rename; the newest ``keep`` are kept."""
    ck_dir = Path(run_dir) / "checkpoints"
    ck_dir.mkdir(parents=True, exist_ok=True)
    pid = os.getpid()
    for stale in [*ck_dir.glob(".tmp-*"), *ck_dir.glob(".old-*")]:  # left by a killed process
        shutil.rmtree(stale, ignore_errors=True)
    final = ck_dir / f"ckpt-{frames}"
    tmp = ck_dir / f".tmp-{pid}-{frames}"
    tmp.mkdir()
    torch.save(state, tmp / "state.pt")
    if buffer is not None:
        save_buffer(buffer, tmp / "buffer")
    write_manifest(tmp)
    old = ck_dir / f".old-{pid}-{frames}"
    if final.exists():
        os.replace(final, old)
    os.replace(tmp, final)
    shutil.rmtree(old, ignore_errors=True)
    pointer_tmp = ck_dir / f".latest-{pid}"
    pointer_tmp.write_text(final.name)
    os.replace(pointer_tmp, ck_dir / "latest")
    for stale in checkpoint_dirs(run_dir)[:-max(1, int(keep))]:
        shutil.rmtree(stale, ignore_errors=True)
    return final


def load_tensors(path: Path) -> Any:
    """``torch.load`` of ``path`` on the CPU without executing code from the file (``weights_only=True``:
    tensors, containers, numbers and strings only).  A file that needs anything else (a pickled object:
    possibly a payload, or a checkpoint an sms before the safe format wrote) is one ``ValueError``."""
    try:
        return torch.load(path, weights_only=True, map_location="cpu")
    except pickle.UnpicklingError as e:
        found = next((line.split("GLOBAL", 1)[1].split()[0] for line in str(e).splitlines() if "GLOBAL" in line), "")
        raise ValueError(f"{path} is refused: it holds pickled objects{f' ({found})' if found else ''}, and sms "
                         f"loads only tensors, numbers and strings (weights_only); a checkpoint written by an "
                         f"older sms must be re-saved by that version") from None


def read_state(ck: Path) -> dict[str, Any]:
    """The ``state.pt`` of checkpoint ``ck`` (on the CPU; :func:`load_tensors`: no code runs from the file)."""
    return load_tensors(ck / "state.pt")


def sha256(path: Path) -> str:
    """The sha256 of a file's bytes (hex)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _files(ck: Path) -> list[str]:
    return sorted(str(f.relative_to(ck)) for f in ck.rglob("*") if f.is_file() and f.name != MANIFEST)


def write_manifest(ck: Path) -> None:
    """Write ``ck/manifest.json`` (size and sha256 of every other file): the last file of a checkpoint."""
    files = {rel: {"size": (ck / rel).stat().st_size, "sha256": sha256(ck / rel)} for rel in _files(ck)}
    tmp = ck / f".{MANIFEST}.tmp"
    with open(tmp, "w") as f:
        json.dump({"version": 1, "files": files}, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, ck / MANIFEST)


def validate_checkpoint(ck: Path) -> str | None:
    """Why checkpoint directory ``ck`` cannot be used (partial, corrupted), or None when it verifies."""
    m = ck / MANIFEST
    if not m.is_file():
        return "no manifest.json (partial write)"
    try:
        files = json.loads(m.read_text())["files"]
    except (ValueError, KeyError, TypeError) as e:
        return f"unreadable manifest.json ({type(e).__name__})"
    if "state.pt" not in files:
        return "manifest lists no state.pt"
    on_disk = set(_files(ck))
    missing, extra = sorted(set(files) - on_disk), sorted(on_disk - set(files))
    if missing:
        return f"missing file(s) {missing[:3]}"
    if extra:
        return f"unexpected file(s) {extra[:3]}"
    for rel, meta in files.items():
        if (ck / rel).stat().st_size != meta["size"]:
            return f"{rel} has {(ck / rel).stat().st_size} bytes, manifest says {meta['size']}"
        if sha256(ck / rel) != meta["sha256"]:
            return f"{rel} does not match its sha256"
    return None


def _frames_of(ck: Path) -> int | None:
    try:
        return int(ck.name.split("-", 1)[1])
    except (IndexError, ValueError):
        return None


def checkpoint_dirs(run_dir: Path) -> list[Path]:
    """Every ``ckpt-<frames>`` directory of ``run_dir``, oldest first (valid or not)."""
    ck = Path(run_dir) / "checkpoints"
    dirs = [p for p in ck.glob("ckpt-*") if p.is_dir() and _frames_of(p) is not None]
    return sorted(dirs, key=_frames_of)


def latest_checkpoint(run_dir: Path, set_aside: bool = False) -> Path | None:
    """The newest checkpoint of ``run_dir`` whose manifest verifies, or None.

    Newer ones that fail verification are skipped with a warning; with
    ``set_aside`` (and a usable one found) they are renamed ``corrupt-ckpt-<frames>``
    (kept for inspection, never chosen again, never in the way of new checkpoints).
    """
    skipped: list[Path] = []
    chosen = None
    for path in reversed(checkpoint_dirs(run_dir)):
        reason = validate_checkpoint(path)
        if reason is None:
            chosen = path
            break
        log.warning("checkpoint %s is unusable (%s): falling back to the previous one", path, reason)
        skipped.append(path)
    if set_aside and chosen is not None:
        for path in skipped:
            target = path.with_name(f"corrupt-{path.name}")
            shutil.rmtree(target, ignore_errors=True)
            os.replace(path, target)
    return chosen


