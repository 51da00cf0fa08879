"""Data files shipped with the runtime (the YuMi URDF, the bundled simulator policy)."""
from pathlib import Path

ASSETS_DIR = Path(__file__).resolve().parent
