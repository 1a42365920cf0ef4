"""Deploy graph files (TOML). The launcher is `locoman launch`."""
from pathlib import Path

DEPLOY_DIR = Path(__file__).resolve().parent
DEFAULT_GRAPH = DEPLOY_DIR / "local.toml"
