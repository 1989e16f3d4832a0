"""rewards/srpo."""
