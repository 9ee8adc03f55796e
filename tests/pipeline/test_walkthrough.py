"""docs/run.md's step-by-step walkthrough, run as written (bash, in an empty folder) against the simulator."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

RUN_MD = Path(__file__).resolve().parents[2] / "docs" / "run.md"
SECTION = "## Step by step on the simulated dome"
#: The walkthrough's result at its size (64 x 64 wood, centre 32 x 32 measured): the error against the truth
#: stays below this share of the truth's ABRDF RMS (measured: 3.75%; a broken stage gives several times more).
MAX_RELATIVE_ERROR = 0.10
#: Generous for a loaded 2-core machine (about 3 minutes when it is quiet).
TIMEOUT_S = 1800


def walkthrough_script():
    """The first ```bash block after the walkthrough's heading in docs/run.md."""
    text = RUN_MD.read_text()
    assert SECTION in text, f"{RUN_MD} has no section '{SECTION}'"
    match = re.search(r"```bash\n(.*?)```", text[text.index(SECTION) :], re.S)
    assert match, f"the section '{SECTION}' has no ```bash block"
    return match.group(1)


@pytest.mark.slow
def test_the_walkthrough_runs_as_written(tmp_path):
    script = tmp_path / "walkthrough.sh"
    script.write_text("set -euo pipefail\n" + walkthrough_script())
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    work = tmp_path / "work"
    work.mkdir()
    done = subprocess.run(["bash", str(script)], cwd=work, env=env, capture_output=True, text=True, timeout=TIMEOUT_S)
    assert done.returncode == 0, f"the walkthrough stopped:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    for output in ("flat", "s1", "dome-cal.json", "sample.zarr", "sample.btf", "constraints", "result.btf"):
        assert (work / output).exists(), output
    evaluate = subprocess.run(
        ["btfdome", "evaluate", "result.btf", "--reference", "large.zarr", "--json"],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert evaluate.returncode == 0, evaluate.stderr
    assert json.loads(evaluate.stdout)["relative"] < MAX_RELATIVE_ERROR
