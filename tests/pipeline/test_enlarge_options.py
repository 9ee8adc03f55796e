"""`btfdome enlarge`'s weight options: auto by default, numbers override, and no combination writes a
non-finite BTF (issue 14)."""

import numpy as np
import pytest

from pipeline.cli import main
from synthesis.btf import CompressedBTF
from synthesis.correction import describe_correction
from tests.cli_helpers import assert_one_line_error, run_json


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    d = tmp_path_factory.mktemp("enlarge-options")
    argv = ["material", "--family", "stone", "--size", "48x48", "--sampling", "dome1-13", "--out", str(d / "big.zarr")]
    assert main(argv) == 0
    assert (
        main(
            ["compress", str(d / "big.zarr"), "--components", "32", "--region", "12,12,24,24"]
            + ["--out", str(d / "s.btf")]
        )
        == 0
    )
    assert main(["constraints", str(d / "big.zarr"), "--kind", "random10", "--out", str(d / "random10")]) == 0
    return d


def _enlarge(d, *options):
    return ["enlarge", d / "s.btf", d / "random10", "--size", "48x48", "--sample-at", "12,12", *options]


def _finite(path):
    r = CompressedBTF(path)
    rows = np.asarray(r.U, np.float64).reshape(-1, r.components)
    with np.errstate(over="ignore"):
        return bool(np.isfinite(np.exp(rows @ np.asarray(r.SV[:], np.float64).reshape(r.components, -1))).all())


@pytest.mark.parametrize(
    "options",
    [
        (),
        ("--blend-noise", "0", "--alpha", "1"),
        ("--blend-noise", "0", "--alpha", "1", "--beta", "1", "--holdout", "0", "--blend-prior", "sample"),
        ("--blend-noise", "0.05", "--alpha", "auto", "--beta", "auto", "--blend-prior", "sample"),
        ("--stages", "to", "--holdout", "0"),
    ],
)
def test_every_option_gives_a_finite_btf(setup, capsys, options):
    capsys.readouterr()
    r = run_json(capsys, *_enlarge(setup, *options, "--out", setup / "r.btf", "--overwrite"))
    assert _finite(setup / "r.btf")
    if "--holdout" in options:
        assert r["estimated_abrdf_rmse"] is None
    else:
        assert r["estimated_abrdf_rmse"] > 0
        assert CompressedBTF(setup / "r.btf").provenance["estimated_abrdf_rmse"] == r["estimated_abrdf_rmse"]


def test_the_summary_line_names_the_estimate(setup, capsys):
    capsys.readouterr()
    assert main([str(a) for a in _enlarge(setup, "--stages", "to", "--out", setup / "t.btf", "--overwrite")]) == 0
    assert "estimated ABRDF RMSE" in capsys.readouterr().out


def test_the_summary_line_says_when_full_kept_no_round(setup, capsys):
    capsys.readouterr()
    paper = ("--blend-noise", "0", "--alpha", "1", "--beta", "1", "--holdout", "0", "--blend-prior", "sample")
    for options, kept in (((), None), (paper, True), (("--max-rounds", "1", "--holdout", "0.25"), None)):
        assert main([str(a) for a in _enlarge(setup, *options, "--out", setup / "f.btf", "--overwrite")]) == 0
        out = capsys.readouterr().out
        provenance = CompressedBTF(setup / "f.btf").provenance
        rounds, correction = provenance["round_changes"], provenance["correction"]
        assert kept is None or bool(rounds) == kept
        corrected = "" if correction is None else f" with the border's {describe_correction(correction)}"
        said = f"(full; no blend round kept: Texture Optimization's result{corrected})"
        assert (said in out) == (not rounds), out
        assert ("with the border's" in out) == (correction is not None), out
        assert correction is None or correction["kind"] in ("linear", "neighbours", "combined")


