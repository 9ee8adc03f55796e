"""Run a `btfdome` command in a child process and measure its wall time and peak resident memory."""

import contextlib
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def own_peak_rss_mb():
    """This process's own peak resident memory (MiB): VmHWM, not `ru_maxrss`, which Linux carries across fork
    and exec (a child of a 2 GB benchmark reported 2 GB). The benchmarks' own copy of
    `btfcore.memory.own_peak_rss_mb`, so that a child running an older tree (`--compare`) measures alike."""
    try:
        with open("/proc/self/status") as f:
            return next(int(line.split()[1]) / 1024.0 for line in f if line.startswith("VmHWM:"))
    except (OSError, StopIteration):
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        return peak / 2**20 if sys.platform == "darwin" else peak / 1024.0


_CHILD = (
    "import sys\n"
    f"sys.path.insert(0, {str(Path(__file__).resolve().parent)!r})\n"
    "from _measure import own_peak_rss_mb\n"
    "from pipeline.cli import main\n"
    "rc = main(sys.argv[1:])\n"
    "print('PEAK_RSS_KB', round(own_peak_rss_mb() * 1024), file=sys.stderr)\n"
    "sys.exit(rc)\n"
)


def run_btfdome(*args):
    """Run `btfdome ARGS --json`; returns (seconds, peak_rss_mb, result dict)."""
    start = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-c", _CHILD, *map(str, args), "--json"],
        capture_output=True,
        text=True,
        env={**os.environ, "BTFDOME_PROGRESS": "0"},
    )
    seconds = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"btfdome {' '.join(map(str, args))} failed:\n{proc.stderr}")
    peak_kb = [int(l.split()[1]) for l in proc.stderr.splitlines() if l.startswith("PEAK_RSS_KB")][0]
    return seconds, peak_kb / 1024.0, json.loads(proc.stdout)


def compress_sample(d, at, side, *options):
    """`btfdome compress` of d/truth.zarr's side x side texels at (at, at), k = 64, into d/sample.btf."""
    region = f"{at},{at},{side},{side}"
    return run_btfdome(
        "compress", d / "truth.zarr", "--components", 64, "--region", region, "--out", d / "sample.btf", *options
    )


def machine():
    """One line naming the machine the figures were measured on."""
    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"


def du_bytes(path):
    """Bytes on disk of a file or folder."""
    total = 0
    for root, _, files in os.walk(path):
        total += sum(os.path.getsize(os.path.join(root, f)) for f in files)
    return total


def table(headers, rows):
    """A Markdown table as text."""
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def leather_scene(out, size):
    """`simulators.outside.leather_scene` in `out` with its centre half compressed at k = 32 (`sample.btf`).
    Returns (truth Measurement, the sample's Region, the holder of the whole sample)."""
    from simulators.outside import leather_scene as scene
    from synthesis.compress import compress

    truth, region, holder = scene(out, size)
    compress(truth, out / "sample.btf", components=32, region=region, progress=False, overwrite=True)
    return truth, region, holder


def scratch_folder(path=None):
    """The folder for a benchmark's data: `path` (created) or a new temporary folder."""
    folder = Path(path or tempfile.mkdtemp(prefix="btfdome-bench-"))
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def run_script_in_tree(script, tree, argv, what):
    """Run `script ARGV` in a child process with the packages of `tree` (a checkout) first on the path, for
    side-by-side comparisons (`--compare REF`); returns the JSON object of its last stdout line, which must
    name in "code" a file inside `tree` (so the run measured that tree's code). `what` names it in errors."""
    env = {**os.environ, "PYTHONPATH": str(tree), "BTFDOME_PROGRESS": "0"}
    proc = subprocess.run(
        [sys.executable, str(Path(script).resolve()), *argv], env=env, cwd=tree, capture_output=True, text=True
    )
    if proc.returncode != 0:
        raise SystemExit(f"{what} in {tree} failed:\n{proc.stderr[-3000:]}")
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    if not Path(result["code"]).resolve().is_relative_to(Path(tree).resolve()):
        raise SystemExit(f"{what}: ran {result['code']}, not the code of {tree}")
    return result


@contextlib.contextmanager
def trees_to_compare(root, ref, prefix):
    """[(name, checkout)]: this tree `root`, preceded by `ref` (a git commit, or None; named by its short
    commit) checked out detached into a temporary git worktree, removed again at the end."""
    trees = [("this tree", Path(root))]
    with tempfile.TemporaryDirectory(prefix=prefix) as scratch:
        if ref:
            commit = subprocess.run(
                ["git", "-C", str(root), "rev-parse", "--verify", f"{ref}^{{commit}}"], capture_output=True, text=True
            )
            if commit.returncode != 0:
                raise SystemExit(f"--compare: '{ref}' is not a commit of {root}")
            tree = Path(scratch) / "ref"
            subprocess.run(
                ["git", "-C", str(root), "worktree", "add", "--detach", str(tree), commit.stdout.strip()],
                check=True,
                capture_output=True,
            )
            trees.insert(0, (commit.stdout.strip()[:10], tree))
        try:
            yield trees
        finally:
            if ref:
                subprocess.run(["git", "-C", str(root), "worktree", "remove", "--force", str(tree)], check=True)
