"""The embodiment demo writes one PNG strip per suite."""
import pytest

# the demo extra (imageio) is optional on a bare GPU node (setup.sh --offline): skip there
imageio = pytest.importorskip("imageio.v2")
pytest.importorskip("cv2")                   # opencv-python or opencv-python-headless

from envs import demo, get_suite  # noqa: E402


def test_demo_writes_a_strip(tmp_path, capsys):
    paths = demo.main(out_dir=str(tmp_path), steps=2, suites=["quadruped_mass"], workers=1)
    assert [p.rsplit("/", 1)[-1] for p in paths] == ["quadruped_mass.png"]
    img = imageio.imread(paths[0])
    n = get_suite("quadruped_mass").num_embodiments
    assert img.shape[0] == n * (64 + 2) and img.shape[2] == 3
    assert img.std() > 10
    assert "backend=" in capsys.readouterr().out
