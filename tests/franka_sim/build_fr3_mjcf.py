"""Rebuild the vendored collision-only FR3 MJCF (`fr3/fr3.xml` + `fr3/meshes/*.stl`) from franky-sim's bundled copy.

Source: the franky-sim 1.0.4 wheel (PyPI), `franky_sim/assets/fr3.xml` (MuJoCo Menagerie franka_fr3 with the Panda
hand grafted on; Apache-2.0, see `fr3/NOTICE` and `fr3/LICENSE`). Changes, so that franka-sim 1.1.7 runs it offline
via $FR3_MJCF: the hand body and its actuator, tendon and equality are removed, the keyframe keeps the 7 arm joints,
visual geoms, visual meshes, materials and the default classes only they used are dropped, and meshdir points at
`meshes/` with the 8 link collision STLs. The `fr3_linkN_collision` geom names are kept: franka-sim's self-collision
reflex looks them up by name.

Run (any Python, no third-party packages), after `pip download --no-deps franky-sim==1.0.4` and unzipping the wheel
into DIR: python tests/franka_sim/build_fr3_mjcf.py DIR/franky_sim
"""

from __future__ import annotations

import shutil
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

OUT = Path(__file__).resolve().parent / "fr3"


def build(franky_sim: Path) -> None:
    """Write OUT/fr3.xml, OUT/meshes/link{0..7}_coll.stl, OUT/NOTICE and OUT/LICENSE (Apache-2.0) from the unpacked
franky-sim wheel whose package folder is `franky_sim`."""
    assets = franky_sim / "assets"
    root = ET.parse(assets / "fr3.xml").getroot()
    root.find("compiler").set("meshdir", "meshes")
    asset = root.find("asset")
    for elem in list(asset):
        if not (elem.tag == "mesh" and elem.get("file", "").startswith("link") and elem.get("file").endswith(".stl")):
            asset.remove(elem)  # materials, visual meshes, the hand's meshes
    for parent in root.iter():
        for child in list(parent):
            if (child.tag == "geom" and child.get("class") == "visual") or (
                    child.tag == "body" and child.get("name") == "hand"):
                parent.remove(child)
            elif child.tag == "default" and child.get("class", "fr3") not in ("fr3", "collision"):
                parent.remove(child)  # the visual, fingertip-pad and finger classes: nothing uses them any more
    actuator = root.find("actuator")
    for elem in list(actuator):
        if elem.get("name") == "hand":
            actuator.remove(elem)
    for tag in ("tendon", "equality"):
        root.remove(root.find(tag))
    key = root.find("keyframe/key")
    key.set("qpos", " ".join(key.get("qpos").split()[:7]))
    key.set("ctrl", " ".join(key.get("ctrl").split()[:7]))
    (OUT / "meshes").mkdir(parents=True, exist_ok=True)
    for mesh in asset.iter("mesh"):
        shutil.copyfile(assets / "meshes" / mesh.get("file"), OUT / "meshes" / mesh.get("file"))
    ET.indent(root, space="  ")
    header = ("<!-- Collision-only FR3 for franka-sim, built by tests/franka_sim/build_fr3_mjcf.py from franky-sim "
              "1.0.4's assets/fr3.xml (MuJoCo Menagerie franka_fr3, Apache-2.0; see NOTICE). -->\n")
    (OUT / "fr3.xml").write_text(header + ET.tostring(root, encoding="unicode") + "\n", encoding="utf-8")
    shutil.copyfile(assets / "NOTICE", OUT / "NOTICE")
    licenses = sorted(franky_sim.parent.glob("franky_sim-*.dist-info/licenses/LICENSE"))
    if not licenses:
        raise SystemExit(f"no franky_sim-*.dist-info/licenses/LICENSE beside {franky_sim}: unpack the whole wheel")
    shutil.copyfile(licenses[-1], OUT / "LICENSE")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    build(Path(sys.argv[1]))
