"""Where the real AerialVLN demo episode lives: `../shared/data/aerialvln_demo` beside the repo."""
from pathlib import Path

DEMO = Path(__file__).resolve().parents[2] / "shared" / "data" / "aerialvln_demo"
