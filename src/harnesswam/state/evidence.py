"""The evidence store M^evidence: keyframes addressed by id, bounded in memory, spilled to disk least-recent first.

Payloads are opaque (bytes, numpy arrays, anything picklable); metadata always stays in memory. When the store
holds more than `max_items` payloads or `max_bytes` of them, the least recently used payloads leave memory: with a
`spill_dir` they are written there (one file per item, written to a temporary name and renamed) and reload
transparently on `get`; without one they are dropped, their metadata is kept and `get` raises
`EvidenceUnavailableError` naming the id. A payload larger than `max_bytes` on its own never stays in memory (it
goes straight to disk, or is dropped) and evicts nothing. This class is the only place in `state/` that touches
the disk, and only inside the directory it is given.
"""

from __future__ import annotations

import enum
import hashlib
import json
import pickle
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harnesswam._io import atomic_output
from harnesswam.errors import UserError

FORMAT = "harnesswam.evidence/v1"


class EvidenceError(UserError):
    """An unknown or duplicate evidence id, bad metadata, or a broken spill directory."""


class EvidenceUnavailableError(EvidenceError):
    """The payload was dropped from memory (no spill directory) or its spill file is gone."""


class Location(enum.StrEnum):
    """Where an item's payload is."""

    MEMORY = "memory"  # in memory (and possibly also on disk)
    DISK = "disk"  # only in its spill file
    DROPPED = "dropped"  # gone; only the metadata remains


@dataclass(frozen=True)
class EvidenceMeta:
    """Metadata of one evidence item (kept in memory even when the payload is spilled)."""

    id: str
    step: int  # control step at which it was captured
    kind: str = "keyframe"
    size: int = 0  # payload size in bytes (what the memory bound counts)
    info: Mapping[str, Any] = field(default_factory=dict)  # JSON-compatible extras: view, node, event, caption

    def __post_init__(self) -> None:
        if not isinstance(self.id, str) or not self.id.strip():
            raise EvidenceError(f"evidence id must be a non-empty string, got {self.id!r}")
        for name in ("step", "size"):
            value = getattr(self, name)
            if type(value) is not int or value < 0:
                raise EvidenceError(f"evidence {self.id!r}: {name} must be a non-negative integer, got {value!r}")
        if not isinstance(self.kind, str) or not self.kind:
            raise EvidenceError(f"evidence {self.id!r}: kind must be a non-empty string, got {self.kind!r}")
        if not isinstance(self.info, Mapping):
            raise EvidenceError(f"evidence {self.id!r}: info must be an object, got {self.info!r}")
        try:
            info = json.loads(json.dumps(dict(self.info), allow_nan=False))
        except (TypeError, ValueError) as exc:
            raise EvidenceError(f"evidence {self.id!r}: info must be JSON-compatible ({exc})") from None
        object.__setattr__(self, "info", info)

    def to_json(self) -> dict[str, Any]:
        """The JSON object of this metadata."""
        return {"id": self.id, "step": self.step, "kind": self.kind, "size": self.size, "info": dict(self.info)}


