"""The manifest of an evaluation, ``out/evaluation.json``: what was run and on what, written when it starts.

It holds the resolved options (`config`: tasks, methods, ablations, the seeds of each method and ablation, the
episode options such as image size, failures and reasoner, the progress checkpoint and the seeds it was trained
on), how the episodes were run (`run`: executor, workers), the git revision of the source tree (with a dirty
flag; null outside a git checkout), python and platform, the versions of harnesswam, mujoco, torch and numpy
(null when absent) and the UTC start time.

`start(out, config, run, resume=...)` writes it atomically. On ``--resume`` the stored `config` must equal this
run's, or the resume is refused naming the first field that differs; the original start time and environment
are kept and this run's executor, workers, revision and time are appended under `resumes`. How the episodes are
run may change on a resume (the same seeds give the same results under every executor); what they are may not.
A first resume of an evaluation that has none writes one, once its results log is seen to hold only episodes of
this `config`; a new evaluation never replaces the manifest of a log that holds results.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import platform
import re
import subprocess
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from harnesswam.errors import UserError

FORMAT = "harnesswam.evaluation/v1"
MANIFEST = "evaluation.json"
PACKAGES = ("harnesswam", "mujoco", "torch", "numpy")
SHIPPED_CHECKPOINT = Path(__file__).resolve().parents[1] / "progress" / "checkpoints" / "tabletop.pt"  # its SHIPPED
_NOT_OPTIONS = ("trace_dir", "monitors")  # EpisodeOptions fields that say where or how, not what


def resolved_config(
    specs: Sequence[Any],
    options: Any,
    checkpoint: Path | None,
    training_seeds: Sequence[int] | None,
    progress_signal: str | None = None,
) -> dict[str, Any]:
    """The `config` of an evaluation of `specs` (`eval.episodes.EpisodeSpec`s) under `options` (`EpisodeOptions`):
    JSON values only, so that a stored manifest compares equal to a freshly resolved one. `progress_signal` names a
    progress signal that is no estimator (LIBERO's labelled oracle progress): no checkpoint is recorded then."""
    tasks: list[str] = []
    seeds: dict[str, list[int]] = {}
    methods: list[str] = []
    ablations: list[str] = []
    for s in specs:
        if s.task not in tasks:
            tasks.append(s.task)
        group = s.method if not s.ablation else f"{s.method}/{s.ablation}"
        if s.ablation and s.ablation not in ablations:
            ablations.append(s.ablation)
        elif not s.ablation and s.method not in methods:
            methods.append(s.method)
        if s.seed not in seeds.setdefault(group, []):
            seeds[group].append(s.seed)
    episode = {f.name: _jsonable(getattr(options, f.name)) for f in dataclasses.fields(options) if f.name not in
               _NOT_OPTIONS}  # fmt: skip
    return {
        "tasks": tasks,
        "methods": methods,
        "ablations": ablations,
        "rollouts": {group: len(values) for group, values in seeds.items()},
        "seeds": seeds,
        "episode": episode,
        **(
            {"progress_checkpoint": None, "progress_signal": progress_signal}
            if progress_signal is not None
            else {"progress_checkpoint": _checkpoint(checkpoint, training_seeds)}
        ),
    }


def start(out: Path, config: Mapping[str, Any], run: Mapping[str, Any], *, resume: bool) -> dict[str, Any]:
    """Write (or, on resume, check and extend) ``out/evaluation.json``; return the manifest written."""
    from harnesswam._io import atomic_write_bytes
    from harnesswam.eval.store import ResultsLog

    path = Path(out) / MANIFEST
    config, run = json.loads(json.dumps(config)), json.loads(json.dumps(run))
    now = _utc_now()
    if resume and path.exists():
        manifest = read(path)
        _same_config(manifest["config"], config, path)
        manifest["resumes"].append({"started": now, "run": run, "git": git_revision()})
    else:  # a new evaluation, or the first resume of one that has no manifest
        log = Path(out) / "results.jsonl"
        held = ResultsLog(log).done()
        # the runner refuses both as well; refuse first, so that no manifest is written for results it does not fit
        if held and not resume:
            raise UserError(f"{log} already holds {len(held)} episode(s): pass --resume to continue it")
        if held - episodes(config):
            extra = sorted(held - episodes(config))[0]
            raise UserError(f"{log} holds episodes of another evaluation (e.g. {extra}); use a new --out")
        manifest = {"format": FORMAT, "started": now, "config": config, "run": run, **environment(), "resumes": []}
    Path(out).mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, dumps(manifest).encode(), force=True)
    return manifest


