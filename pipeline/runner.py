"""Resumable multi-stage runs: each stage writes its outputs into the run folder, `run.json` records
which stages completed, and running again resumes after the last completed stage.

A stage is done when `run.json` says so and its outputs still exist; `force`
redoes a stage and every stage after it (they depend on it). A stage that
fails leaves the earlier stages' outputs and records intact. Each record holds
the stage's result, its wall time and its peak resident memory (sampled).
"""

import json
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import psutil

from btfcore import __version__
from btfcore.errors import FormatError, InputError
from btfcore.jsonable import jsonable
from btfcore.storage import write_atomic

__all__ = ["Stage", "Runner", "RUN_FORMAT", "RUN_VERSION", "PeakMemory"]

RUN_FORMAT = "btfdome.run"
RUN_VERSION = 1
_MEMORY_SAMPLE_S = 0.05


@dataclass
class Stage:
    """`name`; `run(runner) -> dict` (JSON-able result); `outputs`: paths relative to the run folder."""

    name: str
    run: callable
    outputs: tuple = ()
    describe: str = ""


class PeakMemory:
    """Peak resident memory (MB) of this process while the block runs, sampled on a thread."""

    def __enter__(self):
        self._process = psutil.Process()
        self.peak_mb = self._process.memory_info().rss / 2**20
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()
        return self

    def _sample(self):
        while not self._stop.wait(_MEMORY_SAMPLE_S):
            self.peak_mb = max(self.peak_mb, self._process.memory_info().rss / 2**20)

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.peak_mb = max(self.peak_mb, self._process.memory_info().rss / 2**20)


def _log_to_stderr(line):
    print(line, file=sys.stderr, flush=True)


@dataclass
class Runner:
    """Run `stages` in order in `folder`, resuming; `config` is stored and must not change between runs."""

    folder: Path
    stages: list
    config: dict
    force: str = None
    log: callable = None
    records: dict = field(default_factory=dict)

    def __post_init__(self):
        self.log = self.log or _log_to_stderr
        self.folder = Path(self.folder)
        names = [s.name for s in self.stages]
        if self.force is not None and self.force not in names:
            raise InputError(f"--force {self.force}: no such stage; the stages are {', '.join(names)}")
        self._state_path = self.folder / "run.json"
        if self._state_path.exists():
            state = self._read_state()
            if state["config"] != self.config:
                raise InputError(
                    f"{self.folder} holds a run of another configuration; choose another run folder "
                    "(or remove it to start again)"
                )
            self.records = state["stages"]
        else:
            self.folder.mkdir(parents=True, exist_ok=True)
            self._write_state()

    def _read_state(self):
        try:
            state = json.loads(self._state_path.read_text())
        except json.JSONDecodeError as e:
            raise FormatError(f"{self._state_path} is damaged ({e}); remove it to start the run again") from None
        if (
            not isinstance(state, dict)
            or state.get("format") != RUN_FORMAT
            or not isinstance(state.get("format_version"), int)
            or state["format_version"] > RUN_VERSION
        ):
            raise FormatError(f"{self._state_path} is not a btfdome run record this version reads")
        stages = state.get("stages")
        if (
            "config" not in state
            or not isinstance(stages, dict)
            or not all(isinstance(r, dict) for r in stages.values())
        ):
            raise FormatError(
                f"{self._state_path} is damaged (its config or stage records are missing or not "
                f"objects); remove it to start the run again"
            )
        return state

    def _write_state(self):
        state = {
            "format": RUN_FORMAT,
            "format_version": RUN_VERSION,
            "software": f"btfdome {__version__}",
            "config": self.config,
            "stages": self.records,
        }
        write_atomic(self._state_path, json.dumps(state, indent=1) + "\n")

    def path(self, relative):
        return self.folder / relative

    def done(self, stage):
        record = self.records.get(stage.name)
        return bool(record) and record.get("status") == "done" and all(self.path(o).exists() for o in stage.outputs)

    def result(self, name):
        """The recorded result of a completed stage."""
        return self.records[name]["result"]

    def run(self):
        """Run every stage not yet done (from `force` on, all); returns {name: record}."""
        redo = False
        for stage in self.stages:
            redo = redo or stage.name == self.force
            if not redo and self.done(stage):
                self.log(f"[{stage.name}] done earlier, kept")
                continue
            redo = True  # the later stages read this one's outputs: they are redone too
            self.records.pop(stage.name, None)
            self._write_state()  # before the log line: whoever sees the line knows the stage is not done
            self.log(f"[{stage.name}] {stage.describe or 'running'}")
            start = time.perf_counter()
            with PeakMemory() as memory:
                result = stage.run(self)
            self.records[stage.name] = {
                "status": "done",
                "seconds": round(time.perf_counter() - start, 3),
                "peak_rss_mb": round(memory.peak_mb, 1),
                "result": jsonable(result),
                "outputs": list(stage.outputs),
            }
            self._write_state()
        return self.records
