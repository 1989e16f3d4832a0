"""srpo-online's files: a round's checkpoint (policy + optimizer, written atomically, `last`
repointed), the stored run config and the check that a resumed run asks for the same settings."""

import json
import shutil
from pathlib import Path

import torch

from srpo_lerobot.rl.online.configuration import ADDED_SETTINGS, RESUMABLE_CHANGES, OnlineConfig
from srpo_lerobot.utils.atomic_files import atomic_path, write_json_atomically

ROUNDS_DIR = "rounds"
LAST_LINK = "last"
POLICY_DIR = "pretrained_model"
TRAINING_STATE = "training_state.pt"
LOG_FILE = "log.json"
CONFIG_FILE = "online_config.json"


def save_round(
    out: Path,
    round_index: int,
    policy,
    preprocessor,
    postprocessor,
    optimizer,
    entry: dict,
    keep_rounds: int = 0,
) -> Path:
    """Write the round's checkpoint and repoint `last` (both atomically), then delete all but
    the newest `keep_rounds` round checkpoints (0: none)."""
    rounds = out / ROUNDS_DIR
    final = rounds / f"round_{round_index:04d}"
    with atomic_path(final) as tmp:
        (tmp / POLICY_DIR).mkdir(parents=True)
        policy.save_pretrained(tmp / POLICY_DIR)
        preprocessor.save_pretrained(tmp / POLICY_DIR)
        postprocessor.save_pretrained(tmp / POLICY_DIR)
        state = {"round": round_index, "optimizer": optimizer.state_dict()}
        torch.save(state, tmp / TRAINING_STATE)
        write_json_atomically(tmp / "round.json", entry)
    with atomic_path(rounds / LAST_LINK) as link:
        link.symlink_to(final.name)
    if keep_rounds:
        for old in sorted(rounds.glob("round_[0-9]*"))[:-keep_rounds]:
            shutil.rmtree(old)
    return final


def prepare_output(cfg: OnlineConfig) -> tuple[int, list[dict], Path | None]:
    """Fresh run: refuse an existing run. Resume: check the recipe, return where to go on."""
    out = Path(cfg.output_dir)
    stored = out / CONFIG_FILE
    if not cfg.resume:
        if stored.exists():
            raise FileExistsError(
                f"{out} already holds an srpo-online run; pass --resume=true to continue it or "
                "choose a new --output_dir"
            )
        out.mkdir(parents=True, exist_ok=True)
        write_json_atomically(stored, cfg.recipe())
        return 0, [], None
    if not stored.exists():
        raise FileNotFoundError(f"--resume=true but {stored} does not exist: nothing to resume")
    previous = {**ADDED_SETTINGS, **json.loads(stored.read_text())}
    current = json.loads(json.dumps(cfg.recipe()))
    changed = sorted(
        k
        for k in set(previous) | set(current)
        if k not in RESUMABLE_CHANGES and previous.get(k) != current.get(k)
    )
    if changed:
        raise ValueError(
            f"--resume=true with different settings than the stored run ({', '.join(changed)}); "
            f"use the same flags as the run in {out}, or a new --output_dir"
        )
    last = out / ROUNDS_DIR / LAST_LINK
    if not last.exists():
        return 0, [], None
    state = torch.load(last.resolve() / TRAINING_STATE, weights_only=False)
    log = json.loads((out / LOG_FILE).read_text())[: state["round"] + 1]
    return state["round"] + 1, log, last.resolve()
