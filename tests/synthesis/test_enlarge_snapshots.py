"""A full run's snapshots are the results of the 'to' and 'to+ps' runs, without running them."""

import numpy as np
import pytest

from btfcore.errors import InputError
from synthesis.btf import CompressedBTF
from synthesis.constraints import extract_constraints
from synthesis.enlarge import EnlargeParams, enlarge
from tests.synthesis.conftest import AT, LARGE


def _sv(path):
    return np.asarray(CompressedBTF(path).SV[:])


@pytest.mark.parametrize("rounds", ["kept", "none"])
def test_snapshots_equal_the_to_and_to_ps_runs(tmp_path, small_sample, large_truth, rounds, monkeypatch):
    """With rounds ("kept": no held-out border, so every round runs), and with none ("none": a blend made
    worse, so the held-out border keeps no round and the to+ps snapshot is made after the rounds; 'to' and
    'to+ps' runs never blend)."""
    import synthesis.enlarge as enlarge_module

    cset = extract_constraints(large_truth, "random10", seed=1, progress=False)

    def run(stages, out, **more):
        fixed = dict(holdout=0.0, alpha=3.0, blend_prior="sample") if rounds == "kept" else {}
        params = EnlargeParams(stages=stages, seed=2, max_rounds=2, **fixed)
        return enlarge(small_sample, cset, out, size=LARGE, sample_at=AT, params=params, progress=False, **more)

    if rounds == "none":
        blend = enlarge_module._blend
        monkeypatch.setattr(enlarge_module, "_blend", lambda *a: (blend(*a)[0] + 1.0, 0))
    snaps = {"to": tmp_path / "snap-to.btf", "to+ps": tmp_path / "snap-to-ps.btf"}
    full = run("full", tmp_path / "full.btf", snapshots=snaps)
    assert (len(full["round_changes"]) == 0) == (rounds == "none")
    run("to", tmp_path / "to.btf")
    run("to+ps", tmp_path / "to-ps.btf")
    np.testing.assert_array_equal(_sv(snaps["to"]), _sv(tmp_path / "to.btf"))
    np.testing.assert_array_equal(_sv(snaps["to+ps"]), _sv(tmp_path / "to-ps.btf"))
    assert not np.array_equal(_sv(snaps["to"]), _sv(snaps["to+ps"]))
    snap = CompressedBTF(snaps["to+ps"])
    assert snap.provenance["stages"] == "to+ps" and snap.provenance["snapshot_of"] == str(tmp_path / "full.btf")
    assert snap.attrs["sample_at"] == list(AT)


def test_snapshots_need_a_full_run_in_memory(tmp_path, small_sample, large_truth):
    cset = extract_constraints(large_truth, "top", seed=1, progress=False)
    for params, snaps in (
        (EnlargeParams(stages="to"), {"to": tmp_path / "a.btf"}),
        (EnlargeParams(), {"full": tmp_path / "a.btf"}),
        (EnlargeParams(tile=48), {"to": tmp_path / "a.btf"}),
    ):
        with pytest.raises(InputError, match="snapshots"):
            enlarge(small_sample, cset, tmp_path / "o.btf", size=LARGE, sample_at=AT, params=params, snapshots=snaps)
    assert not (tmp_path / "a.btf").exists() and not (tmp_path / "o.btf").exists()
