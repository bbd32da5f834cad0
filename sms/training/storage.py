"""The replay buffer's storage: TorchRL's lazy storages, holding each transition as a few packed rows.

A walk transition on ``myolegs`` is 78 tensors (observations and next observations per sense, actions,
reward inputs and terms, flags): TorchRL's ``LazyMemmapStorage`` keeps one memory-mapped tensor per entry,
and sampling a batch indexes every one of them through ``MemoryMappedTensor.__getitem__`` (a Python
wrapper that tracks file names and indices): 6.6 ms of a walk update's 20 at batch 128 on one CPU thread,
more than the critics' forward.  :class:`PackedMemmapStorage` and :class:`PackedTensorStorage` are those
storages with a layout in front: on the first write the entries are grouped by dtype, and every write
concatenates each group into one ``(batch, width)`` row block (one memmap, or one in-memory tensor, per
dtype: three for a walk transition); a read indexes the blocks and hands back the same nested tensordict,
its entries views of the blocks (``split`` along the row, ``view`` to the entry's shape).

What a caller sees is unchanged: the same keys, shapes, dtypes and values from ``get``/``buffer[...]``,
the same sampler, writer and cursor (the blocks have the storage's batch dimension), the same checkpoint
contents (:mod:`sms.training.checkpoint` reads rows through ``get`` and writes them through ``extend``).
Only TorchRL's own ``state_dict``/``dumps`` of the storage hold the blocks, under the keys ``packed.<dtype>``.

A transition with a non-tensor entry, or a write whose entries differ from the first write's, raises:
one layout per buffer, like TorchRL's storages (which cannot take a new key after the first write either).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase, is_tensor_collection
from torchrl.data import LazyMemmapStorage, LazyTensorStorage

from sms.compat import new_tensordict


def _is_leaf(cls: type) -> bool:
    # every entry but a nested tensordict is a leaf, a non-tensor one too (so that it is refused, not dropped)
    return not issubclass(cls, TensorDictBase)


@dataclass(frozen=True)
class _Entry:
    key: tuple[str, ...]
    shape: tuple[int, ...]  # the entry's shape after the batch dimensions
    width: int


class Layout:
    """Where each entry of a transition lives in the packed blocks: ``blocks[dtype]`` lists the entries of
    that dtype in row order."""

    def __init__(self, sample: TensorDictBase, batch_dims: int):
        blocks: dict[torch.dtype, list[_Entry]] = {}
        for key, value in sample.items(include_nested=True, leaves_only=True, is_leaf=_is_leaf):
            if not isinstance(value, torch.Tensor) or is_tensor_collection(value):
                raise TypeError(f"the replay buffer stores tensors only; entry {key!r} is a "
                                f"{type(value).__name__}")
            key = (key,) if isinstance(key, str) else tuple(key)
            shape = tuple(value.shape[batch_dims:])
            blocks.setdefault(value.dtype, []).append(_Entry(key, shape, math.prod(shape)))
        self.blocks = blocks
        self.keys = frozenset(e.key for entries in blocks.values() for e in entries)

    @staticmethod
    def block_name(dtype: torch.dtype) -> str:
        return "packed." + str(dtype).removeprefix("torch.")

    def pack(self, data: TensorDictBase) -> TensorDict:
        """One ``(*batch, width)`` tensor per dtype, named :meth:`block_name`."""
        batch = data.batch_size
        keys = {((k,) if isinstance(k, str) else tuple(k)) for k in data.keys(True, True, is_leaf=_is_leaf)}
        if keys != self.keys:
            extra, missing = sorted(map(str, keys - self.keys)), sorted(map(str, self.keys - keys))
            raise KeyError(f"a transition's entries differ from the buffer's first: extra {extra}, missing "
                           f"{missing}")
        out = {}
        for dtype, entries in self.blocks.items():
            parts = [data.get(e.key).reshape(*batch, e.width) for e in entries]
            out[self.block_name(dtype)] = parts[0] if len(parts) == 1 else torch.cat(parts, dim=-1)
        return TensorDict(out, batch_size=batch, device=data.device)

    def unpack(self, packed: TensorDictBase) -> TensorDict:
        """The nested transition, every entry a view of its block."""
        batch = packed.batch_size
        tree: dict[str, Any] = {}
        for dtype, entries in self.blocks.items():
            block = packed.get(self.block_name(dtype))
            parts = block.split([e.width for e in entries], dim=-1) if len(entries) > 1 else (block,)
            for e, part in zip(entries, parts):
                node = tree
                for name in e.key[:-1]:
                    node = node.setdefault(name, {})
                node[e.key[-1]] = part.view((*batch, *e.shape))
        return new_tensordict(tree, packed.device, batch)  # (views of the blocks: no entry to re-check)


class _Packed:
    """The packing in front of a TorchRL lazy storage (a mixin: the storage's ``set``/``get`` see blocks)."""

    layout: Layout | None = None

    def set(self, cursor, data, *, set_cursor: bool = True):
        if not is_tensor_collection(data):
            raise TypeError(f"{type(self).__name__} stores tensordicts, got {type(data).__name__}")
        if self.layout is None:
            self.layout = Layout(data, data.batch_dims)
        return super().set(cursor, self.layout.pack(data), set_cursor=set_cursor)

    def get(self, index):
        packed = super().get(index)
        return self.layout.unpack(packed)

    def __getstate__(self):
        state = super().__getstate__()
        state["layout"] = self.layout
        return state

    def __setstate__(self, state):
        layout = state.pop("layout", None)
        super().__setstate__(state)
        self.layout = layout


class PackedMemmapStorage(_Packed, LazyMemmapStorage):
    """``LazyMemmapStorage`` of packed rows (module docstring): one memmap file per dtype."""


class PackedTensorStorage(_Packed, LazyTensorStorage):
    """``LazyTensorStorage`` of packed rows (module docstring): one in-memory tensor per dtype."""


# ------------------------------------------------------------------ sizing
def transition_bytes(env, n_groups: int, n_units: int) -> int:
    """Bytes of one stored transition of ``env`` (a TorchRL env; batched ones per world): every entry of its fake
    step (observations, state, reward inputs and terms, flags, the excitation; each again under ``next``), plus
    the policy's group and unit actions; the collector's few bookkeeping entries are left out (8-16 bytes)."""
    fake = env.fake_tensordict()
    per_world = max(1, fake.batch_size.numel())
    total = sum(v.element_size() * v.numel() for v in fake.values(True, True) if isinstance(v, torch.Tensor))
    return int(total // per_world) + 4 * (int(n_groups) + int(n_units))


def free_bytes(device: str | torch.device) -> int | None:
    """Memory free for a new tensor on ``device``: a CUDA device's free memory, or the host's available memory
    (``MemAvailable`` of ``/proc/meminfo``); ``None`` where it cannot be read."""
    device = torch.device(device)
    if device.type == "cuda":
        return int(torch.cuda.mem_get_info(device)[0])
    if device.type != "cpu":
        return None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def check_buffer_fits(size: int, device: str | None, row_bytes: int, free: int | None, scratch_dir=None) -> str | None:
    """Refuse (``ValueError``, one line naming the valid sizes and the way out) an in-memory buffer whose
    capacity, which TorchRL's storage allocates at its first write, would take more than 80 % of the free
    memory ``free`` of ``device``; for a memmap (``device`` None) return a warning when the full file would not
    fit on its disk (it is sparse: it grows as the buffer fills), else None."""
    need = int(size) * int(row_bytes)
    if device is None:
        if scratch_dir is None:
            return None
        import shutil

        disk = shutil.disk_usage(scratch_dir).free
        if need > disk:
            return (f"a full replay buffer (replay_buffer.size={size} x {row_bytes:,} bytes = {need / 1e9:.1f} GB) "
                    f"would not fit on the {disk / 1e9:.1f} GB free under {scratch_dir}; it fills as it trains")
        return None
    if free is None or need <= 0.8 * free:
        return None
    fits = max(1, int(0.8 * free) // max(1, row_bytes))
    raise ValueError(f"replay_buffer.size={size} transitions of {row_bytes:,} bytes ({need / 1e9:.1f} GB) do not fit "
                     f"in 80 % of the {free / 1e9:.1f} GB free on {device}; valid choices: replay_buffer.size <= {fits}, "
                     f"or replay_buffer.device=null (a memmap on disk)")
