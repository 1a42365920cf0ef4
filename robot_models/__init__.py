"""Robot models (MJCF). Each model folder holds `<model>.xml`, `scene.xml` and a README with provenance."""

import functools
import xml.etree.ElementTree as ET
from pathlib import Path

MODELS_DIR = Path(__file__).resolve().parent
CENTAURO_DIR = MODELS_DIR / "centauro"
CENTAURO_XML = CENTAURO_DIR / "centauro.xml"
CENTAURO_SCENE_XML = CENTAURO_DIR / "scene.xml"
CENTAURO_WHEELS_XML = CENTAURO_DIR / "centauro_wheels.xml"  # free-floating pelvis on its wheels (generated)
CENTAURO_WHEELS_SCENE_XML = CENTAURO_DIR / "scene_wheels.xml"  # scene.xml with centauro_wheels.xml (generated)


def scene_xml(base: str) -> Path:
    """The scene of sim.base `base`: "wheels" (scene_wheels.xml) or "ideal" (scene.xml)."""
    return {"wheels": CENTAURO_WHEELS_SCENE_XML, "ideal": CENTAURO_SCENE_XML}[base]


@functools.cache
def actuator_ctrlrange(name: str, path: Path = CENTAURO_XML) -> tuple[float, float]:
    """The `ctrlrange` of the actuator `name` in a model file (read as XML: no MuJoCo needed)."""
    for el in ET.parse(path).getroot().iter():
        if el.get("name") == name and el.get("ctrlrange") is not None:
            lo, hi = (float(x) for x in el.get("ctrlrange").split())
            return lo, hi
    raise KeyError(f"no actuator {name!r} with a ctrlrange in {path}")
