"""Resumable pipelines: each step runs once, its result kept as JSON in the work folder.

A pipeline (``ship``, ``grow``, ``verify-rates``) is a list of named steps. ``Steps.run(name, fn)``
returns the step's saved result when an earlier run finished it, and otherwise calls ``fn`` and saves
what it returns (atomically, so a kill leaves either no result or a whole one). Run the pipeline
again after an interruption and it goes on at the first unfinished step. A step that makes files
of its own (training checkpoints, a growing dataset) resumes those itself: ``Trainer`` from
``last.pt``, ``extend`` from its partial output.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

from experiments.reporting import Log, jsonable

_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")


class Steps:
    """The finished steps of one pipeline, under ``work/steps/``."""

    def __init__(self, work: str | Path, log: Log = print) -> None:
        self.work = Path(work)
        self.dir = self.work / "steps"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.log = log

    def _path(self, name: str) -> Path:
        if not _NAME.match(name):
            raise ValueError(f"a step name is letters, digits, '_', '.' and '-'; got {name!r}")
        return self.dir / f"{name}.json"

    def done(self, name: str) -> bool:
        """Whether an earlier run finished step ``name``."""
        return self._path(name).is_file()

    def run(self, name: str, fn: Callable[..., Any], *args: Any) -> Any:
        """Step ``name``'s result: the saved one, or ``fn(*args)`` (JSON-safe), saved before it is returned."""
        path = self._path(name)
        if path.is_file():
            self.log(f"step {name}: done before")
            return json.loads(path.read_text())
        self.log(f"step {name}")
        result = jsonable(fn(*args))
        tmp = path.with_name(path.name + ".partial")
        tmp.write_text(json.dumps(result, indent=1))
        os.replace(tmp, path)
        return result

    def forget(self, name: str) -> None:
        """Make step ``name`` run again next time (e.g. its input changed)."""
        self._path(name).unlink(missing_ok=True)
