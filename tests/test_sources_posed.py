"""dm_vo.sources.posed.open_posed_source: 7-Scenes folders by their reader, everything else by open_source."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dm_vo.errors import DmVoError
from dm_vo.sources.files import FileFrameSource
from dm_vo.sources.posed import open_posed_source
from dm_vo.sources.sevenscenes import SevenScenesSource


def test_sevenscenes_scene_with_its_sequences_else_open_source(tmp_path) -> None:
    for s in (1, 2):
        seq = tmp_path / "stairs" / f"seq-{s:02d}"
        seq.mkdir(parents=True)
        cv2.imwrite(str(seq / "frame-000000.color.png"), np.zeros((48, 64, 3), np.uint8))
        cv2.imwrite(str(seq / "frame-000000.depth.png"), np.full((48, 64), 1000, np.uint16))
        np.savetxt(seq / "frame-000000.pose.txt", np.eye(4))
    src = open_posed_source(tmp_path / "stairs", [2])
    assert isinstance(src, SevenScenesSource) and [f.name for f in src] == ["seq-02/frame-000000.color.png"]
    (tmp_path / "imgs").mkdir()
    cv2.imwrite(str(tmp_path / "imgs" / "a.png"), np.zeros((48, 64), np.uint8))
    folder = open_posed_source(tmp_path / "imgs", intrinsics="50,50,32,24")
    assert isinstance(folder, FileFrameSource) and next(iter(folder)).intrinsics.fx == 50.0
    with pytest.raises(DmVoError, match="nothing: no such file or folder"):
        open_posed_source(tmp_path / "nothing")
