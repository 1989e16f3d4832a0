"""Task strings -> word ids with no vocabulary file: the language input of our policies.

Lower-cased words are hashed with BLAKE2b, stable across processes and machines (unlike Python's
salted `hash`), so a checkpoint loads offline and an unseen instruction still gets ids; colliding
words share an embedding row. Id 0 is never produced: it is left for padding.
"""

from __future__ import annotations

import hashlib
import re

WORD = re.compile(r"[a-z0-9]+")


def word_id(word: str, vocab_size: int) -> int:
    """The id of one word, in [1, vocab_size)."""
    if vocab_size < 2:
        raise ValueError(f"vocab_size must be >= 2 (id 0 is padding), got {vocab_size}")
    digest = hashlib.blake2b(word.encode(), digest_size=8).digest()
    return 1 + int.from_bytes(digest, "little") % (vocab_size - 1)


def task_word_ids(task: str, vocab_size: int) -> list[int]:
    """The ids of a task string's lower-cased words, in order."""
    return [word_id(word, vocab_size) for word in WORD.findall(task.lower())]
