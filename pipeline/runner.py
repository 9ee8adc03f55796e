"""Resumable multi-stage runs: each stage writes its outputs into the run folder, `run.json` records
which stages completed, and running again resumes after the last completed stage.

A stage is done when `run.json` says so, its outputs still exist and the configuration values it
depends on (`Stage.inputs`, recorded with it) are unchanged; `force`, or a changed input, redoes a
stage and every stage after it (they depend on it). A stage that
fails leaves the earlier stages' outputs and records intact. Each record holds
the stage's result, its wall time, the CPU seconds of this process and of the child processes that ended
during it, and its peak resident memory (the whole process tree, sampled). A stage marked `own_process`
runs in a child process of its own (`pipeline.child`), so that the memory it takes is returned when it
ends and the run's process stays small.
"""

import json
import resource
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from btfcore import __version__
from btfcore.errors import FormatError, InputError
from btfcore.jsonable import jsonable
from btfcore.memory import PeakMemory
from btfcore.storage import write_atomic
from pipeline.child import run_in_child

__all__ = [
    "Stage",
    "Runner",
    "RunContext",
    "RUN_FORMAT",
    "RUN_VERSION",
    "read_run_record",
    "check_force",
    "cpu_seconds",
]

RUN_FORMAT = "btfdome.run"
RUN_VERSION = 1


@dataclass
class Stage:
    """`name`; `run(context) -> dict` (JSON-able result; `context` a `RunContext`); `outputs`: paths
    relative to the run folder; `inputs`: the configuration values it depends on, as dotted keys
    ("dome.sampling"; None: all of it); `keeps_data`: its outputs are measurements that a changed input
    must not silently replace; `own_process`: run it in a child process (then `run` must pickle: a
    module-level function or a `functools.partial` of one)."""

    name: str
    run: callable
    outputs: tuple = ()
    describe: str = ""
    inputs: tuple = None
    keeps_data: bool = False
    own_process: bool = False


@dataclass
class RunContext:
    """What a stage sees of its run: the folder, the configuration and the records of the stages before it."""

    folder: Path
    config: dict
    records: dict

    def path(self, relative):
        return self.folder / relative

    def result(self, name):
        """The recorded result of a completed stage."""
        return self.records[name]["result"]


def cpu_seconds():
    """CPU seconds (user + system) of this process and of its child processes that have ended so far."""
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + children.ru_utime + children.ru_stime


def _log_to_stderr(line):
    print(line, file=sys.stderr, flush=True)


def check_force(force, names):
    """Refuse (`InputError`, one line naming the stages) a `force` that is none of the stage `names`."""
    if force is not None and force not in names:
        raise InputError(f"--force {force}: no such stage; the stages are {', '.join(names)}")


def read_run_record(path):
    """The checked contents of a run folder's `run.json` (`FormatError` when damaged or of a newer version)."""
    try:
        state = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise FormatError(f"{path} is damaged ({e}); remove it to start the run again") from None
    if (
        not isinstance(state, dict)
        or state.get("format") != RUN_FORMAT
        or not isinstance(state.get("format_version"), int)
        or state["format_version"] > RUN_VERSION
    ):
        raise FormatError(f"{path} is not a btfdome run record this version reads")
    stages = state.get("stages")
    if "config" not in state or not isinstance(stages, dict) or not all(isinstance(r, dict) for r in stages.values()):
        raise FormatError(
            f"{path} is damaged (its config or stage records are missing or not "
            f"objects); remove it to start the run again"
        )
    return state


@dataclass
class Runner:
    """Run `stages` in order in `folder`, resuming. A stage whose configuration inputs changed since it
    ran is redone, and every stage after it (they read its outputs); one that `keeps_data` is refused."""

    folder: Path
    stages: list
    config: dict
    force: str = None
    log: callable = None
    records: dict = field(default_factory=dict)

    def __post_init__(self):
        self.log = self.log or _log_to_stderr
        self.folder = Path(self.folder)
        check_force(self.force, [s.name for s in self.stages])
        self._state_path = self.folder / "run.json"
        if self._state_path.exists():
            self.records = read_run_record(self._state_path)["stages"]
            self._check_inputs()
        else:
            self.folder.mkdir(parents=True, exist_ok=True)
            self._write_state()

    def _write_state(self):
        state = {
            "format": RUN_FORMAT,
            "format_version": RUN_VERSION,
            "software": f"btfdome {__version__}",
            "config": self.config,
            "stages": self.records,
        }
        write_atomic(self._state_path, json.dumps(state, indent=1) + "\n")

    def inputs(self, stage):
        """The configuration values `stage` depends on: {dotted key: value}."""
        if stage.inputs is None:
            return {"": self.config}
        values = {}
        for key in stage.inputs:
            value = self.config
            for part in key.split("."):
                value = value.get(part) if isinstance(value, dict) else None
            values[key] = value
        return jsonable(values)

    def changed_inputs(self, stage):
        """The dotted keys whose values differ from those `stage` last ran with (all, if it never ran)."""
        record = self.records.get(stage.name) or {}
        before, now = record.get("inputs"), self.inputs(stage)
        if not isinstance(before, dict):
            return sorted(now)
        return sorted(k for k in set(before) | set(now) if before.get(k) != now.get(k))

    def _check_inputs(self):
        """Refuse a changed input of a stage that keeps data (a capture) that has already shot."""
        for stage in self.stages:
            if stage.keeps_data and self.records.get(stage.name) and self.changed_inputs(stage):
                keys = ", ".join(self.changed_inputs(stage)) or "the configuration"
                raise InputError(
                    f"{self.folder}: {keys} changed since the {stage.name} stage ran, and its outputs "
                    f"({', '.join(stage.outputs)}) hold data of the old values; put them back, or choose "
                    "another run folder for the new values"
                )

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
                changed = self.changed_inputs(stage)
                if not changed:
                    self.log(f"[{stage.name}] done earlier, kept")
                    continue
                self.log(f"[{stage.name}] {', '.join(changed) or 'the configuration'} changed: redone")
            redo = True  # the later stages read this one's outputs: they are redone too
            self.records.pop(stage.name, None)
            self._write_state()  # before the log line: whoever sees the line knows the stage is not done
            self.log(f"[{stage.name}] {stage.describe or 'running'}")
            context = RunContext(self.folder, self.config, json.loads(json.dumps(self.records)))
            start, cpu = time.perf_counter(), cpu_seconds()
            with PeakMemory() as memory:
                result = run_in_child(stage.run, context) if stage.own_process else stage.run(context)
            self.records[stage.name] = {
                "status": "done",
                "seconds": round(time.perf_counter() - start, 3),
                "cpu_seconds": round(cpu_seconds() - cpu, 3),
                "peak_rss_mb": round(memory.peak_mb, 1),
                "result": jsonable(result),
                "outputs": list(stage.outputs),
                "inputs": self.inputs(stage),
            }
            self._write_state()
        return self.records
