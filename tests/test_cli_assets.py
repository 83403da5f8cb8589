"""``pica-mi assets import-ict`` on the original ICT-FaceKit OBJ layout."""
from __future__ import annotations

import shutil

import numpy as np


def test_import_ict_folder_writes_a_loadable_head(ict_dir, tmp_path, capsys):
    from pica_mi.cli.main import main
    from pica_mi.head import HeadModel

    src = tmp_path / "FaceXModel"
    src.mkdir()
    for name in ("generic_neutral_mesh.obj.gz", "jawOpen.obj.gz", "identity000.obj.gz"):
        shutil.copy(ict_dir / name, src / name)
    out = tmp_path / "ict_head.npz"
    assert main(["assets", "import-ict", str(src), "--out", str(out), "--coarse", "1500"]) == 0
    head = HeadModel.load_npz(out)
    assert head.expression_names == ["jawOpen"] and head.identity_names == ["identity000"]
    assert np.abs(head.expression_deltas[0]).max() > 5.0  # mm
    coarse = HeadModel.load_npz(tmp_path / "ict_head_coarse.npz")
    assert 1200 <= len(coarse.vertices) <= 1800
    assert "1 expressions" in capsys.readouterr().out


def test_import_ict_missing_path_is_a_clear_error(tmp_path, capsys):
    from pica_mi.cli.main import main

    assert main(["assets", "import-ict", str(tmp_path / "nope"), "--out", str(tmp_path / "x.npz")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("pica-mi: error:") and "nope" in err
    assert not (tmp_path / "x.npz").exists()
