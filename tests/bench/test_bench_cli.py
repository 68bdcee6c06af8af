"""``lxl-bench`` (``lxl.bench.cli``): a bad thresholds file is refused before anything is measured."""

import pytest
import yaml

from lxl.bench.cli import main


def test_a_bad_thresholds_file_is_a_usage_error(tmp_path, capsys):
    bad = tmp_path / "bench.yaml"
    bad.write_text(yaml.safe_dump({"targets": {"lift_speedup_min": 10.0}, "precision": {}}))
    with pytest.raises(SystemExit) as exc:
        main(["--preset", "smoke", "--quick", "--thresholds", str(bad)])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--thresholds" in err and str(bad) in err and "missing lss_pooling_speedup_min" in err


def test_a_missing_thresholds_file_is_a_usage_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--thresholds", str(tmp_path / "none.yaml")])
    assert exc.value.code == 2 and "none.yaml" in capsys.readouterr().err
