"""The HPIPM peer benchmark: refuses without the sources; runs when they are given.

HPIPM and BLASFEO are not dependencies: the run test needs ``MHE_QP_HPIPM_SRC`` and
``MHE_QP_BLASFEO_SRC`` (source trees of giaf/hpipm and giaf/blasfeo) and skips without them.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
from mhe_qp.scenarios.benchmarks import hpipm_peer


def test_refuses_without_sources(tmp_path, capsys):
    with pytest.raises(hpipm_peer.PeerSourceError, match="git clone"):
        hpipm_peer.build_peers(None, None, cache=tmp_path)
    with pytest.raises(hpipm_peer.PeerSourceError, match="not a HPIPM source tree"):
        hpipm_peer.build_peers(tmp_path, _fake_blasfeo(tmp_path), cache=tmp_path)
    assert hpipm_peer.main(["--horizons", "2"]) == 2
    assert "not dependencies of mhe-qp" in capsys.readouterr().err


def _fake_blasfeo(tmp_path: Path) -> Path:
    d = tmp_path / "blasfeo"
    (d / "include").mkdir(parents=True)
    (d / "include" / "blasfeo.h").write_text("")
    (d / "CMakeLists.txt").write_text("")
    return d


@pytest.mark.slow
@pytest.mark.skipif(
    not (os.environ.get("MHE_QP_HPIPM_SRC") and os.environ.get("MHE_QP_BLASFEO_SRC")),
    reason="MHE_QP_HPIPM_SRC / MHE_QP_BLASFEO_SRC not set (HPIPM is not a dependency)",
)
@pytest.mark.skipif(shutil.which("cmake") is None, reason="no cmake")
def test_runs_and_agrees(tmp_path):
    res = hpipm_peer.run(
        Path(os.environ["MHE_QP_HPIPM_SRC"]),
        Path(os.environ["MHE_QP_BLASFEO_SRC"]),
        (2,),
        calls=2000,
        rounds=2,
        cache=tmp_path / "peers",  # builds BLASFEO and HPIPM here (about a minute)
        work_dir=tmp_path / "work",
    )
    (row,) = res["rows"]
    assert row["ok"] and row["windows"] > 1000
    assert row["hpipm_max_rel_dz"] <= 1e-9 and row["ours_max_rel_dz"] <= 1e-9
