"""Robot models (MJCF). Each model folder holds `<model>.xml`, `scene.xml` and a README with provenance."""

from pathlib import Path

MODELS_DIR = Path(__file__).resolve().parent
CENTAURO_DIR = MODELS_DIR / "centauro"
CENTAURO_XML = CENTAURO_DIR / "centauro.xml"
CENTAURO_SCENE_XML = CENTAURO_DIR / "scene.xml"
