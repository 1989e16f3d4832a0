"""Where the repository's recipe folders are (the project is installed editable from its clone)."""

from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]
DATASET_RECIPES = REPO_ROOT / "datasets"
POLICY_RECIPES = REPO_ROOT / "policies"
