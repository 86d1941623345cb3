import re
import subprocess
import sys

import numpy as np
import pytest

from workbench.errors import SceneError
from workbench.scene import DEFAULT_SCENE, PROBLEMS, load_scene, write_resolved

GOOD = DEFAULT_SCENE.read_text()

# (description, transform of the good file's text, key the message must name)
MALFORMED = [
    ("toml syntax", lambda s: s.replace("[book]", "[book"), "TOML syntax"),
    ("missing table", lambda s: re.sub(r"\[collision\]\nmargin = [^\n]*\n", "", s), "'collision'"),
    ("wrong version", lambda s: s.replace("schema_version = 1", "schema_version = 7"), "schema_version"),
    ("short vector", lambda s: s.replace("size = [0.17, 0.24, 0.03]", "size = [0.17, 0.24]"), "book.size"),
    ("negative mass", lambda s: s.replace("mass = 0.6", "mass = -1.0"), "book.mass"),
    ("unphysical inertia", lambda s: s.replace("inertia = [0.002925, 0.00149, 0.004325]",
                                               "inertia = [0.001, 0.001, 0.01]"), "book.inertia"),
    ("unknown key", lambda s: s.replace("[book]", "[book]\ncolour = 'red'"), "book.colour"),
    ("absolute urdf", lambda s: s.replace('urdf = "panda_description/urdf/panda.urdf"', 'urdf = "/etc/passwd"'),
     "robot.urdf"),
    ("missing urdf", lambda s: s.replace("urdf/panda.urdf", "urdf/nope.urdf"), "robot.urdf"),
    ("bad branch sign", lambda s: s.replace("shoulder_sign = 1", "shoulder_sign = 0"), "chart.shoulder_sign"),
    ("string for number", lambda s: re.sub(r"\nmargin = [0-9.]+", '\nmargin = "small"', s), "collision.margin"),
    ("nan in vector", lambda s: re.sub(r"book_xyz = \[[^,]+,", "book_xyz = [nan,", s, count=1),
     "compartments.B.book_xyz"),
    ("short q", lambda s: re.sub(r"(q = \[[^\]]*), [^,\]]+\]", r"\1]", s, count=1), "compartments.B.q"),
    ("duplicate box", lambda s: s.replace('name = "board_1"', 'name = "board_0"'), "shelf.boxes"),
    ("opening inverted", lambda s: re.sub(r"opening_hi = \[[^\]]+\]", "opening_hi = [0.68, 0.23, 0.0]", s, count=1),
     "compartments.B.opening_hi"),
    ("hands on top of each other", lambda s: s.replace("right_tcp_xyz = [0.0, -0.10, 0.0]",
                                                       "right_tcp_xyz = [0.0, 0.09, 0.0]"), "grasp.right_tcp_xyz"),
    ("bad model", lambda s: s.replace('model = "panda"', 'model = "ur5"'), "robot.model"),
]


@pytest.mark.parametrize(("case", "mutate", "key"), MALFORMED, ids=[m[0] for m in MALFORMED])
def test_malformed_scene_gives_clear_error(tmp_path, case, mutate, key):
    bad = mutate(GOOD)
    assert bad != GOOD, f"mutation '{case}' did not change the file"
    path = tmp_path / "bad.toml"
    path.write_text(bad)
    with pytest.raises(SceneError) as info:
        load_scene(path)
    assert str(path) in str(info.value) and key in str(info.value)


def test_unreadable_scene_files(tmp_path):
    with pytest.raises(SceneError, match="not found"):
        load_scene(tmp_path / "absent.toml")
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(SceneError, match="UTF-8"):
        load_scene(binary)


def test_cli_reports_scene_error_without_traceback(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(GOOD.replace("mass = 0.6", "mass = -1.0"))
    proc = subprocess.run([sys.executable, "-m", "workbench.cli", "--scene", str(path), "scene", "check"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "book.mass" in proc.stderr and "Traceback" not in proc.stderr


def test_default_scene_is_complete_and_real(ws):
    from workbench.bench.scene_report import chord_collides, opening_clearance

    scene = ws.scene
    assert len(PROBLEMS) == 6
    for c in "BMT":
        q = scene.compartments[c].q
        assert q is not None and q.shape == (14,)
        assert opening_clearance(ws, q) == pytest.approx(0.046, abs=5e-4)  # README: 4.6 cm to spare
    assert [a + b for a, b in PROBLEMS if not chord_collides(ws, a, b)] == []  # README: every chord collides, 6 of 6


def test_write_resolved_round_trip(tmp_path):
    path = tmp_path / "scene.toml"
    path.write_text(GOOD)
    scene = load_scene(path)
    new = {c: scene.compartments[c].q + 0.001 * k for k, c in enumerate("BMT")}
    write_resolved(scene, new)
    again = load_scene(path)
    for c in "BMT":
        np.testing.assert_array_equal(again.compartments[c].q, new[c])
    assert path.read_text().count("q = [") == 3
