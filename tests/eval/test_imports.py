"""The evaluation path imports no torch (nor OpenCV): ``lxl-kitti-eval`` starts in a fraction of a second."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

DATA = Path(__file__).parent / "data"

_SCRIPT = """
import json, sys
import lxl.data.kitti, lxl.errors, lxl.eval, lxl.eval.cli, lxl.io
after_import = sorted(m for m in ("torch", "cv2", "lxl.data.readers", "lxl.geometry") if m in sys.modules)
code = lxl.eval.cli.main(["--gt", sys.argv[1], "--pred", sys.argv[2], "--quiet", "--iou", "exact", "--with-2d"])
after_run = sorted(m for m in ("torch", "cv2", "lxl.data.readers", "lxl.geometry") if m in sys.modules)
print(json.dumps({"code": code, "after_import": after_import, "after_run": after_run}))
"""


def test_evaluation_imports_and_runs_without_torch():
    proc = subprocess.run(
        [sys.executable, "-c", _SCRIPT, str(DATA / "vod_dontcare" / "gt"), str(DATA / "vod_dontcare" / "pred")],
        capture_output=True, text=True, check=True,
    )
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out == {"code": 0, "after_import": [], "after_run": []}, proc.stderr


def test_split_and_tags_read_through_the_readers_still_without_torch(tmp_path):
    split = tmp_path / "val.txt"
    split.write_text("1\n6\n")
    script = ("import sys, lxl.eval.cli as c; code = c.main(['--gt', sys.argv[1], '--pred', sys.argv[2], '--quiet', "
              "'--split', sys.argv[3], '--tags', sys.argv[4]]); print(code, 'torch' in sys.modules)")
    proc = subprocess.run([sys.executable, "-c", script, str(DATA / "vod_dontcare" / "gt"),
                           str(DATA / "vod_dontcare" / "pred"), str(split), str(tmp_path)],
                          capture_output=True, text=True, check=True)
    assert proc.stdout.split() == ["0", "False"], proc.stderr


def test_lxl_data_still_gives_the_readers():
    proc = subprocess.run(
        [sys.executable, "-c", "import sys, lxl.data; print('torch' in sys.modules); "
                               "from lxl.data import open_dataset; print(open_dataset.__module__)"],
        capture_output=True, text=True, check=True,
    )
    assert proc.stdout.split() == ["False", "lxl.data.readers"]
