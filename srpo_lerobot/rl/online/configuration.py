"""srpo-online's configuration: the policy, the tasks and their initial states, rollouts per round,
the reward (SRPO, binary GRPO, sim-ranked ablation) and the GRPO objective's settings."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

from lerobot.configs import PreTrainedConfig, parser

from sim_xarm7.recording import resolve_tasks
from srpo_lerobot.rewards.srpo.clusters import ClusterConfig
from srpo_lerobot.rewards.srpo.encoders import EncoderConfig
from srpo_lerobot.rewards.srpo.encoders.world_model import WorldModelConfig
from srpo_lerobot.rewards.srpo.trajectory_rewards import (
    REWARDS,
    check_failure_scale,
)
from srpo_lerobot.rl.online.groups import check_keep_failed_groups
from srpo_lerobot.rl.online.grpo import (
    check_loss_mean_flag,
)

# Flags that may change between a run and its resumption (they do not change the results).
RESUMABLE_CHANGES = ("rounds", "num_workers", "num_threads", "resume", "keep_rounds")
# Settings added after runs were stored, with the value that reproduces those runs: a stored run
# config without one of them ran with this value.
ADDED_SETTINGS = {
    "keep_failed_groups": "never",
    "reference_root": None,
    "eval_every": 0,
    "heldout_layouts": 32,
    "heldout_seed": None,
    "heldout_temperature": 0.0,
    "greedy_decoding": "argmax",
}


@dataclass
class OnlineConfig:
    # A task name, comma-separated names, or `all`.
    task: str = "put_apple"
    # The starting policy: --policy.path=DIR (a `pretrained_model` folder written by srpo-train).
    policy: PreTrainedConfig | None = None
    output_dir: Path | None = None
    seed: int = 0
    rounds: int = 20
    # Rollouts per initial state (the GRPO group).
    group_size: int = 8
    # Initial states (groups) per task and round, drawn from a pool of `initial_states` per task.
    groups_per_round: int = 4
    initial_states: int = 8
    # Explicit env seeds for the pool (e.g. the demonstration's own layout); overrides the draw.
    env_seeds: list[int] | None = None
    # srpo: failures get alpha * sigmoid(z) from the success clusters; binary: plain GRPO;
    # sim_progress: SRPO's map on the sim's ground-truth progress (privileged; an upper bound).
    reward: str = "srpo"
    alpha: float = 0.8
    # sigma of z: `failures` (the paper: the batch's failures) or `batch` (every rollout's
    # distance, so failures that all fail alike are not spread over the sigmoid; see
    # trajectory_rewards).
    failure_scale: str = "failures"
    # The progress model's video encoder (world_model needs --encoder.path=CHECKPOINT).
    encoder: EncoderConfig = field(default_factory=WorldModelConfig)
    clusters: ClusterConfig = field(default_factory=ClusterConfig)
    # Skip groups whose success rate is outside [min_group_success, max_group_success] (the
    # reference code does; with binary rewards such groups have zero advantage anyway).
    filter_groups: bool = True
    min_group_success: float = 0.1
    max_group_success: float = 0.9
    # Groups below the band (e.g. no success): `auto` keeps them when their failures got graded
    # rewards (SRPO with a success of their task in the round's batch, or --reference_root),
    # `always` keeps them, `never` skips them (the band alone; values that YAML reads as no bool).
    keep_failed_groups: str = "auto"
    # Fixed external success references (the paper's Fig. 9 ablation): a LeRobotDataset folder
    # whose successful episodes of each task are embedded with the same encoder and clustered in
    # place of the batch's successes. None: the batch's successes.
    reference_root: Path | None = None
    # Held-out measurement: at round 0 and every eval_every rounds (0 = never), one rollout per
    # held-out layout (drawn apart from the training pool, never trained on) before the round.
    eval_every: int = 0
    heldout_layouts: int = 32
    # Seed of the held-out draw (None = --seed); fix it to compare runs of several seeds.
    heldout_seed: int | None = None
    # Held-out rollouts' temperature: 0 decides greedily (argmax tokens).
    heldout_temperature: float = 0.0
    # Sampling temperature of the rollouts; log-probs and KL use the same temperature.
    temperature: float = 1.6
    clip_low: float = 0.2
    clip_high: float = 0.28
    # Weight of KL(pi || pi_ref) to the frozen starting policy.
    kl_coef: float = 0.01
    # How the loss averages over the kept rollouts' action tokens: `rollout` (each rollout alike,
    # GRPO's per-sequence mean) or `token` (every executed token alike, DAPO), see
    # grpo.token_weights. Token means let the 200-step failures outweigh the short successes: on
    # put_apple GRPO reached 90 percent on 1 of 3 seeds with it, on 3 of 3 with `rollout` (README).
    loss_mean: str = "rollout"
    lr: float = 1e-4
    epochs: int = 1
    # Policy decisions (observation + action chunk) per gradient step.
    minibatch_size: int = 64
    grad_clip_norm: float = 1.0
    # Simulation processes (0 = simulate in this process).
    num_workers: int = 2
    # Episode step limit; None keeps each task's own limit.
    max_episode_steps: int | None = None
    # Camera whose video is embedded for the reward.
    video_camera: str = "front"
    # Camera size when the policy reads no camera (otherwise the policy's image size is used).
    image_size: int = 96
    # torch threads of the main process (more than the free cores slows everything down).
    num_threads: int = 1
    # Round checkpoints kept on disk, newest first (0 keeps all): each holds the policy and its
    # optimizer state (~50 MB for the one-shot token policy, 4 GB over 80 rounds).
    keep_rounds: int = 5
    resume: bool = False

    def __post_init__(self) -> None:
        policy_path = parser.get_path_arg("policy")
        if policy_path:
            cli_overrides = parser.get_cli_overrides("policy") or []
            self.policy = PreTrainedConfig.from_pretrained(policy_path, cli_overrides=cli_overrides)
            self.policy.pretrained_path = Path(policy_path)

    @classmethod
    def __get_path_fields__(cls) -> list[str]:
        return ["policy"]

    def validate(self) -> tuple[str, ...]:
        """Reject bad flags before anything runs; returns the tasks."""
        if self.policy is None or self.policy.pretrained_path is None:
            raise ValueError(
                "--policy.path=DIR is required (a srpo_tokens `pretrained_model` folder)"
            )
        if self.output_dir is None:
            raise ValueError(
                "--output_dir is required (checkpoints and the per-round log go there)"
            )
        if self.reward not in REWARDS:
            raise ValueError(f"--reward={self.reward!r} is not one of {REWARDS}")
        check_loss_mean_flag(self.loss_mean)
        check_failure_scale(self.failure_scale)
        if not 0 <= self.alpha <= 1:
            raise ValueError(f"--alpha={self.alpha} must be in [0, 1]")
        if self.group_size < 2:
            raise ValueError(f"--group_size={self.group_size}: a group needs >= 2 rollouts")
        if self.env_seeds is not None:
            self.initial_states = len(self.env_seeds)
        if not 1 <= self.groups_per_round <= self.initial_states:
            raise ValueError(
                f"need 1 <= --groups_per_round ({self.groups_per_round}) <= the initial states "
                f"per task ({self.initial_states}: --initial_states or len(--env_seeds))"
            )
        if self.temperature <= 0:
            raise ValueError(f"--temperature={self.temperature} must be > 0 (rollouts sample)")
        if self.rounds < 1 or self.epochs < 1 or self.minibatch_size < 1:
            raise ValueError("--rounds, --epochs and --minibatch_size must be >= 1")
        if self.num_workers < 0:
            raise ValueError(f"--num_workers={self.num_workers} must be >= 0")
        if self.keep_rounds < 0:
            raise ValueError(f"--keep_rounds={self.keep_rounds} must be >= 0 (0 keeps every round)")
        check_keep_failed_groups(self.keep_failed_groups)
        if self.reference_root is not None and self.reward != "srpo":
            raise ValueError(
                f"--reference_root needs --reward=srpo (references are video embeddings); got "
                f"--reward={self.reward}"
            )
        if self.eval_every < 0 or self.heldout_layouts < 1:
            raise ValueError(
                f"need --eval_every >= 0 (0 = no held-out measurement) and --heldout_layouts >= 1, "
                f"got {self.eval_every} and {self.heldout_layouts}"
            )
        if self.heldout_temperature < 0:
            raise ValueError(f"--heldout_temperature={self.heldout_temperature} must be >= 0")
        if not 0 <= self.min_group_success <= self.max_group_success <= 1:
            raise ValueError(
                "need 0 <= --min_group_success <= --max_group_success <= 1, got "
                f"{self.min_group_success} and {self.max_group_success}"
            )
        return resolve_tasks(self.task)

    def recipe(self) -> dict:
        """Everything that decides the results, to check a resumed run against."""
        out = {
            k: v
            for k, v in vars(self).items()
            if k not in ("policy", "encoder", "clusters", "output_dir")
        }
        out["policy_path"] = str(self.policy.pretrained_path)
        # how greedy (held-out) rollouts decode; srpo_tokens' greedy_decoding
        out["greedy_decoding"] = getattr(self.policy, "greedy_decoding", "argmax")
        out["encoder"] = {"type": self.encoder.type, **asdict(self.encoder)}
        out["clusters"] = asdict(self.clusters)
        if self.reference_root is not None:
            out["reference_root"] = str(self.reference_root)
        return out