def dumps(manifest: Mapping[str, Any]) -> str:
    """The manifest as indented JSON with each list of integers (seeds) on one line (raw newlines occur only
    between tokens, never inside a JSON string, so only the indenter's lists match)."""
    text = json.dumps(manifest, indent=2, allow_nan=False)
    ints = r"\[\n\s*-?\d+(?:,\n\s*-?\d+)*\n\s*\]"
    return re.sub(ints, lambda m: json.dumps(json.loads(m.group(0))), text) + "\n"


def episodes(config: Mapping[str, Any]) -> set[tuple[str, int, str, str]]:
    """The (task, seed, method, ablation) of every episode of a `resolved_config`."""
    out = set()
    for group, seeds in config.get("seeds", {}).items():
        method, _, ablation = group.partition("/")
        out |= {(task, seed, method, ablation) for task in config.get("tasks", ()) for seed in seeds}
    return out


def read(path: Path) -> dict[str, Any]:
    """A manifest written by `start`; anything else raises one UserError line naming the file."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise UserError(f"{path}: cannot read the evaluation manifest: {exc.strerror or exc}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: not a JSON evaluation manifest: {exc}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise UserError(f"{path}: not a {FORMAT} manifest (format {_get(data, 'format')!r})")
    for key, kind in (("config", dict), ("run", dict), ("started", str), ("resumes", list)):
        if not isinstance(data.get(key), kind):
            raise UserError(f"{path}: {key} must be a JSON {kind.__name__.replace('dict', 'object')}")
    return data


def environment() -> dict[str, Any]:
    """Where the evaluation runs: the git revision of the source, python, platform and package versions."""
    return {
        "git": git_revision(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "versions": {name: _version(name) for name in PACKAGES},
    }


def git_revision(source: Path | None = None) -> dict[str, Any] | None:
    """{commit, dirty} of the git checkout holding `source` (default: this package's sources), or None when they
    are not tracked files of a git work tree (an installed wheel) or git is not available. Never raises."""
    package = Path(source) if source is not None else Path(__file__).resolve().parents[1]
    try:
        commit = _git(package, "rev-parse", "HEAD")
        _git(package, "ls-files", "--error-unmatch", "__init__.py")  # the sources are in this checkout
        changes = _git(package, "status", "--porcelain", "--untracked-files=no", "--", ".")
    except (OSError, subprocess.SubprocessError):
        return None
    return {"commit": commit, "dirty": bool(changes)}


def _git(cwd: Path, *args: str) -> str:
    done = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, timeout=10, check=True)
    return done.stdout.strip()


def _version(name: str) -> str | None:
    from importlib import metadata

    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def _checkpoint(path: Path | None, training_seeds: Sequence[int] | None) -> dict[str, Any]:
    """The checkpoint by name (the shipped one is not named by a machine-local path) and content hash."""
    file = Path(path) if path is not None else SHIPPED_CHECKPOINT
    digest = hashlib.sha256(file.read_bytes()).hexdigest() if file.is_file() else None
    return {
        "path": "shipped:tabletop.pt" if path is None else str(path),
        "sha256": digest,
        "training_seeds": None if training_seeds is None else [int(s) for s in training_seeds],
    }


def _same_config(stored: Any, new: Any, path: Path, field: str = "config") -> None:
    """Refuse a resume whose options differ from the stored ones, naming the first differing field."""
    if isinstance(stored, dict) and isinstance(new, dict):
        for key in [*stored, *(k for k in new if k not in stored)]:
            _same_config(stored.get(key), new.get(key), path, f"{field}.{key}")
        return
    if stored != new:
        raise UserError(
            f"--resume: {path} was written for {field} = {_short(stored)}, this run has {_short(new)}; give the "
            "original evaluation's options or use a new --out"
        )


def _short(value: Any, width: int = 60) -> str:
    text = json.dumps(value)
    return text if len(text) <= width else text[: width - 3] + "..."


def _jsonable(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {k: _jsonable(v) for k, v in dataclasses.asdict(value).items()}
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return value


def _get(data: Any, key: str) -> Any:
    return data.get(key) if isinstance(data, dict) else None


def _utc_now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds").replace("+00:00", "Z")