class EvidenceStore:
    """Keyframes by id with an LRU memory bound and an optional spill directory."""

    def __init__(
        self, max_items: int | None = None, max_bytes: int | None = None, spill_dir: str | Path | None = None
    ) -> None:
        for name, bound in (("max_items", max_items), ("max_bytes", max_bytes)):
            if bound is not None and (type(bound) is not int or bound < 0):
                raise EvidenceError(f"{name} must be a non-negative integer or None, got {bound!r}")
        self.max_items = max_items
        self.max_bytes = max_bytes
        self.spill_dir = Path(spill_dir) if spill_dir is not None else None
        self._meta: dict[str, EvidenceMeta] = {}
        self._memory: OrderedDict[str, Any] = OrderedDict()  # least recently used first
        self._on_disk: set[str] = set()
        self._memory_bytes = 0

    # -- adding and reading -------------------------------------------------------------------------------------

    def add(
        self, evidence_id: str, payload: Any, step: int, kind: str = "keyframe", info: Mapping[str, Any] | None = None
    ) -> EvidenceMeta:
        """Store a payload under a new id; may spill or drop older payloads to respect the bound."""
        if isinstance(evidence_id, str) and evidence_id in self._meta:
            raise EvidenceError(f"evidence id {evidence_id!r} is already stored")
        meta = EvidenceMeta(evidence_id, step, kind, _size(payload), info or {})
        self._meta[evidence_id] = meta
        self._hold(evidence_id, payload)
        return meta

    def get(self, evidence_id: str) -> Any:
        """The payload (reloaded from disk if spilled); marks it most recently used."""
        self.meta(evidence_id)
        if evidence_id in self._memory:
            self._memory.move_to_end(evidence_id)
            return self._memory[evidence_id]
        if evidence_id not in self._on_disk:
            raise EvidenceUnavailableError(
                f"evidence {evidence_id!r} was dropped from memory (the store has no spill directory)"
            )
        payload = self._read(evidence_id)
        self._hold(evidence_id, payload)
        return payload

    def meta(self, evidence_id: str) -> EvidenceMeta:
        """The metadata of one item; `EvidenceError` if the id is unknown."""
        if evidence_id not in self._meta:
            raise EvidenceError(f"unknown evidence id {evidence_id!r}")
        return self._meta[evidence_id]

    def location(self, evidence_id: str) -> Location:
        """Where the payload of this item is now."""
        self.meta(evidence_id)
        if evidence_id in self._memory:
            return Location.MEMORY
        return Location.DISK if evidence_id in self._on_disk else Location.DROPPED

    def ids(self, kind: str | None = None) -> tuple[str, ...]:
        """Ids in insertion order (optionally of one kind)."""
        return tuple(i for i, m in self._meta.items() if kind is None or m.kind == kind)

    def in_memory(self) -> tuple[str, ...]:
        """Ids whose payload is in memory, least recently used first."""
        return tuple(self._memory)

    @property
    def memory_bytes(self) -> int:
        """Total size of the payloads held in memory."""
        return self._memory_bytes

    def __contains__(self, evidence_id: object) -> bool:
        return evidence_id in self._meta

    def __len__(self) -> int:
        return len(self._meta)

    # -- persistence --------------------------------------------------------------------------------------------

    def persist(self) -> None:
        """Write every in-memory payload to the spill directory, so `to_json` describes a store that reopens whole."""
        if self.spill_dir is None:
            raise EvidenceError("persist needs a spill directory")
        for evidence_id, payload in self._memory.items():
            if evidence_id not in self._on_disk:
                self._write(evidence_id, payload)

    def to_json(self) -> dict[str, Any]:
        """The index: bounds and each item's metadata and location (payloads stay in memory or in spill files)."""
        return {
            "format": FORMAT,
            "max_items": self.max_items,
            "max_bytes": self.max_bytes,
            "items": [{**m.to_json(), "on_disk": i in self._on_disk} for i, m in self._meta.items()],
        }

    @classmethod
    def from_json(cls, data: Any, spill_dir: str | Path | None = None) -> EvidenceStore:
        """Reopen a store from its index; items not on disk come back as dropped, spill files must exist."""
        if not isinstance(data, Mapping) or set(data) != {"format", "max_items", "max_bytes", "items"}:
            raise EvidenceError("evidence index must be an object with keys format, max_items, max_bytes, items")
        if data["format"] != FORMAT:
            raise EvidenceError(f"evidence index: format must be {FORMAT!r}, got {data['format']!r}")
        if not isinstance(data["items"], list):
            raise EvidenceError("evidence index: items must be a list")
        store = cls(data["max_items"], data["max_bytes"], spill_dir)
        for item in data["items"]:
            if not isinstance(item, Mapping) or set(item) != {"id", "step", "kind", "size", "info", "on_disk"}:
                raise EvidenceError(f"evidence index: malformed item {item!r}")
            meta = EvidenceMeta(item["id"], item["step"], item["kind"], item["size"], item["info"])
            if meta.id in store._meta:
                raise EvidenceError(f"evidence index: duplicate id {meta.id!r}")
            store._meta[meta.id] = meta
            if item["on_disk"]:
                if store.spill_dir is None or not store._path(meta.id).is_file():
                    raise EvidenceUnavailableError(f"evidence {meta.id!r}: spill file missing in {store.spill_dir}")
                store._on_disk.add(meta.id)
        return store

    # -- internals ----------------------------------------------------------------------------------------------

    def _hold(self, evidence_id: str, payload: Any) -> None:
        """Keep a payload in memory as most recently used, evicting others; one larger than the bound stays out."""
        self._memory[evidence_id] = payload
        if self.max_bytes is not None and self._meta[evidence_id].size > self.max_bytes:
            self._memory_bytes += self._meta[evidence_id].size
            self._evict(evidence_id)
            return
        self._memory_bytes += self._meta[evidence_id].size
        while self._memory and self._over_bound():
            self._evict(next(iter(self._memory)))

    def _over_bound(self) -> bool:
        too_many = self.max_items is not None and len(self._memory) > self.max_items
        return too_many or (self.max_bytes is not None and self._memory_bytes > self.max_bytes)

    def _evict(self, evidence_id: str) -> None:
        payload = self._memory.pop(evidence_id)
        self._memory_bytes -= self._meta[evidence_id].size
        if self.spill_dir is not None and evidence_id not in self._on_disk:
            self._write(evidence_id, payload)

    def _path(self, evidence_id: str) -> Path:
        assert self.spill_dir is not None
        return self.spill_dir / (hashlib.sha256(evidence_id.encode("utf-8")).hexdigest()[:40] + ".pkl")

    def _write(self, evidence_id: str, payload: Any) -> None:
        assert self.spill_dir is not None
        self.spill_dir.mkdir(parents=True, exist_ok=True)
        with atomic_output(self._path(evidence_id), force=True) as tmp, tmp.open("wb") as fh:  # a stale file is ours
            pickle.dump((evidence_id, payload), fh, protocol=pickle.HIGHEST_PROTOCOL)
        self._on_disk.add(evidence_id)

    def _read(self, evidence_id: str) -> Any:
        path = self._path(evidence_id)
        try:
            with path.open("rb") as fh:
                stored_id, payload = pickle.load(fh)  # a file this store wrote itself
        except FileNotFoundError:
            raise EvidenceUnavailableError(f"evidence {evidence_id!r}: spill file {path} is missing") from None
        if stored_id != evidence_id:
            raise EvidenceError(f"evidence {evidence_id!r}: spill file {path} holds {stored_id!r}")
        return payload


def _size(payload: Any) -> int:
    """Bytes a payload occupies: len of bytes-like, `nbytes` of arrays, else its pickled size."""
    if isinstance(payload, (bytes, bytearray)):
        return len(payload)
    if isinstance(payload, memoryview):
        return payload.nbytes
    nbytes = getattr(payload, "nbytes", None)
    if isinstance(nbytes, int):
        return nbytes
    return len(pickle.dumps(payload, protocol=pickle.HIGHEST_PROTOCOL))
