"""Robot models (MJCF). Each model folder holds `<model>.xml`, `scene.xml` and a README with provenance."""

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
