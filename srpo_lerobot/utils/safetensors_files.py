"""Reading safetensors files with errors that name the file and the fix: safetensors itself says
only "invalid header length" or "incomplete metadata" for a truncated file."""

from __future__ import annotations

from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import load_file


class CorruptFileError(ValueError):
    """A safetensors file that cannot be read (truncated by a full disk or a kill, or not one)."""


def _corrupt(path: Path, error: Exception, fix: str) -> CorruptFileError:
    return CorruptFileError(f"{path} is truncated or corrupt ({error}): {fix}")


def check_safetensors(path: Path, fix: str) -> None:
    """Parse `path`'s header (cheap: no tensor is read); safetensors checks that the header
    covers the whole file, so a truncated file fails here."""
    try:
        with safe_open(str(path), framework="pt") as handle:
            handle.keys()
    except Exception as error:  # safetensors raises SafetensorError, OSError, ...
        raise _corrupt(path, error, fix) from None


def read_safetensors(path: Path, fix: str) -> dict[str, torch.Tensor]:
    """`safetensors.torch.load_file`, with the path and `fix` in the error."""
    try:
        return load_file(path)
    except Exception as error:
        raise _corrupt(path, error, fix) from None
