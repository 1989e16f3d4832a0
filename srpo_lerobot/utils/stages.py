"""The project's one reuse rule for multi-stage runs (srpo-demo, srpo-bench policy / online).

A stage's *key* is everything its output depends on: its full command (or, for work done in
process, a description of every argument), the SHA-256 of each recipe file it reads, and the keys
of the stages whose outputs it reads. A finished stage is reused only when its stored key equals
the key asked for and its output still exists; an interrupted stage with the same key continues
from what it left (when the stage knows how to resume); anything else starts over from scratch.

A stage that runs the simulator (recordings, evaluations, online runs) also keys on the digest of
the `sim_xarm7` package's files, so a change to the sim's code or scenes redoes what it produced.

A config dataclass option added after stages were stored is marked `KEY_WHEN_SET`: it enters a
key only when set to something other than its default, so adding it keeps every stored stage.
"""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
import time
from collections.abc import Callable
from dataclasses import MISSING, dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any

from srpo_lerobot.utils.atomic_files import write_json_atomically
from srpo_lerobot.utils.paths import without_repo_root

logger = logging.getLogger(__name__)

RECIPE_FLAG = "--config_path="
# A config field's metadata {KEY_WHEN_SET: True}: in a stage key only when not its default.
KEY_WHEN_SET = "stage_key_when_set"


def file_digest(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def sim_digest(root: Path | None = None) -> str:
    """SHA-256 over the simulator package's source and scene files (names and contents)."""
    if root is None:
        import sim_xarm7

        root = Path(sim_xarm7.__file__).parent
    digest = hashlib.sha256()
    for path in sorted(p for p in Path(root).rglob("*") if p.suffix in (".py", ".xml")):
        digest.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


@dataclass
class Stage:
    """One unit of work and where its result lives."""

    name: str
    # The command line (or an in-process description) that fully determines the output.
    command: list[str]
    # A file the finished output always has.
    done_file: Path
    # Recipe files read besides `--config_path=` arguments of `command` (which are found alone).
    recipes: list[Path] = field(default_factory=list)
    # Names of earlier stages whose outputs this one reads.
    upstream: list[str] = field(default_factory=list)
    # Extra arguments that continue an interrupted run, and the path whose existence says there is
    # something to continue from.
    resume_argv: list[str] = field(default_factory=list)
    partial: Path | None = None
    # Output folder removed before a fresh (non-resumed) run.
    clear: Path | None = None
    # Whether the stage runs the simulator: then the sim's code is one of its inputs.
    runs_sim: bool = False

    def recipe_paths(self) -> list[Path]:
        named = [
            Path(a.removeprefix(RECIPE_FLAG)) for a in self.command if a.startswith(RECIPE_FLAG)
        ]
        return [*named, *map(Path, self.recipes)]


@dataclass
class StageResult:
    seconds: float  # wall time of the run that produced the output (stored when reused)
    reused: bool


class StageRunner:
    """Runs stages in order under one state folder (a JSON stamp per stage)."""

    def __init__(self, state_dir: Path, force: bool = False):
        self.state_dir = Path(state_dir)
        self.force = force
        self.keys: dict[str, str] = {}

    def key(self, stage: Stage) -> dict[str, Any]:
        missing = [s for s in stage.upstream if s not in self.keys]
        if missing:
            raise ValueError(f"stage {stage.name!r} reads stages {missing} that have not run yet")
        # paths inside the clone (its recipes, say) count relative to it: the same inputs in
        # another clone or a moved one are the same stage; the recipes' digests still count
        key = {
            "command": [without_repo_root(str(a)) for a in stage.command],
            "recipes": {without_repo_root(str(p)): file_digest(p) for p in stage.recipe_paths()},
            "upstream": {name: self.keys[name] for name in stage.upstream},
        }
        if stage.runs_sim:
            key["sim"] = sim_digest()
        return key

    def stamp_path(self, name: str) -> Path:
        return self.state_dir / f"{name}.json"

    def run(self, stage: Stage, work: Callable[[list[str]], Any]) -> StageResult:
        """`work(argv)` does the stage (argv = its command, plus resume arguments when it
        continues an interrupted run); skipped when a finished run had the same key."""
        key = self.key(stage)
        digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()
        stamp = self.stamp_path(stage.name)
        stored = json.loads(stamp.read_text()) if stamp.is_file() else None
        same = not self.force and stored is not None and stored.get("key") == digest
        self.keys[stage.name] = digest
        if same and stored.get("finished") and Path(stage.done_file).exists():
            logger.info("[%s] reused (same command, recipes and inputs; output exists)", stage.name)
            return StageResult(float(stored.get("seconds", 0.0)), reused=True)
        argv = list(map(str, stage.command))
        if same and stage.partial is not None and Path(stage.partial).exists():
            argv += stage.resume_argv  # interrupted earlier: continue instead of starting over
            logger.info("[%s] continuing an interrupted run", stage.name)
        else:
            if stored is not None and not same:
                logger.info("[%s] inputs changed since the last run: starting over", stage.name)
            if stage.clear is not None and Path(stage.clear).exists():
                shutil.rmtree(stage.clear)
        write_json_atomically(stamp, {"key": digest, **key, "finished": False})
        start = time.perf_counter()
        work(argv)
        seconds = time.perf_counter() - start
        write_json_atomically(stamp, {"key": digest, **key, "finished": True, "seconds": seconds})
        return StageResult(seconds, reused=False)


def field_default(f) -> Any:
    if f.default is not MISSING:
        return f.default
    return f.default_factory() if f.default_factory is not MISSING else MISSING


def key_value(value: Any) -> Any:
    """`value` as a stage key reads it: dataclasses as `asdict` gives them, less the
    KEY_WHEN_SET fields left at their defaults."""
    if is_dataclass(value) and not isinstance(value, type):
        return {
            f.name: key_value(getattr(value, f.name))
            for f in fields(value)
            if not (f.metadata.get(KEY_WHEN_SET) and getattr(value, f.name) == field_default(f))
        }
    if isinstance(value, (list, tuple)):
        return type(value)(key_value(v) for v in value)
    if isinstance(value, dict):
        return {k: key_value(v) for k, v in value.items()}
    return value


def describe(name: str, **arguments: Any) -> list[str]:
    """An in-process stage's command: its function name and every argument (config dataclasses
    by `key_value`), as strings."""
    return [
        name,
        *(
            f"--{k}={json.dumps(key_value(v), sort_keys=True, default=str)}"
            for k, v in arguments.items()
        ),
    ]
