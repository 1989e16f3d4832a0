"""Processors of `srpo_flow`: LeRobot's default steps plus a task tokeniser that needs no download
(hashed words, `srpo_lerobot.policies.task_words`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from lerobot.processor import (
    PolicyAction,
    PolicyProcessorPipeline,
    ProcessorStepRegistry,
    TokenizerProcessorStep,
    make_default_policy_processor_steps,
    make_policy_processor_pipelines,
)

from srpo_lerobot.policies.task_words import task_word_ids

from .configuration_srpo_flow import SRPOFlowConfig

PAD_ID = 0


class HashedWordTokenizer:
    """Callable like a `transformers` tokenizer: texts -> `input_ids` and `attention_mask`."""

    def __init__(self, vocab_size: int):
        self.vocab_size = vocab_size

    def __call__(
        self,
        text: str | list[str],
        max_length: int,
        truncation: bool = True,
        padding: str = "max_length",
        padding_side: str = "right",
        return_tensors: str = "pt",
    ) -> dict[str, torch.Tensor]:
        if return_tensors != "pt":
            raise ValueError(f"Only return_tensors='pt' is supported, got {return_tensors!r}")
        if padding not in ("max_length", "longest"):
            raise ValueError(f"padding must be 'max_length' or 'longest', got {padding!r}")
        if padding_side not in ("left", "right"):
            raise ValueError(f"padding_side must be 'left' or 'right', got {padding_side!r}")
        texts = [text] if isinstance(text, str) else list(text)
        ids = [task_word_ids(t, self.vocab_size) for t in texts]
        if truncation:
            ids = [row[:max_length] for row in ids]
        width = max([max_length if padding == "max_length" else 1, *map(len, ids)])
        input_ids = torch.full((len(ids), width), PAD_ID, dtype=torch.long)
        for i, row in enumerate(ids):
            start = width - len(row) if padding_side == "left" else 0
            input_ids[i, start : start + len(row)] = torch.tensor(row, dtype=torch.long)
        return {"input_ids": input_ids, "attention_mask": input_ids != PAD_ID}


@dataclass
@ProcessorStepRegistry.register(name="srpo_flow_hashed_word_tokenizer")
class HashedWordTokenizerProcessorStep(TokenizerProcessorStep):
    """LeRobot's `TokenizerProcessorStep` (task lookup, device, features) with the hashed-word
    tokeniser instead of a hub tokenizer; `tokenizer_name` / `tokenizer` are not used."""

    vocab_size: int = 1024

    def __post_init__(self):
        self.input_tokenizer = HashedWordTokenizer(self.vocab_size)

    def get_config(self) -> dict[str, Any]:
        return {**super().get_config(), "vocab_size": self.vocab_size}


def make_srpo_flow_pre_post_processors(
    config: SRPOFlowConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    """Rename -> batch -> tokenise the task -> device -> normalise (mean/std from dataset stats);
    actions: unnormalise -> cpu. The same order as LeRobot's SmolVLA pipelines."""
    steps = make_default_policy_processor_steps(config, dataset_stats)
    input_steps = [
        steps.rename_observations,
        steps.add_batch_dim,
        HashedWordTokenizerProcessorStep(
            vocab_size=config.tokenizer_vocab_size,
            max_length=config.tokenizer_max_length,
            padding="max_length",
            padding_side="right",
        ),
        steps.to_device,
        steps.normalize,
    ]
    output_steps = [steps.unnormalize, steps.to_cpu]
    return make_policy_processor_pipelines(input_steps=input_steps, output_steps=output_steps)
