"""Where the repository's recipe folders are (the project is installed editable from its clone)."""

from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]
DATASET_RECIPES = REPO_ROOT / "datasets"
POLICY_RECIPES = REPO_ROOT / "policies"


def repo_relative(path: Path) -> str:
    """`path` as written in result files: relative to the clone when inside it (so results hold
    no machine's paths), else as given (a user's own recipe)."""
    resolved = Path(path).resolve()
    return str(resolved.relative_to(REPO_ROOT)) if resolved.is_relative_to(REPO_ROOT) else str(path)


def without_repo_root(text: str) -> str:
    """`text` (e.g. a recorded command) with the clone's absolute path prefix removed, so result
    files name recipes as `datasets/x.yaml` whichever clone or machine ran them."""
    return text.replace(f"{REPO_ROOT}/", "")