@pytest.mark.parametrize(
    "options, match",
    [
        (("--holdout", "0"), "--holdout 0 give --alpha or --beta as a number and --blend-prior sample"),
        (("--holdout", "0", "--alpha", "1"), "measured on the held-out border: with --holdout 0 give --blend-prior"),
        (("--holdout", "0.4"), "--holdout must lie in 0..0.25, got 0.4"),
        (("--holdout", "nan"), "--holdout must lie in 0..0.25, got nan"),
        (("--blend-noise", "loud"), "expected a number or 'auto'"),
        (("--blend-noise", "-1"), "--blend-noise must be 'auto' or in 0..100, got -1"),
        (("--alpha", "-1"), "--alpha must be 'auto' or in (0, 1e+06], got -1"),
        (("--tolerance", "-1"), "--tolerance must be positive and finite, got -1"),
        (("--patch", "3"), "got 4,2 (the default): give --refine-patches none or smaller sizes"),
        (("--patch", "1"), "--patch must be a whole number of at least 2 texels, got 1"),
        (("--blend-prior", "flat"), "invalid choice"),
    ],
)
def test_bad_weight_options_are_one_line_errors(setup, capsys, options, match):
    assert_one_line_error(capsys, *_enlarge(setup, *options, "--out", setup / "x.btf"), match=match)
    assert not (setup / "x.btf").exists()


def test_blend_options_below_full_and_a_border_narrower_than_a_step_are_noted(setup, capsys):
    capsys.readouterr()
    argv = _enlarge(setup, "--stages", "to", "--alpha", "2", "--max-rounds", "2", "--out", setup / "n.btf")
    r = run_json(capsys, *argv, "--overwrite")
    assert any(n.startswith("--alpha, --max-rounds: only --stages full uses them") for n in r["notes"]), r["notes"]
    assert not any("--holdout" in n for n in r["notes"])
    r = run_json(capsys, *_enlarge(setup, "--stages", "to", "--alpha", "2", "--out", setup / "n.btf", "--overwrite"))
    assert any(n.startswith("--alpha: only --stages full uses it (") for n in r["notes"]), r["notes"]
    # the defaults given explicitly are no news
    r = run_json(capsys, *_enlarge(setup, "--stages", "to", "--alpha", "auto", "--out", setup / "n.btf", "--overwrite"))
    assert r["notes"] == []
    # 0.01 of a 24-texel sample is 0.24 texels: the border is the narrowest, 4 texels, and the run says so
    r = run_json(
        capsys, *_enlarge(setup, "--stages", "to", "--holdout", "0.01", "--out", setup / "n.btf", "--overwrite")
    )
    assert r["self_estimate"]["border_texels"] == 4
    assert any("--holdout 0.01 is 0.24 texels" in n and "border is 4 texels" in n for n in r["notes"]), r["notes"]


def test_a_sample_of_4x4_texels_and_as_many_components_enlarges_and_says_what_its_fit_means(setup, capsys):
    """A 4x4 sample is one texel at Texture Optimization's 1/4 level (its patch covariance was NaN: a
    traceback); its 16 components fit its 16 texels exactly, which the run notes; a texel the blend rounds
    reset is counted once, so never more than the output's free texels."""
    tiny = ["--components", "16", "--region", "22,22,4,4", "--out", str(setup / "s4.btf")]
    assert main(["compress", str(setup / "big.zarr"), *tiny]) == 0
    argv = ["enlarge", setup / "s4.btf", setup / "random10", "--size", "48x48", "--sample-at", "22,22"]
    exact = ("--holdout", "0", "--alpha", "1", "--blend-prior", "sample", "--out", setup / "r4.btf")
    capsys.readouterr()
    r = run_json(capsys, *argv, *exact, "--overwrite")
    assert _finite(setup / "r4.btf")
    assert any("16 components are as many as its 16 texels" in n for n in r["notes"]), r["notes"]
    assert 0 <= r["texels_reset"] <= 48 * 48 - 16
