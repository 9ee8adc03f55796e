"""Our UBO2014 export read by a peer: btf-extractor (PyPI), built on the zeroeffects/btf `btf.hh` loader.

The reader lives in its own virtual environment (it needs numpy < 2), made by `make peers`; it runs in a
subprocess (`peer_btf_extractor.py`) and hands back images, compared here with our own render.
"""

import subprocess
from pathlib import Path

import numpy as np
import pytest

from synthesis.btf import CompressedBTF
from synthesis.compress import compress
from synthesis.render import render_flat
from synthesis.ubo2014 import export_ubo2014

REPO = Path(__file__).resolve().parents[2]
PEER_PYTHON = REPO / ".venv-peers" / "btf-extractor" / "bin" / "python"
PEER_SCRIPT = Path(__file__).with_name("peer_btf_extractor.py")
#: The issue's bound: a peer's image within 1% relative RMS of our render.
PEER_RTOL = 0.01
#: (view, light) index pairs: the pole, grazing-ish and mixed azimuths of dome1-13.
PAIRS = [(0, 0), (3, 7), (12, 12), (6, 1), (9, 4)]


def _peer_images(path, pairs, tmp_path):
    if not PEER_PYTHON.exists():
        pytest.skip("btf-extractor is not installed (make peers builds .venv-peers/btf-extractor); peer check skipped")
    out = tmp_path / "peer.npz"
    args = [str(PEER_PYTHON), str(PEER_SCRIPT), str(path), str(out), *(f"{v},{l}" for v, l in pairs)]
    done = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    return np.load(out)["images"]


def relative_rms(image, reference):
    """sqrt(sum (image - reference)^2 / sum reference^2) over all pixels and channels."""
    image, reference = np.asarray(image, np.float64), np.asarray(reference, np.float64)
    return float(np.sqrt(((image - reference) ** 2).sum() / (reference**2).sum()))


@pytest.fixture(scope="module")
def wood_btf(wood_measurement, tmp_path_factory):
    path = tmp_path_factory.mktemp("peer") / "wood.btf"
    compress(wood_measurement, path, components=12, progress=False)
    return CompressedBTF(path)


@pytest.mark.parametrize("color_model, components", [(11, None), (0, 64)], ids=["default-model-11", "model-0"])
def test_btf_extractor_reads_our_export_as_we_render_it(wood_btf, tmp_path, color_model, components):
    path = tmp_path / "wood-ubo.btf"
    stats = export_ubo2014(wood_btf, path, color_model=color_model, components=components, progress=False)
    theirs = _peer_images(path, PAIRS, tmp_path)
    assert theirs.shape == (len(PAIRS), wood_btf.height, wood_btf.width, 3)
    errors = []
    for image, (v, l) in zip(theirs, PAIRS):
        ours = render_flat(wood_btf, wood_btf.view_dirs[v], wood_btf.light_dirs[l])
        errors.append(relative_rms(image, ours))
    assert max(errors) <= PEER_RTOL, errors
    # The error stored in the file bounds what the peer sees, up to its own rounding.
    assert max(errors) <= stats["refit_worst_image_rms"] * 1.1 + 1e-4, (errors, stats)


def test_the_log_rgb_file_is_not_what_the_peer_decodes(wood_btf, tmp_path):
    """Why the default changed: btf.hh reads colour model 12 as if it were model 0 (the issue's 1197%)."""
    path = tmp_path / "wood-12.btf"
    export_ubo2014(wood_btf, path, color_model=12, progress=False)
    (theirs,) = _peer_images(path, PAIRS[:1], tmp_path)
    ours = render_flat(wood_btf, wood_btf.view_dirs[0], wood_btf.light_dirs[0])
    assert relative_rms(theirs, ours) > 1.0
