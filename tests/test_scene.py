import re
import subprocess
import sys

import numpy as np
import pytest

from workbench.errors import SceneError
from workbench.scene import DEFAULT_SCENE, load_scene, write_resolved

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
    ("compartment name not an identifier", lambda s: s.replace("[compartments.M]", '[compartments."M->1"]'),
     "compartments.M->1"),
    ("compartment name too long", lambda s: s.replace("[compartments.M]", f"[compartments.{'M' * 17}]"),
     "compartments.MMMM"),
    ("one compartment", lambda s: s[:s.index("[compartments.M]")], "'compartments'"),
    ("compartment not a table", lambda s: s.replace("[compartments.B]", "[compartments]\nX = 1\n[compartments.B]"),
     "compartments.X"),
    ("problem of an unknown compartment", lambda s: s.replace('name = "bimanual_shelf"',
                                                              'name = "bimanual_shelf"\nproblems = ["B->X"]'),
     "'problems'"),
    ("problem from a compartment to itself", lambda s: s.replace('name = "bimanual_shelf"',
                                                                 'name = "bimanual_shelf"\nproblems = ["B->B"]'),
     "'problems'"),
    ("problems not strings", lambda s: s.replace('name = "bimanual_shelf"', 'name = "bimanual_shelf"\nproblems = [1]'),
     "'problems'"),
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
    """The README's figures for the shipped scene: the hands pass every opening with 4.6 cm to spare (the nearest
    board; the other one is 5.0 cm away) and the straight chord in u between any two compartments collides, 6 of 6;
    `workbench scene check` prints exactly these."""
    from workbench.bench.scene_report import chord_collides, opening_clearance, report

    scene = ws.scene
    assert scene.compartment_names == ("B", "M", "T")
    assert scene.problems == (("B", "M"), ("B", "T"), ("M", "B"), ("M", "T"), ("T", "B"), ("T", "M"))
    for c in scene.compartment_names:
        q = scene.compartments[c].q
        assert q is not None and q.shape == (14,)
        assert opening_clearance(ws, q) == pytest.approx(0.046, abs=5e-4)  # README: 4.6 cm to spare
    assert [a + b for a, b in scene.problems if not chord_collides(ws, a, b)] == []  # README: 6 of 6 collide
    text, ok = report(ws)
    assert ok, text
    assert "chords in u that collide: 6 of 6 " in text
    assert text.count("opening clearance 4.6 cm ok") == 3, text


def test_write_resolved_round_trip(tmp_path):
    path = tmp_path / "scene.toml"
    path.write_text(GOOD)
    scene = load_scene(path)
    new = {c: scene.compartments[c].q + 0.001 * k for k, c in enumerate(scene.compartment_names)}
    write_resolved(scene, new)
    again = load_scene(path)
    for c in scene.compartment_names:
        np.testing.assert_array_equal(again.compartments[c].q, new[c])
    assert path.read_text().count("q = [") == 3


def custom_compartments_text(names: list[str], with_q: bool = False) -> str:
    """The shipped scene's text with its compartments replaced by `names` (each a copy of B's table, in order)."""
    head = GOOD[:GOOD.index("[compartments.B]")]
    b_table = GOOD[GOOD.index("[compartments.B]"):GOOD.index("[compartments.M]")]
    if not with_q:
        b_table = re.sub(r"\n\n?q = \[[^\]]*\]", "", b_table)
    return head + "".join(b_table.replace("[compartments.B]", f"[compartments.{n}]") + "\n" for n in names)


def test_compartments_come_from_the_file_in_its_order(tmp_path):
    names = ["top_left", "A", "b2", "Z_9"]
    path = tmp_path / "scene.toml"
    path.write_text(custom_compartments_text(names))
    scene = load_scene(path)
    assert scene.compartment_names == tuple(names)
    assert scene.problems == tuple((a, b) for a in names for b in names if a != b)
    assert len(scene.problems) == 12 and all(a != b for a, b in scene.problems)
    assert all(scene.compartments[n].q is None for n in names)
    np.testing.assert_array_equal(scene.compartments["Z_9"].book_pose, load_scene(DEFAULT_SCENE).compartments["B"]
                                  .book_pose)


def test_problems_key_restricts_the_problems_in_its_order(tmp_path):
    path = tmp_path / "scene.toml"
    path.write_text(GOOD.replace('name = "bimanual_shelf"', 'name = "bimanual_shelf"\nproblems = ["T->B", "M -> T"]'))
    scene = load_scene(path)
    assert scene.problems == (("T", "B"), ("M", "T"))
    assert scene.compartment_names == ("B", "M", "T")
    path.write_text(GOOD.replace('name = "bimanual_shelf"', 'name = "bimanual_shelf"\nproblems = ["T->B", "T->B"]'))
    with pytest.raises(SceneError, match="listed twice"):
        load_scene(path)


def test_write_resolved_with_custom_compartments(tmp_path):
    """Configurations land in their own tables, after the table's last key, whatever the names; a name the file
    has no table for is refused and the file is left as it was."""
    path = tmp_path / "scene.toml"
    path.write_text(custom_compartments_text(["low", "high", "top_left"]) + "# a closing comment\n")
    scene = load_scene(path)
    rng = np.random.default_rng(3)
    new = {c: rng.uniform(-2.5, 2.5, 14) for c in ("top_left", "low")}  # a subset, not in file order
    write_resolved(scene, new)
    again = load_scene(path)
    for c in new:
        np.testing.assert_array_equal(again.compartments[c].q, new[c])
    assert again.compartments["high"].q is None
    text = path.read_text()
    assert text.endswith("# a closing comment\n") and text.count("q = [") == 2
    low = text[text.index("[compartments.low]"):text.index("[compartments.high]")]
    assert low.rstrip().splitlines()[-1].startswith("q = [")  # after the table's keys, before the blank line
    write_resolved(again, {"low": new["low"] + 1.0})  # replaces, does not add
    assert path.read_text().count("q = [") == 2
    np.testing.assert_array_equal(load_scene(path).compartments["low"].q, new["low"] + 1.0)
    before = path.read_text()
    with pytest.raises(SceneError, match="nowhere"):
        write_resolved(again, {"nowhere": new["low"]})
    assert path.read_text() == before
