"""`srpo_flow`: importing this package registers the policy with LeRobot's factories (config
type `srpo_flow`, processors, `lerobot.policies.get_policy_class`) and with srpo-train.

srpo-train imports it itself; LeRobot's CLIs import it through the installed plugin distribution
`lerobot_policy_srpo_flow` (plugins/, installed by `make venv`). Without that install, LeRobot's
plugin flag imports it first:
    lerobot-eval --policy.path=CKPT --discover_packages_path=srpo_lerobot.policies.srpo_flow ...
(with `--policy.path`, LeRobot 0.6.1 hands `--policy.discover_packages_path` on to the config
parser, which rejects it; the top-level `--discover_packages_path` works for every script.)
"""

from .configuration_srpo_flow import SRPOFlowConfig
from .modeling_srpo_flow import SRPOFlowPolicy
from .processor_srpo_flow import make_srpo_flow_pre_post_processors

__all__ = ["SRPOFlowConfig", "SRPOFlowPolicy", "make_srpo_flow_pre_post_processors"]
