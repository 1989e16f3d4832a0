"""`srpo_flow`: importing this package registers the policy with LeRobot's factories (config
type `srpo_flow`, processors, `lerobot.policies.get_policy_class`) and with srpo-train."""

from .configuration_srpo_flow import SRPOFlowConfig
from .modeling_srpo_flow import SRPOFlowPolicy
from .processor_srpo_flow import make_srpo_flow_pre_post_processors

__all__ = ["SRPOFlowConfig", "SRPOFlowPolicy", "make_srpo_flow_pre_post_processors"]
